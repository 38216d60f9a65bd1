"""``tapeid report DATASET... -o DIR``: identification reports of many datasets, one index.

Parsing and formatting only; the work is `tapeid.report.run_batch`. The exit code is the number of
datasets that failed (0: all reported); bad arguments are refused before any work with exit code 2
and one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tapeid.errors import ParameterError
from tapeid.ident.identify import DEFAULT_BAND_HZ
from tapeid.report.batch import check_settings, discover, ignored_files, run_batch
from tapeid.report.pipeline import Settings
from tapeid.report.progress import Progress


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``report`` subcommand to ``subparsers``."""
    p = subparsers.add_parser("report", help="batch identification reports (HTML, PDF, JSON) with an index",
                              description=__doc__.splitlines()[0])
    p.add_argument("datasets", nargs="+", metavar="DATASET",
                   help="dataset folders (or a folder of dataset folders)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--tune", metavar="SPEC.toml", help="also tune a controller against each fitted model")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--format", default="html,pdf,json", metavar="LIST",
                   help="comma-separated: html, pdf, json (default all; report.json is always written)")
    p.add_argument("--force", action="store_true", help="redo up-to-date reports too")
    p.add_argument("--estimator", default="auto", choices=("auto", "instrumented", "direct"),
                   help="FRF estimator (default: instrumented when d1, d2 are logged)")
    p.add_argument("--fit", default="auto", metavar="NAMES",
                   help="parameters to fit, comma-separated, or 'auto' (K, D, tau and the lags the data ask for; default)")
    p.add_argument("--fmax", type=float, default=DEFAULT_BAND_HZ[1], metavar="HZ",
                   help=f"upper end of the fit band (default {DEFAULT_BAND_HZ[1]:g} Hz)")
    loud = p.add_mutually_exclusive_group()
    loud.add_argument("--quiet", action="store_true", help="only failures and the final line")
    loud.add_argument("--verbose", action="store_true", help="every stage of every dataset")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the batch; returns the number of failed datasets."""
    spec_text = ""
    if args.tune:
        spec = Path(args.tune)
        if not spec.is_file():
            raise ParameterError(f"--tune {spec}: no such file (expected a tuning spec in TOML)")
        try:
            spec_text = spec.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"--tune {spec}: cannot read ({exc})") from None
    settings = Settings(estimator=args.estimator, fit=tuple(x.strip() for x in args.fit.split(",") if x.strip()),
                        fmax_hz=args.fmax, tune_spec=str(Path(args.tune).resolve()) if args.tune else None,
                        tune_spec_text=spec_text,
                        formats=tuple(x.strip() for x in args.format.split(",") if x.strip()))
    items = discover(args.datasets, args.output)  # refuses bad paths before any work
    for f in ignored_files(args.datasets):
        print(f"tapeid report: left out {f}: a file, not a dataset folder", file=sys.stderr)
    check_settings(settings)
    verbosity = 0 if args.quiet else 2 if args.verbose else 1
    progress = Progress(len(items), stream=sys.stderr, verbosity=verbosity)
    try:
        result = run_batch(args.datasets, args.output, settings, jobs=args.jobs, scheduler=args.scheduler,
                           force=args.force, progress=progress)
    except KeyboardInterrupt:
        print("tapeid report: interrupted; finished reports are kept, rerun to resume", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"{Path(args.output) / 'index.html'}")
    return result.failures
