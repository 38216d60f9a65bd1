"""``tapeid excite``: a multisine injection for a real rig, designed on the model.

Random-phase multisines on d1 and d2 in two Hadamard blocks (block 1 flips d2), on a grid of DFT
lines of the period inside a band (default: from the model's tension resonance), crest factor
minimised, the amplitude chosen so that the tension predicted on the model stays inside
``--tension-band`` (0.2: the paper's 20 %) of the operating tension (`tapeid.ident._excitation`).
The model is the lab's calibrated Fig. 4 plant unless ``--nominal`` or ``--effect`` say otherwise.
Writes into the ``-o`` folder ``excitation.csv`` (t, d1, d2: every run in turn), ``excitation.mat``
(the same, ``runs_d`` per run, the lines and the settings, for the rig's controller) and a
``dataset.toml`` stub listing the runs to log (run r plays block r % 2 of realisation r // 2, each
realisation with its own random phases) with its ``[multisine]`` table; ``tapeid lab run --experiment multisine
--excitation DIR`` plays it on the lab.

``--steps``: no injection, set-point steps that ordinary operation can include at little cost
(`tapeid.lab.design_steps`): at the operating point the speed set-point steps by ``--speed-step``
up and back, down and back, then the tension set-point by ``--tension-step``, each held
``--dwell`` s, checked on the model (the design's closed loop on it: the tension inside
``--tension-band`` beyond the set-points, the commands inside ``--max-command``, every step settled
within its dwell). Writes ``steps.csv`` (run, t, v_ref, T_ref), ``steps.mat`` (the same per run,
the settings and the prediction) and a ``dataset.toml`` stub of the runs to log (kind ``other``,
each from its radii); ``tapeid lab run --experiment steps --excitation DIR`` plays it on the lab.
The time-domain fit of such a log (``tapeid identify``) sees the spring at the operating speed.
"""

from __future__ import annotations

import argparse

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_operating_point, add_output_folder, finite_float, positive_int

OUTPUT_FILES = ("excitation.csv", "excitation.mat", "dataset.toml")
#: The files of ``--steps``.
STEP_FILES = ("steps.csv", "steps.mat", "dataset.toml")
#: The multisine's own settings and their defaults (refused with ``--steps`` when changed).
MULTISINE_DEFAULTS = {"period": 512, "periods": 2, "band": None, "grid": "random-odd", "lines": None,
                      "shape": "tension", "band_measure": "peak", "amplitude": None, "gain_scale": None, "seed": 0}
