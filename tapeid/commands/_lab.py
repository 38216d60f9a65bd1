"""``tapeid lab``: the virtual lab. ``lab run`` runs one experiment and writes its dataset;
``lab effects`` lists the effect library.

Parsing and printing only; the experiments live in `tapeid.lab._experiments` and return their
dataset, which `tapeid.artefacts` writes. Every experiment
runs on the calibrated Fig. 4 plant (`tapeid.lab.PAPER_FIG4_EFFECTS`, the plant
``design/paper.toml``'s sensor gain is calibrated for) unless ``--nominal`` (the bare model of
section II) or ``--effect`` (exactly the effects given) says otherwise; the dataset's notes say
which plant it was.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from tapeid.atomic import dumps_json
from tapeid.commands._common import (
    DEFAULT_OPERATING_POINT,
    add_json,
    add_operating_point,
    add_overwrite,
    add_quiet,
    finite_float,
    positive_int,
    progress_for,
)
from tapeid.commands._effects import register as register_effects

#: `tapeid.lab.EXPERIMENTS` plus ARC (section IV) and faults (section V); repeated here so
#: that ``--help`` needs no numerical import (tests/test_misuse.py checks that they agree).
LAB_EXPERIMENTS = ("noise_injection", "startup", "steady", "multisine", "steps", "arc", "fault")
#: The faults of ``--fault`` (`tapeid.lab.FAULTS`; ``none``: a nominal run with the checks on).
FAULT_NAMES = ("encoder_disconnect", "tape_break", "unthreaded", "guide_stiction", "sensor_offset", "amplifier_failure")
#: Loop-gain factors (velocity, tension) of a noise injection on the nominal model: its 46 Hz mode is
#: not notched by the paper's C_ten, so the tension gain is lowered far more (as datasets/make.py does).
NOMINAL_NOISE_GAINS = (0.5, 0.03)

PLANT_HELP = ("default plant: the calibrated Fig. 4 plant (air_entrainment K_eff=600 N/m, transport_delay 2 ms, "
              "sensor_lag 6 ms, amplifier_lag 3 ms; tapeid/lab/_calibration.py), the plant design/paper.toml's "
              "sensor gain is calibrated for; --experiment arc adds the 20 um reel eccentricity whose ripple ARC "
              "cancels")


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``lab`` (with ``run`` and ``effects``) to the top-level ``subparsers``."""
    lab = subparsers.add_parser("lab", help="the virtual lab: closed-loop experiments written as datasets",
                                description=__doc__.splitlines()[0])
    sub = lab.add_subparsers(dest="lab_command", required=True)
    run = sub.add_parser("run", help="run one experiment and write its dataset",
                         description=f"Run one experiment of the virtual lab and write its dataset. {PLANT_HELP}; "
                                     f"--nominal runs the bare model of section II, --effect exactly the effects "
                                     f"given. The dataset's notes name the plant.")
    run.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    run.add_argument("--experiment", required=True, choices=LAB_EXPERIMENTS)
    run.add_argument("--fault", default=None, metavar="NAME",
                     help=f"fault experiment: {', '.join(FAULT_NAMES)}, or none (a nominal run with the checks on)")
    run.add_argument("--at", type=finite_float, default=None, metavar="SECONDS",
                     help="fault experiment: time of the fault [s] (0: present at power-up; default by fault)")
    run.add_argument("--arc", default=None, metavar="SETTING",
                     help="arc experiment: off, paper, search (the paper's phase search on the lab), auto (default) "
                          "or PHI1,PHI2[:K1,K2] [deg]; "
                          "write --arc=-126,120 for a setting that starts with a minus sign")
    run.add_argument("--excitation", default=None, metavar="DIR",
                     help="multisine experiment: the folder tapeid excite wrote (excitation.csv, dataset.toml); "
                          "steps experiment: the folder tapeid excite --steps wrote (steps.csv, dataset.toml)")
    plant = run.add_mutually_exclusive_group()
    plant.add_argument("--effect", action="append", default=None, metavar="NAME[:param=value,...]",
                       help="the plant is the model of section II with exactly these effects (repeatable; "
                            "see 'tapeid lab effects'); " + PLANT_HELP)
    plant.add_argument("--nominal", action="store_true",
                       help="the bare model of section II, no unmodelled effect (a noise injection then runs the "
                            "tension loop at x0.03 of the design's gain: its 46 Hz mode is not notched)")
    run.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    run.add_argument("--runs", type=positive_int, default=None, help="runs (noise_injection: default 20)")
    run.add_argument("--samples", type=positive_int, default=1024, help="samples per noise-injection run (default 1024)")
    add_operating_point(run, ("speed", "r1", "r2"), {"speed": "tape speed [m/s] of noise_injection/steady",
                                                     "r1": "reel-1 radius at the start [m]",
                                                     "r2": "reel-2 radius at the start [m]"})
    run.add_argument("--duration", type=finite_float, default=2.0, help="length of a startup/steady run [s] (default 2)")
    run.add_argument("--sensor-gain", type=finite_float, default=None,
                     help="tension-sensor gain [V/N] replacing the design's tension_sensor_gain")
    run.add_argument("--name", default=None, help="dataset name (default: the experiment)")
    add_overwrite(run)
    add_json(run, "the dataset written and its summary")
    add_quiet(run)
    run.add_argument("-o", "--output", required=True, help="dataset folder to write")
    run.set_defaults(func=cmd_run)
    register_effects(sub)
    return lab


