"""The ``tapeid`` command line: arguments in, library calls, text or JSON out.

No computation lives here: each subcommand parses its options, calls one library function and
formats what it returns. Every error reaches the user as one line on stderr with exit status 2:
the errors tapeid raises on purpose (bad input, an output it must not write, failed solvers) name
what was wrong; anything else is a bug, printed as one line that says to rerun with ``--debug``
for the traceback. The command modules import the numerical libraries only when they run, so that
``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence

from tapeid import __version__
from tapeid.commands import diagnose as diagnose_command
from tapeid.commands import excite as excite_command
from tapeid.commands import export as export_command
from tapeid.commands import identify as identify_command
from tapeid.commands import lab as lab_command
from tapeid.commands import report as report_command
from tapeid.commands import tune as tune_command
from tapeid.commands.common import finite_float
from tapeid.errors import TapeidError

#: Exit status of every refused command (bad input, bad output, failed solver, a bug).
EXIT_ERROR = 2


def _format_matrix(name: str, M, rows: Sequence[str], cols: Sequence[str]) -> str:
    width = max(12, *(len(c) + 2 for c in cols))
    head = f"{name:>10} " + "".join(f"{c:>{width}}" for c in cols)
    lines = [head]
    for r, row in zip(rows, M):
        lines.append(f"{r:>10} " + "".join(f"{v:>{width}.5g}" for v in row))
    return "\n".join(lines)


def format_model_summary(summary) -> str:
    """Human-readable text of ``tapeid model``."""
    lin = summary.linear
    op = lin.operating_point
    out = [
        f"Linear model at r1 = {op.r1 * 1e3:.3g} mm, r2 = {op.r2 * 1e3:.3g} mm, "
        f"V = {op.speed:.3g} m/s, T = {op.tension:.3g} N",
        f"state {list(lin.state_names)}, input {list(lin.input_names)} [V], output V [m/s], T [N]",
        "",
        _format_matrix("A", lin.A, lin.state_names, lin.state_names),
        "",
        _format_matrix("B", lin.B, lin.state_names, lin.input_names),
        "",
        _format_matrix("C", lin.C, lin.output_names, lin.state_names),
        "",
        _format_matrix("D", lin.D, lin.output_names, lin.input_names),
        "",
        "poles [rad/s]: " + ", ".join(f"{p.real:.4g}{p.imag:+.4g}j" for p in lin.poles),
        f"tension mode: {summary.tension_mode_hz:.2f} Hz natural frequency, damping ratio "
        f"{summary.tension_mode_damping:.3f}; |u2->T| peaks at {summary.peak_hz:.2f} Hz",
    ]
    for c in summary.channels:
        out.append(f"  {c.channel}: {c.gain_db:7.2f} dB, phase {c.phase_deg:8.2f} deg "
                   f"({c.lag_deg:.1f} deg behind its low-frequency phase)")
    return "\n".join(out)


def _cmd_model(args: argparse.Namespace) -> int:
    from tapeid.model.parameters import OperatingPoint, PlantParameters
    from tapeid.model.summary import describe

    plant = PlantParameters()
    op = OperatingPoint(r1=args.r1, r2=args.r2, speed=args.speed, tension=args.tension).validated(plant)
    summary = describe(plant, op, full=args.full)
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(format_model_summary(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="tapeid", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"tapeid {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an unexpected error (a bug: please report it)")
    sub = parser.add_subparsers(dest="command", required=True)

    model = sub.add_parser("model", help="the linear model at an operating point (paper section II-C)")
    model.add_argument("--r1", type=finite_float, default=13e-3, help="reel-1 radius [m] (default 0.013)")
    model.add_argument("--r2", type=finite_float, default=19e-3, help="reel-2 radius [m] (default 0.019)")
    model.add_argument("--speed", type=finite_float, default=5.0, help="tape speed [m/s] (default 5)")
    model.add_argument("--tension", type=finite_float, default=0.28, help="tape tension [N] (default 0.28)")
    model.add_argument("--full", action="store_true", help="the full 7-state model instead of the paper's [T, omega1, omega2]")
    model.add_argument("--json", action="store_true", help="print one JSON object")
    model.set_defaults(func=_cmd_model)

    lab_command.register(sub)
    identify_command.register(sub)
    tune_command.register(sub)
    diagnose_command.register(sub)
    report_command.register(sub)
    excite_command.register(sub)
    export_command.register(sub)
    return parser


def plain_numbers(text: str) -> str:
    """``np.float64(0.598)`` -> ``0.598`` (numpy's repr of a scalar) in a message."""
    return re.sub(r"np\.(?:float|int|uint|bool_?)\d*\(([^()]*)\)", r"\1", text)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tapeid`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv  # anywhere on the line, not only before the subcommand
    args = build_parser().parse_args([a for a in argv if a != "--debug"])
    args.debug = debug
    name = args.command
    try:
        return args.func(args)
    except TapeidError as exc:
        if args.debug:
            raise
        print(f"tapeid {name}: error: {plain_numbers(str(exc))}", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:  # the reader (e.g. `| head`) went away: not an error of ours
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"tapeid {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place where a bug becomes one line
        if args.debug:
            raise
        text = plain_numbers(str(exc).splitlines()[0] if str(exc).strip() else "")
        what = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:  # the system refused a file (disk full, permission)
            print(f"tapeid {name}: error: {exc.filename}: {exc.strerror or what} (run with --debug for the "
                  f"traceback)", file=sys.stderr)
        else:
            print(f"tapeid {name}: error: {what} (unexpected; run with --debug for the traceback)", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