#: The settings of ``--steps`` only (refused without it when given).
STEP_SETTINGS = ("speed_step", "tension_step", "dwell", "max_command")
GRIDS = ("random-odd", "odd", "all", "log")  # tapeid.ident._excitation.GRIDS, repeated for a fast --help
SHAPES = ("tension", "flat")


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("excite", help="design a multisine injection (--steps: set-point steps) for a rig from the model",
                              description=__doc__.splitlines()[0])
    p.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    plant = p.add_mutually_exclusive_group()
    plant.add_argument("--effect", action="append", default=None, metavar="NAME[:param=value,...]",
                       help="the model is section II with exactly these effects (default: the calibrated Fig. 4 plant)")
    plant.add_argument("--nominal", action="store_true", help="the bare model of section II")
    add_operating_point(p, helps={"tension": "operating tension [N]"})
    p.add_argument("--period", type=positive_int, default=512, help="samples per period (default 512)")
    p.add_argument("--periods", type=positive_int, default=2, help="periods per run (default 2)")
    p.add_argument("--runs", type=positive_int, default=None,
                   help="runs, alternating the two blocks (default 20); --steps: runs of the step pattern (default 2)")
    p.add_argument("--band", type=finite_float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="band [Hz] (default: f_r/20 to 4 f_r of the model's tension resonance f_r)")
    p.add_argument("--grid", choices=GRIDS, default="random-odd", help="excited lines (default random-odd)")
    p.add_argument("--lines", type=positive_int, default=None, metavar="N",
                   help="excite N lines of the grid, spread over the band (default: every grid line)")
    p.add_argument("--shape", choices=SHAPES, default="tension",
                   help="line amplitudes: 1/|d -> T| on the model (default) or flat")
    p.add_argument("--tension-band", type=finite_float, default=0.2,
                   help="allowed relative tension variation (default 0.2); --steps: beyond the lowest and the "
                        "highest tension set-point")
    p.add_argument("--band-measure", choices=("peak", "std"), default="peak",
                   help="the band bounds the tension's peak deviation (default: it stays inside) or its std "
                        "(the lab's noise-injection reading of the paper's 20 %%)")
    p.add_argument("--amplitude", type=finite_float, default=None, metavar="V_RMS",
                   help="RMS per input [V] instead of the model's choice (refused if the model predicts slack)")
    p.add_argument("--gain-scale", type=finite_float, nargs=2, default=None, metavar=("VEL", "TEN"),
                   help="loop-gain factors during the experiment (default 0.5 0.5 as Appendix B; --nominal: 0.5 0.03, "
                        "as the lab's noise injection on the nominal model)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random phases and grid (default 0)")
    steps = p.add_argument_group("set-point steps (--steps: no injection, ordinary operation with small steps)")
    steps.add_argument("--steps", action="store_true",
                       help="design speed and tension set-point steps at the operating point instead of a multisine")
    steps.add_argument("--speed-step", type=finite_float, default=None, metavar="FRACTION",
                       help="speed set-point step, a fraction of --speed (default 0.1: +-10 %%; at least 0.02, so that V "
                            "witnesses the delays)")
    steps.add_argument("--tension-step", type=finite_float, default=None, metavar="FRACTION",
                       help="tension set-point step, a fraction of --tension (default 0.2: +-20 %%)")
    steps.add_argument("--dwell", type=finite_float, default=None, metavar="SECONDS",
                       help="time each set-point is held [s] (default 0.5; refused when a step has not settled in it)")
    steps.add_argument("--max-command", type=finite_float, default=None, metavar="VOLTS",
                       help="the amplifiers' input range [V]: the predicted commands stay inside +-VOLTS "
                            "(the design carries no actuator range; default: not checked, the range is printed)")
    add_output_folder(p, "excitation.csv, excitation.mat, dataset.toml (--steps: steps.csv, steps.mat, dataset.toml)",
                      "the design")
    p.set_defaults(func=cmd_excite)
    return p


def stub_toml(ms, design, op, name: str = "multisine") -> str:
    """The ``dataset.toml`` stub to log the runs into."""
    import tomli_w

    doc = {"format": "tapeid-dataset/1", "name": name, "sample_rate_hz": float(ms.fs),
           "notes": (f"Rig multisine from tapeid excite (design '{design.name}'): log run r playing Hadamard block "
                     f"r % 2 of realisation r // 2 (rows from r*{ms.periods * ms.period} of excitation.csv; "
                     f"runs_d(r+1,:,:) of excitation.mat), {ms.periods} whole period(s) of {ms.period} samples "
                     f"per run, as run-XX.csv with t,u1,u2,omega1,omega2,T,d1,d2."),
           "operating_point": {"speed": float(op.speed), "tension": float(op.tension)},
           "multisine": ms.table(),
           "run": [{"file": f"run-{r:02d}.csv", "kind": "other", "multisine_block": r % 2,
                    "multisine_realisation": r // 2, "r1": float(op.r1),
                    "r2": float(op.r2)} for r in range(ms.runs)]}
    return tomli_w.dumps(doc)


def _plant_effects(args: argparse.Namespace) -> tuple[str, ...]:
    """The model's effects: ``--nominal``, ``--effect``, else the calibrated Fig. 4 plant."""
    if args.nominal or args.effect is not None:
        return () if args.nominal else tuple(args.effect)
    from tapeid.lab import PAPER_FIG4_EFFECTS  # the calibrated Fig. 4 plant (the lab only when it is asked for)

    return tuple(PAPER_FIG4_EFFECTS)


