"""``tapeid lab effects``: the effect library with its parameters, units and physical ranges.

Formatting only; the table comes from `tapeid.model.describe_effects`.
"""

from __future__ import annotations

import argparse

from tapeid.atomic import dumps_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``tapeid lab effects``."""
    parser.add_argument("--json", action="store_true", help="print the table as JSON")
    parser.set_defaults(func=run)


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``effects`` subcommand to ``subparsers`` (e.g. those of ``tapeid lab``)."""
    parser = subparsers.add_parser("effects", help="list the unmodelled effects and their parameters",
                                   description=__doc__.splitlines()[0])
    add_arguments(parser)
    return parser


def effects_table() -> list[dict]:
    """The library as JSON-ready data: one entry per effect with its parameter rows."""
    from tapeid.model import EFFECTS, describe_effects

    rows = describe_effects()
    return [
        {"name": name, "description": cls.description, "reported": list(cls.reported),
         "parameters": [{"name": r.parameter, "unit": r.unit, "default": r.default, "lower": r.lower,
                         "upper": r.upper, "description": r.description} for r in rows if r.name == name]}
        for name, cls in EFFECTS.items()
    ]


def format_effects_table() -> str:
    """Human-readable text of ``tapeid lab effects``."""
    out = [f"{'effect / parameter':<24} {'unit':<6} {'default':>10} {'lower':>12} {'upper':>12}  description"]
    for entry in effects_table():
        out.append(f"{entry['name']}: {entry['description']} (reported: {', '.join(entry['reported'])})")
        for q in entry["parameters"]:
            out.append(f"  {q['name']:<22} {q['unit']:<6} {q['default']:>10.4g} {q['lower']:>12.4g} "
                       f"{q['upper']:>12.4g}  {q['description']}")
    out.append("")
    out.append("use: --effect NAME:param=value,... (reel_eccentricity also takes reel=1|2,e=VALUE)")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    """Print the effects table (text, or JSON with ``--json``); exit code 0."""
    if getattr(args, "json", False):
        print(dumps_json(effects_table(), what="tapeid effects --json"), end="")
    else:
        print(format_effects_table())
    return 0
