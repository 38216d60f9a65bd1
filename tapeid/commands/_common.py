"""Options every subcommand spells the same way: ``--json``, ``-q/--quiet``, ``--overwrite``, ``-o``.

Formatting only: the checks behind ``-o``/``--overwrite`` are `tapeid.outputs`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from types import MappingProxyType

#: What ``--overwrite`` means on every command.
OVERWRITE_HELP = ("replace tapeid's own earlier output there (files tapeid did not write are never replaced; "
                  "they are refused with their name)")


#: `tapeid.model.DEFAULT_OPERATING_POINT` (r1, r2 [m], speed [m/s], tension [N]), repeated so
#: that ``--help`` needs no numerical import (tests/test_misuse.py checks that they agree).
DEFAULT_OPERATING_POINT: Mapping[str, float] = MappingProxyType({"r1": 0.013, "r2": 0.019, "speed": 5.0,
                                                                 "tension": 0.28})
OPERATING_POINT_HELP: Mapping[str, str] = MappingProxyType({
    "r1": "reel-1 radius [m]", "r2": "reel-2 radius [m]", "speed": "tape speed [m/s]", "tension": "tape tension [N]"})


#: The largest exit status that counts failures (a batch's failed datasets, the blind check's errored
#: cases): a status is one byte (256 failures would exit 0), and a shell takes 126-128 and 128 + a
#: signal (130: Ctrl-C) for other things.
MAX_EXIT_COUNT = 125


def exit_count(n: int) -> int:
    """The exit status of a command that exits with a number of failures ``n`` (at most `MAX_EXIT_COUNT`)."""
    return min(int(n), MAX_EXIT_COUNT)


def add_operating_point(p: argparse.ArgumentParser, names: tuple[str, ...] = ("r1", "r2", "speed", "tension"),
                        helps: Mapping[str, str] | None = None) -> None:
    """``--r1``, ``--r2``, ``--speed``, ``--tension`` (those of ``names``), defaulting to the paper's
    operating point; ``helps`` replaces the help text of some."""
    for name in names:
        text = (helps or {}).get(name, OPERATING_POINT_HELP[name])
        p.add_argument(f"--{name}", type=finite_float, default=DEFAULT_OPERATING_POINT[name],
                       help=f"{text} (default %(default)g)")


def add_json(p: argparse.ArgumentParser, what: str = "the result") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON object on stdout")


def add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def add_strict_clock(p: argparse.ArgumentParser) -> None:
    p.add_argument("--strict-clock", action="store_true",
                   help="refuse a dataset whose clock has jitter, gaps or repeated stamps (default: read it as it "
                        "is, on the nominal grid, split at its gaps, and report what was seen)")


def add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)


def add_output_folder(p: argparse.ArgumentParser, files: str, json_what: str) -> None:
    """A required ``-o`` folder for ``files`` with ``--overwrite``, ``-q`` and ``--json``, as every
    command that writes a set of files has them."""
    p.add_argument("-o", "--output", required=True, help=f"folder to write {files}")
    add_overwrite(p)
    add_quiet(p)
    add_json(p, json_what)


def progress_for(args: argparse.Namespace, prefix: str = ""):
    """The progress callback of a command: a line on stderr, or None with ``--quiet``."""
    if getattr(args, "quiet", False):
        return None
    return lambda text: print(f"{prefix}{text}", file=sys.stderr, flush=True)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer; expected a whole number >= 1") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} is refused; expected a whole number >= 1")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite number (``inf`` and ``nan`` are refused as what they are)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is refused; expected a finite number")
    return v