def _effects(args: argparse.Namespace) -> tuple[str, ...]:
    from tapeid.lab import PAPER_ARC_EFFECTS, PAPER_FIG4_EFFECTS

    if args.nominal:
        return ()
    if args.effect is not None:
        return tuple(args.effect)
    return tuple(PAPER_ARC_EFFECTS if args.experiment == "arc" else PAPER_FIG4_EFFECTS)


def _advice(args: argparse.Namespace) -> str:
    if args.nominal:
        return ("the paper's controller does not notch the nominal model's 46 Hz tension mode: drop --nominal "
                "(the calibrated Fig. 4 plant) or lower --sensor-gain")
    if args.effect is not None:
        return ("the paper's controller is calibrated for all four Fig. 4 effects (a delay without the sensor and "
                "amplifier lags leaves the sampled loop unstable, tapeid/lab/_calibration.py): drop --effect for "
                "the calibrated Fig. 4 plant, or give all four with your values (tapeid lab effects)")
    return "lower --sensor-gain, or check --r1/--r2/--speed against the design"


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``args.experiment`` and write the dataset; prints a summary, exit code 0 (1 on tape events)."""
    from tapeid import outputs
    from tapeid.control import load_design
    from tapeid.errors import ParameterError, SolverError
    from tapeid.lab import describe_plant
    from tapeid.model import LINES, effects_seen_by, parse_effect_option

    if args.experiment != "fault" and (args.fault is not None or args.at is not None):
        raise ParameterError("--fault and --at belong to --experiment fault")
    if args.arc is not None and args.experiment != "arc":
        raise ParameterError("--arc belongs to --experiment arc")
    if (args.excitation is not None) != (args.experiment in ("multisine", "steps")):
        raise ParameterError("--experiment multisine needs --excitation DIR (the folder tapeid excite wrote), "
                             "--experiment steps the folder tapeid excite --steps wrote, and --excitation belongs "
                             "to these two")
    if args.experiment == "steps":
        if args.runs is not None:
            raise ParameterError(f"--runs {args.runs}: a steps experiment runs as many runs as its schedule lists "
                                 f"(tapeid excite --steps --runs)")
        moved = [f"--{k}" for k in ("speed", "r1", "r2") if getattr(args, k) != DEFAULT_OPERATING_POINT[k]]
        if moved:
            raise ParameterError(f"{', '.join(moved)}: a steps experiment runs at the speed and from the radii its "
                                 f"schedule lists (tapeid excite --steps --speed --r1 --r2)")
    if args.fault is not None and args.fault.strip() == "none":
        args.fault = None
    design = load_design(args.design)
    effects = _effects(args)
    label = describe_plant(effects)
    with outputs.claim_dataset("-o", args.output, overwrite=args.overwrite):
        try:
            if args.experiment == "fault":
                return _run_fault(args, design, effects, label)
            return _run(args, design, effects, label)
        except SolverError as exc:
            text = str(exc).split(" (solver status")[0]
            if exc.status == "no single region":  # the ARC phase search found no clear stability region
                eccentric = any(parse_effect_option(e)[0] in effects_seen_by(LINES) for e in effects)
                advice = _advice(args) if args.nominal or eccentric else (
                    "the search needs the once-per-revolution ripple of a reel eccentricity: drop --effect (the "
                    "default arc plant has one) or add --effect reel_eccentricity:e1=2e-5,e2=2e-5")
                raise SolverError(f"--experiment arc --arc search on {label}: {text}; {advice}", exc.status) from None
            if exc.status != "diverged":
                raise
            raise SolverError(f"--experiment {args.experiment} on {label}: {text}; {_advice(args)}", exc.status) from None


def _report(args: argparse.Namespace, doc: dict, text: str) -> None:
    if args.json:
        print(dumps_json(doc, what="tapeid lab --json"), end="")
    else:
        print(text)


def _write(args: argparse.Namespace, dataset):
    """Write the experiment's ``dataset`` to ``-o`` (its digits: `tapeid.lab.DATASET_DIGITS`)."""
    from tapeid.artefacts import write_dataset_folder
    from tapeid.lab import DATASET_DIGITS

    return write_dataset_folder(dataset, args.output, overwrite=args.overwrite, digits=DATASET_DIGITS)


