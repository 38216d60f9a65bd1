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
import re
import sys
from collections.abc import Sequence

from tapeid import __version__
from tapeid.commands import (
    register_diagnose,
    register_excite,
    register_export,
    register_identify,
    register_lab,
    register_model,
    register_report,
    register_tune,
)
from tapeid.errors import TapeidError

#: Exit status of every refused command (bad input, bad output, failed solver, a bug).
EXIT_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="tapeid", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"tapeid {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an unexpected error (a bug: please report it)")
    sub = parser.add_subparsers(dest="command", required=True)

    register_model(sub)
    register_lab(sub)
    register_identify(sub)
    register_tune(sub)
    register_diagnose(sub)
    register_report(sub)
    register_excite(sub)
    register_export(sub)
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
