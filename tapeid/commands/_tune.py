"""``tapeid tune SPEC.toml --plant FIT.json [-o OUT.toml] [--json] [--robust LEVEL]``: auto-tune the controller.

Formatting only; the work is `tapeid.tune.tune` (with ``--robust``: `tapeid.tune.robust_tune`, the
goals held over the fit's LEVEL confidence region). Progress goes to stderr; the margin table
(start and tuned design, per loop and radius; with ``--robust`` the nominal and worst-case margins
per loop and the parameter set of the worst case) or the JSON object to stdout.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_json, add_overwrite, add_quiet, progress_for


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``tune`` subcommand to ``subparsers``."""
    p = subparsers.add_parser("tune", help="auto-tune the controller against margin goals over the reel radii",
                              description=__doc__.splitlines()[0])
    p.add_argument("spec", help="tuning spec (tapeid-tune/1 TOML, e.g. design/tune.toml)")
    p.add_argument("--plant", required=True, help="fitted plant: the JSON of 'tapeid identify --json'")
    p.add_argument("-o", "--output", default=None, help="tuned design file (default: tuned-<spec name>.toml)")
    p.add_argument("--robust", type=float, default=None, metavar="LEVEL",
                   help="hold the goals over the fit's LEVEL confidence region (e.g. 0.95): its corners at every radius")
    add_json(p)
    add_quiet(p)
    add_overwrite(p)
    p.set_defaults(func=run)
    return p


def _f(v: float, fmt: str) -> str:
    return format(v, fmt) if math.isfinite(v) else "inf"


def margin_table(title: str, check) -> str:
    """Text table: case, loop, radius, crossover, PM, GM, Ms, disk margin ("nominal": the fit at
    the design's gains; the other cases of the spec's [[plant.case]] after it)."""
    lines = [title, f"  {'case':<23}{'loop':<14}{'radius':<15}{'w_c [rad/s]':>12}{'PM [deg]':>10}{'GM [dB]':>9}"
                    f"{'Ms [dB]':>9}{'disk':>7}"]
    for m in check.margins:
        lines.append(f"  {(m.case or 'nominal')[:22]:<23}{m.loop:<14}{m.radius:<15}{_f(m.crossover_rad_s, '12.1f')}"
                     f"{_f(m.pm_deg, '10.1f')}{_f(m.gm_db, '9.2f')}{_f(m.ms_db, '9.2f')}{_f(m.disk_margin, '7.3f')}")
    lines.append("  closed loop: " + ("stable" if check.stable else "UNSTABLE") + ", max |z| per member "
                 + ", ".join(f"{r:.4f}" for r in check.max_pole_radius))
    return "\n".join(lines)


def robust_table(robust) -> str:
    """Text table of `tapeid.tune.RobustResult`: per loop the nominal and worst-case margins, the worst case's parameters."""
    doc = robust.to_json()
    lines = [f"over the fit's {doc['level']:.0%} confidence region ({doc['corners']} corners at every radius, "
             f"{doc['rounds']} tuning round(s); half-widths "
             + ", ".join(f"{k} {v:.3g}" for k, v in doc["half_widths"].items()) + "):",
             f"  {'loop':<14}{'':<9}{'PM [deg]':>10}{'GM [dB]':>9}{'Ms [dB]':>9}  worst case at"]
    for loop, d in doc["loops"].items():
        for what in ("nominal", "worst"):
            m = d[what]
            where = ""
            if what == "worst":
                wm = d["worst_member"]
                where = f"radius '{wm['radius']}', " + ", ".join(f"{k} = {v:.5g}" for k, v in wm["params"].items())
            lines.append(f"  {loop if what == 'nominal' else '':<14}{what:<9}{_f(m['pm_deg'], '10.1f')}"
                         f"{_f(m['gm_db'], '9.2f')}{_f(m['ms_db'], '9.2f')}  {where}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from tapeid import outputs
    from tapeid.artefacts import write_design
    from tapeid.tune import load_fit, load_spec, plant_set_for, robust_tune, tune

    spec = load_spec(args.spec)
    out = Path(args.output) if args.output else Path(f"tuned-{spec.name}.toml")
    robust = None
    with outputs.claim_file("-o", out, overwrite=args.overwrite, inputs=[args.spec, args.plant, spec.start_path]):
        fit = load_fit(args.plant)
        progress = progress_for(args, "tapeid tune: ") or (lambda s: None)
        if args.robust is not None:
            robust = robust_tune(spec, fit, args.robust, args.plant, progress)
            result = robust.result
        else:
            result = tune(spec, plant_set_for(spec, fit, args.plant), progress)
        write_design(result.tuned, out, owner="tapeid tune")
    if args.json:
        doc = result.to_json(str(out))
        if robust is not None:
            doc["robust"] = robust.to_json()
        print(dumps_json(doc, what="tapeid tune --json"), end="")
        return 0
    print(margin_table(f"start design '{result.start.name}' (loop-at-a-time, discrete at "
                       f"{result.start.sample_rate_hz:g} Hz, fitted delay):", result.start_check))
    print()
    print(margin_table(f"tuned design ({result.solver_status}, {result.iterations} iterations, "
                       f"{result.elapsed_s:.1f} s):", result.tuned_check))
    if robust is not None:
        print()
        print(robust_table(robust))
    print(f"\nwrote {out}")
    return 0