def _run(args: argparse.Namespace, design, effects, label) -> int:
    from tapeid.errors import ParameterError
    from tapeid.lab import Lab, load_steps, multisine, noise_injection, startup, steady, steps

    lab = Lab.create(design, effects, sensor_gain=args.sensor_gain, label=label)
    if args.experiment == "arc":
        return _run_arc(args, lab)
    common = dict(seed=args.seed, name=args.name, progress=progress_for(args))
    if args.experiment == "noise_injection":
        extra = {"gain_scale": NOMINAL_NOISE_GAINS} if not effects else {}
        result = noise_injection(lab, r1=args.r1, r2=args.r2, speed=args.speed,
                                 runs=20 if args.runs is None else args.runs, samples=args.samples, **extra, **common)
    elif args.experiment == "multisine":
        from tapeid.ident import load_excitation

        if args.runs is not None:
            raise ParameterError(f"--runs {args.runs}: a multisine experiment runs as many runs as its excitation "
                                 f"lists (tapeid excite --runs)")
        ex = load_excitation(args.excitation)  # played with the loop gains it was designed for
        result = multisine(lab, ex, r1=args.r1, r2=args.r2, speed=args.speed, tension=ex.tension_n, **common)
    elif args.experiment == "steps":
        result = steps(lab, load_steps(args.excitation), **common)  # the runs, speed and radii it lists
    elif args.experiment == "startup":
        if args.runs not in (None, 1):
            raise ParameterError(f"--runs {args.runs}: a startup experiment runs once per (r1, r2); give --r1/--r2")
        result = startup(lab, radii=[(args.r1, args.r2)], duration_s=args.duration,
                         direction=1 if args.speed >= 0 else -1, **common)
    else:
        if args.runs not in (None, 1):
            raise ParameterError(f"--runs {args.runs}: a steady experiment is one run")
        result = steady(lab, r1=args.r1, r2=args.r2, speed=args.speed, duration_s=args.duration, **common)
    path = _write(args, result.dataset)
    _report(args, {"experiment": args.experiment, "plant": label, "path": str(path), "ok": bool(result.ok),
                   "runs": len(result.runs), "events": [e.describe() for e in result.events]},
            f"{result.summary()}\nplant: {label}\nwrote {path}")
    if not result.ok:
        print("warning: the tape went slack or over 0.6 N; the dataset records the events", file=sys.stderr)
        return 1
    return 0


def _run_fault(args: argparse.Namespace, design, effects, label) -> int:
    """``--experiment fault``: exit 0 when the drive did what it should (no fault: no check fired; a fault:
    detected under its name), 1 otherwise."""
    from tapeid.artefacts import write_fault_dataset
    from tapeid.lab import DATASET_DIGITS, Lab, fault, fault_lab

    if args.sensor_gain is not None:
        Lab.create(design, (), sensor_gain=args.sensor_gain, compile=False)  # the same check of the value
        design = dataclasses.replace(design, tension_sensor_gain=float(args.sensor_gain))
    lab = fault_lab(design, effects, label=label)
    result = fault(lab, args.fault, args.at, r1=args.r1, r2=args.r2, duration_s=args.duration, seed=args.seed,
                   dataset_name=args.name, progress=progress_for(args))
    path = write_fault_dataset(result, args.output, overwrite=args.overwrite, digits=DATASET_DIGITS)
    ok = not result.events if args.fault is None else result.detected == args.fault
    _report(args, {"experiment": "fault", "plant": label, "path": str(path), "fault": args.fault,
                   "detected": result.detected, "events": [dict(e.__dict__) for e in result.events], "ok": bool(ok)},
            f"{result.summary()}\nplant: {label}\nwrote {path} (events in {path / 'events.csv'})")
    return 0 if ok else 1


def _run_arc(args: argparse.Namespace, lab) -> int:
    """``--experiment arc``: steady running with ARC; the setting is refused outside its stability region."""
    from tapeid.lab import arc_steady, parse_arc, search_arc_phases, searched_arc

    text = "auto" if args.arc is None else args.arc
    lines = []
    if text.strip() == "search":  # the paper's procedure (section IV); print what it found
        searches = search_arc_phases(lab, r1=args.r1, r2=args.r2, speed=args.speed)
        lines += [s.summary() for s in searches]
        settings = searched_arc(searches)
    else:
        settings = parse_arc(text, lab, args.r1, args.r2, args.speed)
    res, dataset = arc_steady(lab, settings, r1=args.r1, r2=args.r2, speed=args.speed, duration_s=args.duration,
                              seed=args.seed, name=args.name)
    path = _write(args, dataset)
    t0 = min(1.0, res.t[-1] / 2)
    T = res["T_true"][res.t >= t0]
    lines += [f"arc ({text}): tension std {T.std():.4f} N from t = {t0:g} s (the adaptation settled)",
              f"plant: {lab.label}", f"wrote {path}"]
    _report(args, {"experiment": "arc", "plant": lab.label, "path": str(path), "arc": text,
                   "tension_std": {"value": float(T.std()), "unit": "N"}, "ok": bool(res.ok)}, "\n".join(lines))
    return 0 if res.ok else 1
