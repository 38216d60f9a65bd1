"""Options every subcommand spells the same way: ``--json``, ``-q/--quiet``, ``--overwrite``, ``-o``.

Formatting only: the checks behind ``-o``/``--overwrite`` are `tapeid.outputs`.
"""

from __future__ import annotations

import argparse
import sys

#: What ``--overwrite`` means on every command.
OVERWRITE_HELP = ("replace tapeid's own earlier output there (files tapeid did not write are never replaced; "
                  "they are refused with their name)")


def add_json(p: argparse.ArgumentParser, what: str = "the result") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON object on stdout")


def add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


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
