"""``tapeid lab``: the virtual lab. ``lab run`` runs one experiment and writes its dataset;
``lab effects`` lists the effect library.

Parsing and printing only; the experiments live in `tapeid.lab.experiments`.
"""

from __future__ import annotations

import argparse
import sys

from tapeid.control.design import load_design
from tapeid.errors import ParameterError
from tapeid.lab.experiments import EXPERIMENTS, Lab, noise_injection, startup, steady, stderr_progress


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``lab`` (with ``run`` and ``effects``) to the top-level ``subparsers``."""
    lab = subparsers.add_parser("lab", help="the virtual lab: closed-loop experiments written as datasets",
                                description=__doc__.splitlines()[0])
    sub = lab.add_subparsers(dest="lab_command", required=True)
    run = sub.add_parser("run", help="run one experiment and write its dataset")
    run.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    run.add_argument("--experiment", required=True, choices=EXPERIMENTS)
    run.add_argument("--effect", action="append", default=None, metavar="NAME[:param=value,...]",
                     help="an unmodelled effect of the plant (repeatable); see 'tapeid lab effects'")
    run.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    run.add_argument("--runs", type=int, default=None, help="runs (noise_injection: default 20)")
    run.add_argument("--samples", type=int, default=1024, help="samples per noise-injection run (default 1024)")
    run.add_argument("--speed", type=float, default=5.0, help="tape speed [m/s] of noise_injection/steady (default 5)")
    run.add_argument("--r1", type=float, default=0.013, help="reel-1 radius at the start [m] (default 0.013)")
    run.add_argument("--r2", type=float, default=0.019, help="reel-2 radius at the start [m] (default 0.019)")
    run.add_argument("--duration", type=float, default=2.0, help="length of a startup/steady run [s] (default 2)")
    run.add_argument("--sensor-gain", type=float, default=None,
                     help="tension-sensor gain [V/N] replacing the design's tension_sensor_gain")
    run.add_argument("--name", default=None, help="dataset name (default: the experiment)")
    run.add_argument("--overwrite", action="store_true", help="replace an existing dataset folder")
    run.add_argument("-o", "--output", required=True, help="dataset folder to write")
    run.set_defaults(func=cmd_run)
    try:
        from tapeid.commands import effects as effects_command
    except ImportError:  # pragma: no cover - the effects command is optional
        effects_command = None
    if effects_command is not None:
        effects_command.register(sub)
    return lab


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``args.experiment`` and write the dataset; prints a summary, exit code 0 (1 on tape events)."""
    design = load_design(args.design)
    lab = Lab.create(design, args.effect or (), sensor_gain=args.sensor_gain)
    common = dict(seed=args.seed, output=args.output, name=args.name, overwrite=args.overwrite,
                  progress=stderr_progress)
    if args.experiment == "noise_injection":
        result = noise_injection(lab, r1=args.r1, r2=args.r2, speed=args.speed,
                                 runs=20 if args.runs is None else args.runs, samples=args.samples, **common)
    elif args.experiment == "startup":
        if args.runs not in (None, 1):
            raise ParameterError(f"--runs {args.runs}: a startup experiment runs once per (r1, r2); give --r1/--r2")
        result = startup(lab, radii=[(args.r1, args.r2)], duration_s=args.duration,
                         direction=1 if args.speed >= 0 else -1, **common)
    else:
        if args.runs not in (None, 1):
            raise ParameterError(f"--runs {args.runs}: a steady experiment is one run")
        result = steady(lab, r1=args.r1, r2=args.r2, speed=args.speed, duration_s=args.duration, **common)
    print(result.summary())
    print(f"wrote {result.path}")
    if not result.ok:
        print("warning: the tape went slack or over 0.6 N; the dataset records the events", file=sys.stderr)
        return 1
    return 0
