"""``tapeid lab``: the virtual lab. ``lab run`` runs one experiment and writes its dataset;
``lab effects`` lists the effect library.

Parsing and printing only; the experiments live in `tapeid.lab.experiments`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from tapeid.commands import effects as effects_command
from tapeid.control.design import load_design
from tapeid.errors import ParameterError
from tapeid.lab.arc_experiments import arc_steady
from tapeid.lab.arc_setting import parse_arc, search_arc_phases, searched_arc
from tapeid.lab.calibration import PAPER_FIG4_EFFECTS
from tapeid.lab.faults import fault, fault_lab
from tapeid.lab.experiments import EXPERIMENTS, Lab, noise_injection, startup, steady, stderr_progress

#: The experiments of ``lab run``: those of `tapeid.lab.experiments`, ARC (section IV) and faults (section V).
LAB_EXPERIMENTS = (*EXPERIMENTS, "arc", "fault")


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``lab`` (with ``run`` and ``effects``) to the top-level ``subparsers``."""
    lab = subparsers.add_parser("lab", help="the virtual lab: closed-loop experiments written as datasets",
                                description=__doc__.splitlines()[0])
    sub = lab.add_subparsers(dest="lab_command", required=True)
    run = sub.add_parser("run", help="run one experiment and write its dataset")
    run.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    run.add_argument("--experiment", required=True, choices=LAB_EXPERIMENTS)
    run.add_argument("--fault", default=None, metavar="NAME",
                     help="fault experiment: encoder_disconnect, tape_break, unthreaded, guide_stiction, sensor_offset, "
                          "amplifier_failure (none: a nominal run); its plant is the calibrated Fig. 4 plant unless "
                          "--effect is given")
    run.add_argument("--at", type=float, default=None, metavar="SECONDS",
                     help="fault experiment: time of the fault [s] (0: present at power-up; default by fault)")
    run.add_argument("--arc", default=None, metavar="SETTING",
                     help="arc experiment: off, paper, search (the paper's phase search on the lab), auto (default) "
                          "or PHI1,PHI2[:K1,K2] [deg]; "
                          "write --arc=-126,120 for a setting that starts with a minus sign")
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
    effects_command.register(sub)
    return lab


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``args.experiment`` and write the dataset; prints a summary, exit code 0 (1 on tape events)."""
    design = load_design(args.design)
    if args.experiment == "fault":
        return _run_fault(args, design)
    if args.fault is not None or args.at is not None:
        raise ParameterError("--fault and --at belong to --experiment fault")
    if args.arc is not None and args.experiment != "arc":
        raise ParameterError("--arc belongs to --experiment arc")
    lab = Lab.create(design, args.effect or (), sensor_gain=args.sensor_gain)
    if args.experiment == "arc":
        return _run_arc(args, lab)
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


def _run_fault(args: argparse.Namespace, design) -> int:
    """``--experiment fault``: exit 0 when the drive did what it should (no fault: no check fired; a fault:
    detected under its name), 1 otherwise."""
    if args.sensor_gain is not None:
        Lab.create(design, (), sensor_gain=args.sensor_gain, compile=False)  # the same check of the value
        design = dataclasses.replace(design, tension_sensor_gain=float(args.sensor_gain))
    lab = fault_lab(design, PAPER_FIG4_EFFECTS if args.effect is None else args.effect)
    result = fault(lab, args.fault, args.at, r1=args.r1, r2=args.r2, duration_s=args.duration, seed=args.seed,
                   output=args.output, dataset_name=args.name, overwrite=args.overwrite, progress=stderr_progress)
    print(result.summary())
    print(f"wrote {result.path} (events in {result.path / 'events.csv'})")
    if args.fault is None:
        return 0 if not result.events else 1
    return 0 if result.detected == args.fault else 1


def _run_arc(args: argparse.Namespace, lab: Lab) -> int:
    """``--experiment arc``: steady running with ARC; the setting is refused outside its stability region."""
    text = "auto" if args.arc is None else args.arc
    if text.strip() == "search":  # the paper's procedure (section IV); print what it found
        searches = search_arc_phases(lab, r1=args.r1, r2=args.r2, speed=args.speed)
        for s in searches:
            print(s.summary())
        settings = searched_arc(searches)
    else:
        settings = parse_arc(text, lab, args.r1, args.r2, args.speed)
    res, path = arc_steady(lab, settings, r1=args.r1, r2=args.r2, speed=args.speed, duration_s=args.duration,
                           seed=args.seed, output=args.output, name=args.name, overwrite=args.overwrite)
    t0 = min(1.0, res.t[-1] / 2)
    T = res["T_true"][res.t >= t0]
    print(f"arc ({text}): tension std {T.std():.4f} N from t = {t0:g} s (the adaptation settled)")
    print(f"wrote {path}")
    return 0 if res.ok else 1