def steps_stub_toml(schedule, design, name: str = "steps") -> str:
    """The ``dataset.toml`` stub to log the step runs into (the dataset format's fields only)."""
    import tomli_w

    doc = {"format": "tapeid-dataset/1", "name": name, "sample_rate_hz": float(schedule.fs),
           "notes": (f"Rig set-point steps from tapeid excite --steps (design '{design.name}'): log run r playing "
                     f"the rows of steps.csv with run = r (v_ref, T_ref as the controller's set-points; "
                     f"v_ref(r+1,:), T_ref(r+1,:) of steps.mat), {schedule.samples} samples at {schedule.fs:g} Hz "
                     f"per run, starting in steady running at {schedule.speed:g} m/s and {schedule.tension:g} N "
                     f"from the radii of its [[run]] table, as run-XX.csv with t,u1,u2,omega1,omega2,T,v_ref,T_ref "
                     f"(no injection). Speed steps +-{100 * schedule.speed_step:g} %, tension steps "
                     f"+-{100 * schedule.tension_step:g} %, each set-point held {schedule.dwell_s:g} s."),
           "operating_point": {"speed": float(schedule.speed), "tension": float(schedule.tension)},
           "run": [{"file": f"run-{r:02d}.csv", "kind": "other", "r1": float(schedule.r1[r]),
                    "r2": float(schedule.r2[r])} for r in range(schedule.runs)]}
    return tomli_w.dumps(doc)


def cmd_steps(args: argparse.Namespace) -> int:
    """``tapeid excite --steps``: the step schedule, checked on the model, written through `outputs.publish`."""
    import contextlib
    import io
    from pathlib import Path

    import numpy as np
    import scipy.io

    from tapeid import outputs
    from tapeid.control import load_design
    from tapeid.errors import ParameterError, SolverError
    from tapeid.lab import Lab, describe_plant, design_steps

    changed = [k for k, v in MULTISINE_DEFAULTS.items() if getattr(args, k) != v]
    if changed:
        raise ParameterError(f"--steps plays set-point steps without injection: "
                             f"{', '.join('--' + k.replace('_', '-') for k in changed)} belong to the multisine design")
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(outputs.claim_folder("-o", args.output, STEP_FILES, overwrite=args.overwrite,
                                                       inputs=[args.design]))
        design = load_design(args.design)
        effects = _plant_effects(args)
        label = describe_plant(effects)
        # the model's closed loop in CasADi's virtual machine: a few seconds of schedule need no compile
        lab = Lab.create(design, effects, compile=False, label=label)
        settings = dict(r1=args.r1, r2=args.r2, speed=args.speed, tension=args.tension,
                        speed_step=0.1 if args.speed_step is None else args.speed_step,
                        tension_step=0.2 if args.tension_step is None else args.tension_step,
                        dwell_s=0.5 if args.dwell is None else args.dwell, runs=2 if args.runs is None else args.runs,
                        tension_band=args.tension_band, max_command=args.max_command)
        try:
            schedule = design_steps(lab, **settings)
        except SolverError as exc:
            raise ParameterError(f"the closed loop of the design '{design.name}' on {label} diverges through these "
                                 f"steps on the model ({exc}): the design does not hold this plant at its own gains "
                                 f"(drop --nominal / --effect for the calibrated Fig. 4 plant the paper's design is "
                                 f"tuned for), or lower --speed-step / --tension-step") from None
        out = Path(out)
        n = schedule.samples
        t = np.arange(n) / schedule.fs
        buf = io.StringIO()
        buf.write("run,t,v_ref,T_ref\n")
        for r in range(schedule.runs):
            np.savetxt(buf, np.column_stack([np.full(n, r), t, schedule.v_ref[r], schedule.T_ref[r]]),
                       fmt=["%d", "%.17g", "%.12g", "%.12g"], delimiter=",")
        pub = stack.enter_context(outputs.publish(out))  # each file recorded in out's manifest before it is in place
        pub.write_text("steps.csv", buf.getvalue())
        p = schedule.prediction
        mat = io.BytesIO()
        scipy.io.savemat(mat, {"t": t[:, None], "v_ref": schedule.v_ref, "T_ref": schedule.T_ref, "fs": schedule.fs,
                               "r1": np.array(schedule.r1)[None], "r2": np.array(schedule.r2)[None],
                               "speed": schedule.speed, "tension": schedule.tension, "speed_step": schedule.speed_step,
                               "tension_step": schedule.tension_step, "dwell_s": schedule.dwell_s,
                               "step_times_s": np.array(schedule.step_times())[None],
                               "predicted_tension_n": np.array(p.tension_range)[None],
                               "predicted_command_v": np.array(p.command_range)[None],
                               "predicted_settling_s": np.array(p.settling_s)[None]}, do_compression=True)
        pub.write_bytes("steps.mat", mat.getvalue())
        pub.write_text("dataset.toml", steps_stub_toml(schedule, design))
        files = [str(out / f) for f in STEP_FILES]
    if args.json:
        print(dumps_json(dict(schedule.table(), files=files), what="tapeid excite --steps --json"), end="")
    else:
        print(schedule.summary())
        for f in files:
            print(f"wrote {f}")
    return 0


