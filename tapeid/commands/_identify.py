"""``tapeid identify DATASET [-o DIR] [--json] [--estimator instrumented|direct] [--fit K,D,tau,...] [--strict]``.

Formatting only; the work is `tapeid.ident.identify`. Progress goes to stderr; the
parameter table (or, with ``--json``, one JSON object) to stdout. A fit that fails the adequacy
gate prints one warning line on stderr, and with ``--strict`` the exit status is 3.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tapeid.commands._common import add_json, add_overwrite, add_quiet, progress_for

#: `tapeid.ident.DEFAULT_BAND_HZ`, repeated so that ``--help`` needs no numerical import
#: (tests/test_misuse.py checks that they agree).
DEFAULT_BAND_HZ = (2.0, 150.0)
#: The files ``-o`` receives (`tapeid.artefacts.write_identification`; tests/test_misuse.py checks that they agree).
OUTPUT_FILES = ("frf.npz", "frf.csv", "fit.json", "bode.png", "coherence.png")


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``identify`` subcommand to ``subparsers``."""
    p = subparsers.add_parser("identify", help="MIMO FRF and a fitted plant model (K, D, delay, ...) from a dataset",
                              description=__doc__.splitlines()[0])
    p.add_argument("dataset", help="dataset folder (tapeid-dataset/1): noise_injection runs, a multisine "
                                   "experiment, or start-up/steady runs (fitted in the time domain)")
    p.add_argument("-o", "--output", default=None,
                   help="folder for frf.npz, frf.csv, fit.json, bode.png, coherence.png (default: none written)")
    add_json(p)
    add_quiet(p)
    add_overwrite(p)
    p.add_argument("--estimator", choices=("instrumented", "direct"), default="instrumented",
                   help="instrumented (uses the logged injection d; default) or the paper's direct estimator")
    p.add_argument("--fit", default="auto",
                   help="comma-separated parameters (K,D,tau,measurement_delay,sensor_lag,amplifier_lag,Kt_ratio,"
                        "beta,Kt,J_m,T_gain) or 'auto' (K, D and the delays, lags and torque ratio the data ask for; "
                        "default)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 3 when the fit fails the adequacy gate (the model misses the data)")
    p.add_argument("--band", nargs=2, type=float, default=DEFAULT_BAND_HZ, metavar=("LOW", "HIGH"),
                   help=f"fitted band [Hz] (default {DEFAULT_BAND_HZ[0]:g} {DEFAULT_BAND_HZ[1]:g})")
    p.set_defaults(func=run)
    return p


def summary_table(ident) -> str:
    """Text: the fitted parameters with standard errors and CRLB, the mode and the fit's figures."""
    fit = ident.fit
    op = ident.operating_point
    f_mode, lag = fit.tension_mode()
    if ident.frf is None:
        source = f"{ident.runs} runs without injection, time-domain output-error fit"
    elif ident.frf.transient == "periodic":
        source = f"{ident.frf.n_runs} multisine runs, periodic FRF"
    else:
        source = f"{ident.frf.n_runs} runs, {ident.frf.estimator} estimator"
    lines = [f"{ident.dataset}: {source}; operating point "
             f"r1 = {op.r1 * 1e3:.2f} mm, r2 = {op.r2 * 1e3:.2f} mm, {op.speed:g} m/s, {op.tension:g} N",
             f"  structure: {', '.join(ident.structure) or 'nominal'} "
             f"({'selected from the data' if ident.automatic else 'as given'})",
             f"  {'parameter':<24}{'value':>14}{'std. error':>12}{'(Fisher)':>11}{'(runs)':>11}  unit"]
    for name, value, se, sf, sr, unit, bound in zip(fit.names, fit.values, fit.se, fit.se_fisher, fit.se_runs,
                                                    fit.units, fit.at_bound):
        if bound:
            lines.append(f"  {name:<24}{value:>14.6g}{'at its bound':>34}  {unit}")
            continue
        runs = f"{sr:>11.3g}" if sr == sr else f"{'-':>11}"
        lines.append(f"  {name:<24}{value:>14.6g}{se:>12.3g}{sf:>11.3g}{runs}  {unit}")
    lines.append(f"  tension mode {f_mode:.2f} Hz, u1->T phase lag there {lag:.1f} deg (relative to low frequency)")
    solver = "Levenberg-Marquardt" if fit.method == "time" else "IPOPT"
    lines.append(f"  ML cost {fit.cost:.1f} on {fit.dof} degrees of freedom (2 cost/dof = {2 * fit.cost / fit.dof:.2f}); "
                 f"{solver}: {fit.status}")
    for trial in ident.selection:
        if fit.method == "time" and trial.effect == "air_entrainment":
            lines.append(f"  spring: {'the air film' if trial.decision == 'taken' else 'plain, no air film'} "
                         f"({trial.note.removeprefix('the air film: ')})")
    for verdict in ident.identifiability:
        if not verdict.identifiable:
            lines.append(f"  not identifiable from these runs: {verdict.name}: {verdict.reason}")
    if ident.adequacy is not None:
        lines.append(f"  adequacy: {'adequate' if ident.adequate else 'INADEQUATE'} ({ident.adequacy.reason})")
    if ident.direct_bias is not None:
        b = ident.direct_bias
        lines.append(f"  direct estimator's bias, {b.band_hz[0]:g}-{b.band_hz[1]:g} Hz median: " + ", ".join(
            f"{ch} {b.gain_db[ch]:+.2f} dB {b.phase_deg[ch]:+.1f} deg" for ch in ("u1->T", "u2->T")))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from tapeid import outputs

    if not args.output:
        return _run(args, None)
    with outputs.claim_folder("-o", args.output, OUTPUT_FILES, overwrite=args.overwrite,
                              inputs=[args.dataset]) as out:
        return _run(args, out)


def _run(args: argparse.Namespace, out: Path | None) -> int:
    from tapeid.artefacts import write_identification
    from tapeid.ident import identify

    params = "auto" if args.fit.strip() == "auto" else [p.strip() for p in args.fit.split(",") if p.strip()]
    ident = identify(args.dataset, estimator=args.estimator, parameters=params, band_hz=tuple(args.band),
                     progress=progress_for(args))
    files = write_identification(ident, out) if out is not None else {}  # recorded in out's manifest
    if args.json:
        doc = ident.to_json()
        doc["files"] = files
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(summary_table(ident))
        for path in files.values():
            print(f"  wrote {path}")
    if not ident.adequate:
        print(f"tapeid identify: warning: {ident.dataset}: the fitted model is inadequate: {ident.adequacy.reason}; "
              "its parameters and errors may be wrong (try `tapeid diagnose` for what is missing)",
              file=sys.stderr, flush=True)
        if args.strict:
            return 3
    return 0
