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
"""

from __future__ import annotations

import argparse

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_operating_point, add_output_folder, finite_float, positive_int

OUTPUT_FILES = ("excitation.csv", "excitation.mat", "dataset.toml")
GRIDS = ("random-odd", "odd", "all", "log")  # tapeid.ident._excitation.GRIDS, repeated for a fast --help
SHAPES = ("tension", "flat")


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("excite", help="design a multisine injection for a rig from the model",
                              description=__doc__.splitlines()[0])
    p.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    plant = p.add_mutually_exclusive_group()
    plant.add_argument("--effect", action="append", default=None, metavar="NAME[:param=value,...]",
                       help="the model is section II with exactly these effects (default: the calibrated Fig. 4 plant)")
    plant.add_argument("--nominal", action="store_true", help="the bare model of section II")
    add_operating_point(p, helps={"tension": "operating tension [N]"})
    p.add_argument("--period", type=positive_int, default=512, help="samples per period (default 512)")
    p.add_argument("--periods", type=positive_int, default=2, help="periods per run (default 2)")
    p.add_argument("--runs", type=positive_int, default=20, help="runs, alternating the two blocks (default 20)")
    p.add_argument("--band", type=finite_float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="band [Hz] (default: f_r/20 to 4 f_r of the model's tension resonance f_r)")
    p.add_argument("--grid", choices=GRIDS, default="random-odd", help="excited lines (default random-odd)")
    p.add_argument("--lines", type=positive_int, default=None, metavar="N",
                   help="excite N lines of the grid, spread over the band (default: every grid line)")
    p.add_argument("--shape", choices=SHAPES, default="tension",
                   help="line amplitudes: 1/|d -> T| on the model (default) or flat")
    p.add_argument("--tension-band", type=finite_float, default=0.2,
                   help="allowed relative tension variation (default 0.2)")
    p.add_argument("--band-measure", choices=("peak", "std"), default="peak",
                   help="the band bounds the tension's peak deviation (default: it stays inside) or its std "
                        "(the lab's noise-injection reading of the paper's 20 %%)")
    p.add_argument("--amplitude", type=finite_float, default=None, metavar="V_RMS",
                   help="RMS per input [V] instead of the model's choice (refused if the model predicts slack)")
    p.add_argument("--gain-scale", type=finite_float, nargs=2, default=None, metavar=("VEL", "TEN"),
                   help="loop-gain factors during the experiment (default 0.5 0.5 as Appendix B; --nominal: 0.5 0.03, "
                        "as the lab's noise injection on the nominal model)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random phases and grid (default 0)")
    add_output_folder(p, "excitation.csv, excitation.mat, dataset.toml", "the design")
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


def cmd_excite(args: argparse.Namespace) -> int:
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
        if args.nominal or args.effect is not None:
            effects = () if args.nominal else tuple(args.effect)
        else:
            from tapeid.lab import PAPER_FIG4_EFFECTS  # the calibrated Fig. 4 plant (the lab only when it is asked for)

            effects = PAPER_FIG4_EFFECTS
        gain_scale = tuple(args.gain_scale) if args.gain_scale else (0.5, 0.03) if args.nominal else (0.5, 0.5)
        pm = PlantModel.from_options(effects, OperatingPoint(args.r1, args.r2, args.speed, args.tension),
                                     design.sample_time)
        op = pm.operating_point.validated(pm.plant)
        ms = design_multisine(pm, design, op, period=args.period, periods=args.periods, runs=args.runs,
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