def cmd_excite(args: argparse.Namespace) -> int:
    if args.steps:
        return cmd_steps(args)
    from tapeid.errors import ParameterError

    given = [k for k in STEP_SETTINGS if getattr(args, k) is not None]
    if given:
        raise ParameterError(f"{', '.join('--' + k.replace('_', '-') for k in given)} belong to --steps (set-point "
                             f"steps); add --steps, or leave them out for a multisine")
    return cmd_multisine(args)


def cmd_multisine(args: argparse.Namespace) -> int:
    import contextlib
    import io
    from pathlib import Path

    import numpy as np
    import scipy.io

    from tapeid import outputs
    from tapeid.control import load_design
    from tapeid.ident import design_multisine
    from tapeid.model import OperatingPoint, PlantModel

    with contextlib.ExitStack() as stack:
        out = stack.enter_context(outputs.claim_folder("-o", args.output, OUTPUT_FILES, overwrite=args.overwrite,
                                                       inputs=[args.design]))
        design = load_design(args.design)
        effects = _plant_effects(args)
        gain_scale = tuple(args.gain_scale) if args.gain_scale else (0.5, 0.03) if args.nominal else (0.5, 0.5)
        pm = PlantModel.from_options(effects, OperatingPoint(args.r1, args.r2, args.speed, args.tension),
                                     design.sample_time)
        op = pm.operating_point.validated(pm.plant)
        ms = design_multisine(pm, design, op, period=args.period, periods=args.periods,
                              runs=20 if args.runs is None else args.runs,
                              band_hz=None if args.band is None else tuple(args.band), grid=args.grid,
                              shape=args.shape, tension_band=args.tension_band, rms_v=args.amplitude, seed=args.seed,
                              n_lines=args.lines, band_measure=args.band_measure, gain_scale=gain_scale)
        out = Path(out)
        t, d = ms.record()
        buf = io.StringIO()
        buf.write("t,d1,d2\n")
        np.savetxt(buf, np.column_stack([t, d]), fmt=["%.17g", "%.12g", "%.12g"], delimiter=",")
        pub = stack.enter_context(outputs.publish(out))  # each file recorded in out's manifest before it is in place
        pub.write_text("excitation.csv", buf.getvalue())
        mat = io.BytesIO()
        runs = np.stack([ms.run_signal(r) for r in range(ms.runs)])      # (runs, samples, 2)
        scipy.io.savemat(mat, {"t": t[:, None], "d1": d[:, :1], "d2": d[:, 1:], "runs_d": runs,
                               "fs": ms.fs, "realisations": float(ms.realisations), "period": float(ms.period),
                               "periods": float(ms.periods), "runs": float(ms.runs),
                               "lines": ms.lines.astype(float)[None], "freqs_hz": ms.freqs_hz[None],
                               "signs": ms.signs, "rms_v": ms.rms_v}, do_compression=True)
        pub.write_bytes("excitation.mat", mat.getvalue())
        pub.write_text("dataset.toml", stub_toml(ms, design, op))
        files = [str(out / n) for n in OUTPUT_FILES]
    if args.json:
        doc = dict(ms.table(), crest_factors=list(ms.crest_factors), files=files)
        print(dumps_json(doc, what="tapeid excite --json"), end="")
    else:
        print(ms.summary())
        for f in files:
            print(f"wrote {f}")
    return 0
