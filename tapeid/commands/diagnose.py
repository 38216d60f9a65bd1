"""``tapeid diagnose DATASET`` and ``tapeid blindcheck --cases N``: options in, library calls, text or JSON out.

No computation here: `tapeid.diagnose.diagnose` and `tapeid.diagnose.blindcheck.run_blindcheck`
do the work; `tapeid.diagnose.plots` draws the figures.

Exit status of ``diagnose``: 0 with an answer, 3 when the data cannot support a conclusion
(too short, unexcited, saturated, slack: the report says why).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from tapeid.atomic import write_json
from tapeid.data import load_dataset
from tapeid.diagnose import diagnose
from tapeid.diagnose.blindcheck import lab_generator, run_blindcheck
from tapeid.diagnose.plots import save_figures

EXIT_INADEQUATE = 3


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _cmd_diagnose(args: argparse.Namespace) -> int:
    d = diagnose(load_dataset(args.dataset), progress=None if args.quiet else _progress)
    report = d.to_json()
    files = []
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "diagnosis.json", report)
        files = [str(out / "diagnosis.json")] + [str(p) for p in save_figures(d, out)]
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(d.summary())
        for f in files:
            print(f"wrote {f}")
    return 0 if d.adequacy.ok else EXIT_INADEQUATE


def _cmd_blindcheck(args: argparse.Namespace) -> int:
    work = Path(args.output) / "cases" if args.output else None
    generator = functools.partial(lab_generator, design=args.design) if args.design else None
    res = run_blindcheck(args.cases, args.seed, generator=generator, workdir=work,
                         progress=None if args.quiet else _progress, keep=args.output is not None)
    report = res.to_json()
    if args.output:
        Path(args.output).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.output) / "blindcheck.json", report)
    print(json.dumps(report, indent=2) if args.json else res.summary())
    return 0


def register(subparsers) -> None:
    """Add ``diagnose`` and ``blindcheck`` to ``subparsers`` (those of the ``tapeid`` parser)."""
    p = subparsers.add_parser("diagnose", help="where the nominal model misses a dataset, which effect explains it",
                              description=__doc__.splitlines()[0])
    p.add_argument("dataset", help="dataset folder (tapeid dataset format)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("-o", "--output", help="folder for diagnosis.json and the figures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_diagnose)
    b = subparsers.add_parser("blindcheck", help="diagnose lab datasets with random hidden effects and score it",
                              description="The blind check of the diagnosis (truth kept from it).")
    b.add_argument("--cases", type=int, default=24, help="number of datasets (default 24)")
    b.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    b.add_argument("-o", "--output", help="folder for the cases and blindcheck.json (default: a temporary one)")
    b.add_argument("--json", action="store_true", help="print the scores as JSON")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    b.add_argument("--design", default=None,
                   help="controller design the lab runs (default: design/paper.toml of the current folder or source tree)")
    b.set_defaults(func=_cmd_blindcheck)
