"""``tapeid diagnose DATASET`` and ``tapeid blindcheck --cases N``: options in, library calls, text or JSON out.

No computation here: `tapeid.diagnose.diagnose` and `tapeid.diagnose.run_blindcheck`
do the work; `tapeid.diagnose._plots` draws the figures.

Exit status of ``diagnose``: 0 with an answer, 3 when the data cannot support a conclusion
(too short, unexcited, saturated, slack: the report says why). Exit status of ``blindcheck``: the
number of cases whose generation or diagnosis raised (0: none; at most 125, `tapeid.commands._common.exit_count`), as
``tapeid report`` counts its failed datasets; those cases are scored as wrong, their errors in the
summary and in ``blindcheck.json`` (``n_errors``, each case's ``error``).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
from pathlib import Path

from tapeid.atomic import dumps_json
from tapeid.commands._common import (
    add_json,
    add_overwrite,
    add_quiet,
    add_strict_clock,
    exit_count,
    positive_int,
    progress_for,
)

EXIT_INADEQUATE = 3
#: The files ``diagnose -o`` writes (diagnosis.json and `tapeid.artefacts.write_diagnosis_figures`).
OUTPUT_FILES = ("diagnosis.json", "diagnosis-channels.png", "diagnosis-shrink.png",
                "diagnosis-residual-spectrum.png")


def _claim(args: argparse.Namespace, names, **kw):
    from tapeid import outputs

    if not args.output:
        return contextlib.nullcontext(None)
    return outputs.claim_folder("-o", args.output, names, overwrite=args.overwrite, **kw)


def _cmd_diagnose(args: argparse.Namespace) -> int:
    with _claim(args, OUTPUT_FILES, inputs=[args.dataset]) as out:
        return _diagnose(args, out)


def _diagnose(args: argparse.Namespace, out: Path | None) -> int:
    from tapeid import outputs
    from tapeid.artefacts import write_diagnosis_figures
    from tapeid.data import load_dataset
    from tapeid.diagnose import analyse
    from tapeid.report import analysis_summary, next_text

    dataset = load_dataset(args.dataset, strict_clock=args.strict_clock)
    analysis = analyse(dataset, progress=progress_for(args))
    d = analysis.diagnosis
    report = d.to_json()
    ident = analysis.identification
    if ident is not None:
        # the identification the diagnosis reused: its fit is the one value of each parameter
        fj = ident.to_json()
        report["fit"] = {"params": {n: p["value"] for n, p in fj["params"].items()},
                         "structure": list(ident.structure), "adequate": bool(ident.adequate),
                         "estimator": fj["estimator"]}
        if "direct_bias_bound" in fj:
            report["fit"]["direct_bias_bound"] = fj["direct_bias_bound"]
    elif analysis.identify_error:
        report["fit"] = {"error": analysis.identify_error}
    # the verdict and the next steps of the report's summary (one function for every command)
    summary = analysis_summary(dataset, ident, d, out) if ident is not None else None
    if summary is not None:
        report["summary"] = summary
    files = []
    if out is not None:
        with outputs.publish(out) as pub:  # each file recorded in out's manifest before it is in place
            pub.write_json("diagnosis.json", report)
            files = [str(out / "diagnosis.json")] + [str(p) for p in write_diagnosis_figures(d, out, pub)]
    if args.json:
        print(dumps_json(report, what="tapeid diagnose --json"), end="")
    else:
        if summary is not None:
            print(summary["verdict"][0])  # the fit's verdict before any number, as identify and report say it
        print(d.summary())
        if summary is not None:
            print(summary["verdict"][1])  # the fitted plant (identify), in engineering units
        for f in files:
            print(f"wrote {f}")
        if summary is not None:
            print("Next steps:")
            print("\n".join(f"  {t}" for t in next_text(summary["next"])))
    return 0 if d.adequacy.ok else EXIT_INADEQUATE


def _cmd_blindcheck(args: argparse.Namespace) -> int:
    with _claim(args, ("blindcheck.json",), prefixes=("cases",)) as out:
        return _blindcheck(args, out)


def _blindcheck(args: argparse.Namespace, out: Path | None) -> int:
    import shutil

    from tapeid import outputs
    from tapeid.artefacts import write_dataset_folder
    from tapeid.diagnose import generator2_scenario, lab_scenario, run_blindcheck
    from tapeid.errors import ParameterError

    if args.generator == "generator2":
        if args.design:
            raise ParameterError("--design is for the virtual lab (--generator lab), not generator2")
        generator = generator2_scenario()
    else:
        if args.outside:
            raise ParameterError("--outside needs effects outside the library, which the virtual lab has not: "
                                 "use --generator generator2")
        generator = functools.partial(lab_scenario, design=args.design) if args.design else lab_scenario
    work = out / "cases" if out is not None else None
    if work is not None and work.is_dir():  # checked by _claim: only tapeid's own earlier cases
        shutil.rmtree(work)
    # the cases as the generator made them: the lab's to its files' digits, generator2's exactly
    digits = 17 if args.generator == "generator2" else 12

    def keep(index, dataset):
        write_dataset_folder(dataset, work / f"case-{index:03d}", digits=digits)

    res = run_blindcheck(args.cases, args.seed, progress=progress_for(args), keep=keep if work is not None else None,
                         name=args.generator, combos=args.combos, outside=args.outside, points=args.points,
                         nulls=args.nulls, scenario_generator=generator, jobs=args.jobs)
    report = res.to_json()
    if out is not None:
        # each case was written whole, then renamed into place (its own manifest lists its files)
        outputs.record(out, [p.relative_to(out) for p in work.rglob("*") if p.is_file()])
        with outputs.publish(out) as pub:
            pub.write_json("blindcheck.json", report)
    print(dumps_json(report, what="tapeid blindcheck --json") if args.json else res.summary(), end="" if args.json else "\n")
    if res.errored:
        print(f"tapeid blindcheck: {len(res.errored)} of {len(res.cases)} cases errored (scored as wrong): "
              + ", ".join(f"case {c.index}" for c in res.errored), file=sys.stderr)
    return exit_count(len(res.errored))


def register(subparsers) -> None:
    """Add ``diagnose`` and ``blindcheck`` to ``subparsers`` (those of the ``tapeid`` parser)."""
    p = subparsers.add_parser("diagnose", help="where the nominal model misses a dataset, which effect explains it",
                              description=__doc__.splitlines()[0])
    p.add_argument("dataset", help="dataset folder (tapeid dataset format)")
    add_json(p, "the report")
    p.add_argument("-o", "--output", help="folder for diagnosis.json and the figures")
    add_strict_clock(p)
    add_quiet(p)
    add_overwrite(p)
    p.set_defaults(func=_cmd_diagnose)
    b = subparsers.add_parser("blindcheck", help="diagnose lab datasets with random hidden effects and score it",
                              description="The blind check of the diagnosis (truth kept from it): single effects "
                                          "by default; --combos, --outside, --points change what is drawn. A case "
                                          "that raises is scored as wrong and the check goes on; the exit status "
                                          "is the number of such cases (0: none).")
    b.add_argument("--cases", type=positive_int, default=24, help="number of datasets, at least 1 (default 24)")
    b.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    b.add_argument("--jobs", type=positive_int, default=1, metavar="N",
                   help="worker processes (default 1; the scores do not depend on it)")
    b.add_argument("-o", "--output", help="folder for the cases and blindcheck.json (default: a temporary one)")
    add_json(b, "the scores")
    add_quiet(b)
    add_overwrite(b)
    b.add_argument("--combos", action="store_true", help="two or three library effects per case")
    b.add_argument("--outside", action="store_true",
                   help="effects outside the library (load-cell resonance, idler roller; needs --generator generator2)")
    b.add_argument("--points", action="store_true",
                   help="operating point (3-5 m/s, 0.2-0.28 N) and tape (10 or 15 um) drawn per case")
    b.add_argument("--nulls", type=int, default=0, help="nominal datasets added to the cases (default 0)")
    b.add_argument("--generator", choices=("lab", "generator2"), default="lab",
                   help="the virtual lab (default) or the independent second generator (tapeid.generator2)")
    b.add_argument("--design", default=None,
                   help="controller design the lab runs (default: the paper's, design/paper.toml, shipped with tapeid)")
    b.set_defaults(func=_cmd_blindcheck)
