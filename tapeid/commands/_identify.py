"""``tapeid identify DATASET [-o DIR] [--json] [--estimator ...] [--fit K,D,tau,...] [--strict] [--strict-clock]``.

Formatting only; the work is `tapeid.ident.identify`. Progress goes to stderr; the
parameter table (or, with ``--json``, one JSON object) to stdout. A fit that fails the adequacy
gate prints one warning line on stderr, and with ``--strict`` the exit status is 3.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_json, add_overwrite, add_quiet, add_strict_clock, progress_for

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
    p.add_argument("--estimator", choices=("auto", "instrumented", "direct"), default="auto",
                   help="auto (default: instrumented when the injection d1, d2 is logged, else direct), "
                        "instrumented (uses the logged injection d) or the paper's direct estimator")
    p.add_argument("--fit", default="auto",
                   help="comma-separated parameters (K,D,tau,measurement_delay,sensor_lag,amplifier_lag,Kt_ratio,"
                        "sensor_gain,beta,Kt,J_m) or 'auto' (K, D and the delays, lags, torque ratio and tension-sensor "
                        "gain the data ask for; default)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 3 when the fit fails the adequacy gate (the model misses the data)")
    add_strict_clock(p)
    p.add_argument("--band", nargs=2, type=float, default=None, metavar=("LOW", "HIGH"),
                   help=f"fitted band [Hz] (default {DEFAULT_BAND_HZ[0]:g} {DEFAULT_BAND_HZ[1]:g}, its top below "
                        "0.8 of the Nyquist frequency)")
    p.set_defaults(func=run)
    return p


def summary_table(ident) -> str:
    """Text: the fitted parameters with standard errors and CRLB, the mode and the fit's figures."""
    from tapeid.model import spring_effect
    from tapeid.units import display_unit, quantity_parts, signed, significant

    spring = spring_effect()  # the air film's trial of a time-domain fit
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
        # in the unit an engineer reads (ms, %), the value to the digits its error supports (tapeid.units)
        shown, error, shown_unit = quantity_parts(value, se, unit, bound)
        if bound:
            lines.append(f"  {name:<24}{shown:>14}{'at its bound':>34}  {shown_unit}")
            continue
        factor, _ = display_unit(unit, value)
        runs = f"{significant(sr * factor, 2):>11}" if sr == sr else f"{'-':>11}"
        lines.append(f"  {name:<24}{shown:>14}{error.removeprefix('± '):>12}{significant(sf * factor, 2):>11}{runs}"
                     f"  {shown_unit}")
    lines.append(f"  tension mode {f_mode:.2f} Hz, u1->T phase lag there {lag:.1f} deg (relative to low frequency)")
    solver = "Levenberg-Marquardt" if fit.method == "time" else "IPOPT"
    lines.append(f"  ML cost {fit.cost:.1f} on {fit.dof} degrees of freedom (2 cost/dof = {2 * fit.cost / fit.dof:.2f}); "
                 f"{solver}: {fit.status}")
    for trial in ident.selection:
        if fit.method == "time" and trial.effect == spring:
            lines.append(f"  spring: {'the air film' if trial.decision == 'taken' else 'plain, no air film'} "
                         f"({trial.note.removeprefix('the air film: ')})")
    for verdict in ident.identifiability:
        if not verdict.identifiable:
            lines.append(f"  not identifiable from these runs: {verdict.name}: {verdict.reason}")
    for note in (ident.assessment.notes if ident.assessment is not None else ()):
        lines.append(f"  data: {note}")
    if ident.bias_bound is not None:
        bb = ident.bias_bound
        lines.append(f"  direct estimator's closed-loop bias bound, {bb.band_hz[0]:g}-{bb.band_hz[1]:g} Hz median: "
                     + ", ".join(f"{o} {v:.1%}" for o, v in bb.relative.items()))
    if ident.direct_bias is not None:
        b = ident.direct_bias
        lines.append(f"  direct estimator's bias, {b.band_hz[0]:g}-{b.band_hz[1]:g} Hz median: " + ", ".join(
            f"{ch} {signed(b.gain_db[ch], 2)} dB {signed(b.phase_deg[ch])} deg" for ch in ("u1->T", "u2->T")))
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
    from tapeid.data import load_dataset
    from tapeid.diagnose import analyse
    from tapeid.report import analysis_summary, next_text

    params = "auto" if args.fit.strip() == "auto" else [p.strip() for p in args.fit.split(",") if p.strip()]
    # the identification of the one analysis (`tapeid.diagnose.analyse`), without its diagnosis
    dataset = load_dataset(args.dataset, strict_clock=args.strict_clock)
    ident = analyse(dataset, estimator=args.estimator, parameters=params, band_hz=args.band,
                    diagnosis=False, progress=progress_for(args)).identification
    files = write_identification(ident, out) if out is not None else {}  # recorded in out's manifest
    # the verdict and the next steps of the report's summary (one function for every command)
    summary = analysis_summary(dataset, ident, None, out, fit_written=out is not None)
    if args.json:
        doc = ident.to_json()
        doc["files"] = files
        doc["summary"] = summary
        print(dumps_json(doc, what="tapeid identify --json"), end="")
    else:
        print(summary["verdict"][0])  # the verdict before any number
        print(summary_table(ident))
        for path in files.values():
            print(f"  wrote {path}")
        print("Next steps:")
        print("\n".join(f"  {t}" for t in next_text(summary["next"])))
    if not ident.adequate:
        print(f"tapeid identify: warning: {ident.dataset}: the fitted model is inadequate: {ident.adequacy.reason}; "
              "its parameters and errors may be wrong (try `tapeid diagnose` for what is missing)",
              file=sys.stderr, flush=True)
        if args.strict:
            return 3
    return 0
