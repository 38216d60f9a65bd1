"""``tapeid report DATASET... -o DIR``: identification reports of many datasets, one index.

Parsing and formatting only; the work is `tapeid.report.run_batch`. The exit code is the number of
datasets that failed (0: all reported); bad arguments and an output tapeid must not write are
refused before any work with exit code 2 and one line on stderr. A rerun into the same folder
redoes only the reports that are out of date (``--overwrite``: all) and keeps, in the index, the
datasets of earlier runs into the folder.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tapeid.atomic import dumps_json
from tapeid.commands._common import OVERWRITE_HELP, add_json, add_strict_clock, exit_count, positive_int

#: `tapeid.ident.DEFAULT_BAND_HZ`'s upper end (tests/test_misuse.py checks that they agree).
DEFAULT_FMAX_HZ = 150.0


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``report`` subcommand to ``subparsers``."""
    p = subparsers.add_parser("report", help="batch identification reports (HTML, PDF, JSON) with an index",
                              description=__doc__.splitlines()[0])
    p.add_argument("datasets", nargs="+", metavar="DATASET",
                   help="dataset folders (or a folder of dataset folders)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--tune", metavar="SPEC.toml", help="also tune a controller against each fitted model")
    p.add_argument("--jobs", type=positive_int, default=1, metavar="N", help="worker processes (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--format", default="html,pdf,json", metavar="LIST",
                   help="comma-separated: html, pdf, json (default all; report.json is always written)")
    p.add_argument("--overwrite", action="store_true",
                   help="redo up-to-date reports too; " + OVERWRITE_HELP)
    p.add_argument("--force", action="store_true", dest="overwrite", help=argparse.SUPPRESS)  # the old spelling
    p.add_argument("--estimator", default="auto", choices=("auto", "instrumented", "direct"),
                   help="FRF estimator (default: instrumented when d1, d2 are logged)")
    p.add_argument("--fit", default="auto", metavar="NAMES",
                   help="parameters to fit, comma-separated, or 'auto' (K, D, tau and the lags the data ask for; default)")
    add_strict_clock(p)
    p.add_argument("--fmax", type=float, default=DEFAULT_FMAX_HZ, metavar="HZ",
                   help=f"upper end of the fit band, below every dataset's Nyquist frequency "
                        f"(default {DEFAULT_FMAX_HZ:g} Hz)")
    add_json(p, "the index (index.json)")
    loud = p.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", action="store_true", help="only failures and the final line (no progress)")
    loud.add_argument("--verbose", action="store_true", help="every stage of every dataset (the default shows them too)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the batch; returns the number of failed datasets (at most 125, `exit_count`)."""
    from tapeid.errors import ParameterError
    from tapeid.report import Progress, Settings, check_band, check_outputs, check_settings, discover, ignored_files, run_batch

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
                        formats=tuple(x.strip() for x in args.format.split(",") if x.strip()),
                        strict_clock=args.strict_clock)
    items = discover(args.datasets, args.output)  # refuses bad paths before any work
    check_settings(settings)
    check_band(items, settings)
    check_outputs(items, args.output, args.datasets)
    for f in ignored_files(args.datasets):
        what = "a file" if Path(f).is_file() else "an output folder of tapeid's"
        print(f"tapeid report: left out {f}: {what}, not a dataset folder", file=sys.stderr)
    verbosity = 0 if args.quiet or args.json else 2 if args.verbose else 1
    progress = Progress(len(items), stream=sys.stderr, verbosity=verbosity)
    try:
        result = run_batch(args.datasets, args.output, settings, jobs=args.jobs, scheduler=args.scheduler,
                           force=args.overwrite, progress=progress)
    except KeyboardInterrupt:
        print("tapeid report: interrupted; finished reports are kept, rerun to resume", file=sys.stderr)
        return 130
    if args.json:
        print(dumps_json(result.index, what="tapeid report --json"), end="")
    elif not args.quiet:
        for line in summaries(Path(args.output), result.index):
            print(line)
        print(f"{Path(args.output) / 'index.html'}")
    return exit_count(result.failures)


def summaries(out: Path, index: dict) -> list[str]:
    """The summary of each report of the index (`tapeid.report.summary_text`), the verdict first."""
    from tapeid.report import summary_text

    lines = []
    for e in index.get("datasets", []):
        doc_path = out / str(e.get("report") or "").replace("report.html", "report.json")
        try:
            doc = json.loads(doc_path.read_text(encoding="utf-8")) if e.get("report") else None
        except (OSError, ValueError):
            doc = None
        if doc is None or "summary" not in doc:
            lines.append(f"Summary of {e['dataset']}: {e['status']}" + (f": {e['error']}" if e.get("error") else ""))
        else:
            lines += summary_text(doc)
        lines.append("")
    return lines
