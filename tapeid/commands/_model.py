"""``tapeid model``: the linear model at an operating point (paper section II-C).

``tapeid model [--r1 R1] [--r2 R2] [--speed V] [--tension T] [--full] [--json]``. Formatting only;
the work is `tapeid.model.describe` on the Table II plant.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_json, add_operating_point


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``model`` subcommand to ``subparsers``."""
    p = subparsers.add_parser("model", help="the linear model at an operating point (paper section II-C)",
                              description=__doc__.splitlines()[0])
    add_operating_point(p)
    p.add_argument("--full", action="store_true", help="the full 7-state model instead of the paper's [T, omega1, omega2]")
    add_json(p, "the model")
    p.set_defaults(func=cmd_model)
    return p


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
        f"tension mode pole: {summary.tension_pole_hz:.2f} Hz natural frequency, damping ratio "
        f"{summary.tension_pole_damping:.3f}; |u2->T| peaks at {summary.peak_hz:.2f} Hz",
    ]
    for c in summary.channels:
        out.append(f"  {c.channel}: {c.gain_db:7.2f} dB, phase {c.phase_deg:8.2f} deg "
                   f"({c.lag_deg:.1f} deg behind its low-frequency phase)")
    return "\n".join(out)


def cmd_model(args: argparse.Namespace) -> int:
    from tapeid.model import OperatingPoint, PlantParameters, describe

    plant = PlantParameters()
    op = OperatingPoint(r1=args.r1, r2=args.r2, speed=args.speed, tension=args.tension).validated(plant)
    summary = describe(plant, op, full=args.full)
    if args.json:
        print(dumps_json(summary.to_dict(), what="tapeid model --json"), end="")
    else:
        print(format_model_summary(summary))
    return 0
