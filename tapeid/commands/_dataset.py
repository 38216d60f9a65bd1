"""``tapeid dataset check DIR [--json] [--strict-clock]``: what tapeid sees in a dataset, before any work.

The runs (kind, samples, duration, excitation and level of each input, saturated and slack
samples, the tension's offset from the set point and its drift), the sample rate, the mains-hum
lines and the frequency bands they take out of the fits, the loader's clock records (jitter, gaps, dropped stamps:
`tapeid.data.Finding`) and the assessment every command reads the dataset through
(`tapeid.ident.assess_dataset`): which runs ``identify``, ``diagnose`` and ``report`` use, which
they leave out and why. Formatting only; the figures are `tapeid.ident.summarise_runs`.

Exit status 0 when the commands can analyse the dataset; 2 when the assessment refuses it (what
was found is printed all the same, the refusal last, and on stderr) or the loader refuses it (a
malformed dataset: its error, nothing else).
"""

from __future__ import annotations

import argparse
import json
import sys

from tapeid.commands._common import add_json, add_strict_clock

#: What each of the assessment's uses (`tapeid.ident.USES`) is, for a person.
USE_WORDS = {"frequency_response": "frequency response", "time_fit": "time-domain fit",
             "steady_inputs": "steady inputs", "lines": "once-per-revolution lines"}


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``dataset`` (with ``check``) to the top-level ``subparsers``."""
    top = subparsers.add_parser("dataset", help="look at a dataset before any work (tapeid dataset check DIR)",
                                description=__doc__.splitlines()[0])
    sub = top.add_subparsers(dest="dataset_command", required=True)
    p = sub.add_parser("check", help="what tapeid sees in a dataset and which runs each command will use",
                       description=__doc__.splitlines()[0] + " Exit status 2 when the dataset is refused.")
    p.add_argument("dataset", help="dataset folder (tapeid-dataset/1)")
    add_json(p, "what was found")
    add_strict_clock(p)
    p.set_defaults(func=run)
    return p


def _num(x, fmt: str = ".4g", unit: str = "") -> str:
    return "-" if x is None else f"{x:{fmt}}{unit}"


def _names(files: list[str]) -> str:
    return ", ".join(files) if len(files) <= 6 else f"{', '.join(files[:3])}, ... {files[-1]}"


def command_uses(assessment) -> dict:
    """Which runs each command uses and why, from the assessment alone (the same for each command)."""
    a = assessment
    if a.refusal is not None:
        why = f"refused: {a.refusal}"
        return {c: {"runs": [], "why": why} for c in ("identify", "diagnose", "report")}
    if a.source == "frequency_response":
        fit = a.usable("frequency_response")
        what = f"the frequency response of {len(fit)} noise-injection run(s), {a.estimator} estimator"
    elif a.source == "multisine":
        fit = a.used
        what = f"the periodic frequency response of {len(fit)} multisine run(s)"
    else:
        fit = a.usable("time_fit")
        what = f"the time-domain fit of {len(fit)} operating run(s) (no frequency response)"
    steady, lines = a.usable("steady_inputs"), a.usable("lines")
    evidence = (f"{what}; steady inputs from {len(steady)} run(s), once-per-revolution lines from {len(lines)} "
                "run(s)")
    used = [r.file for r in a.used]
    return {"identify": {"runs": [r.file for r in fit], "why": what},
            "diagnose": {"runs": used, "why": evidence},
            "report": {"runs": used, "why": evidence + " (as diagnose, with the identification's files)"}}


def check_json(dataset, summaries, assessment) -> dict:
    """The JSON of ``tapeid dataset check`` (finite numbers; null where `RunSummary.missing` says why)."""
    op = assessment.operating_point
    return {"dataset": dataset.name, "path": str(dataset.path), "sample_rate_hz": dataset.sample_rate_hz,
            "runs": [s.to_json() for s in summaries],
            "clock": [f.to_json() for f in dataset.findings],
            "assessment": assessment.to_json(),
            "operating_point": None if op is None else {"r1_m": op.r1, "r2_m": op.r2, "speed_m_s": op.speed,
                                                        "tension_n": op.tension},
            "operating_point_reason": None if op is not None else (assessment.refusal or "not determined"),
            "commands": command_uses(assessment)}


def hum_text(assessment) -> list[str]:
    """The mains-hum lines of the runs together (else of each run) and the bands left out of the fits."""
    lines = [h for h in assessment.hum if h.run is None] or list(assessment.hum)
    if not lines:
        return ["hum: no line at 50 or 60 Hz or their harmonics in T, u1, u2 or V"]
    out = ["hum:"]
    for h in sorted(lines, key=lambda x: (x.signal, x.nominal_hz, x.run or "")):
        where = f"the {h.n_runs} runs together" if h.run is None else h.run
        out.append(f"  {h.signal}: {h.describe()} at {h.freq_hz:.2f} Hz ({where}; {h.ratio:.3g} times the floor)")
    bands = ", ".join(f"{lo:.2f}-{hi:.2f} Hz" for lo, hi in assessment.excluded_hz)
    out.append(f"  left out of the fits and the diagnosis: {bands or 'nothing (no run used shows it)'}")
    return out


def check_text(dataset, summaries, assessment) -> str:
    """The text of ``tapeid dataset check``."""
    a = assessment
    kinds = {}
    for s in summaries:
        kinds[s.kind] = kinds.get(s.kind, 0) + 1
    out = [f"{dataset.name} ({dataset.path}): {len(summaries)} run(s) at {dataset.sample_rate_hz:g} Hz: "
           + ", ".join(f"{n} {k}" for k, n in kinds.items())]
    w = max(24, *(len(s.file) + 2 for s in summaries)) if summaries else 24
    out.append(f"  {'run':<{w}}{'kind':<17}{'samples':>8}{'s':>7}  {'excited':<9}{'d rms V':>18}"
               f"{'u mean V':>18}{'u std V':>18}{'sat.':>8}{'slack':>7}{'T off. N':>10}{'T N/s':>10}{'V m/s':>8}")
    for s in summaries:
        exc = "+".join(f"u{j + 1}" for j in range(2) if s.excited[j]) or ("none" if None not in s.excited else "-")
        pair = lambda v, f=".3g": "/".join(_num(x, f) for x in v)  # noqa: E731 - a formatter of a pair
        out.append(f"  {s.file:<{w}}{s.kind:<17}{s.n_samples:>8}{s.duration_s:>7.3g}  {exc:<9}"
                   f"{pair(s.excitation_rms):>18}{pair(s.input_mean):>18}{pair(s.input_std):>18}"
                   f"{pair(s.saturated_samples, 'd'):>8}{_num(s.slack_samples, 'd'):>7}"
                   f"{_num(s.tension_offset, '+.3g'):>10}{_num(s.tension_drift, '+.3g'):>10}"
                   f"{_num(s.mean_speed, '.3g'):>8}")
    for s in summaries:
        if s.missing:
            out.append(f"  {s.file}: not computed: " + "; ".join(f"{k} ({why})" for k, why in s.missing.items()))
    out.append("clock:" if dataset.findings else "clock: uniform in every run (no jitter, gap or dropped stamp)")
    out += [f"  {f.message}" for f in dataset.findings]
    out += hum_text(a)
    out.append("assessment (tapeid.ident.assess_dataset, read by identify, diagnose and report):")
    for r in a.runs:
        state = f"excluded: {r.reason}" if r.excluded else "uses " + ", ".join(USE_WORDS[u] for u in r.uses)
        out.append(f"  {r.file}: {state}")
        out += [f"    {f.severity}: {f.message}" for f in r.findings if f.severity != "excludes"]
    clock = {f.message for f in dataset.findings}  # printed under "clock:" already
    out += [f"  {f.severity}: {f.message}" for f in a.findings if f.message not in clock]
    op = a.operating_point
    if op is not None:
        out.append(f"  operating point r1 = {op.r1 * 1e3:.2f} mm, r2 = {op.r2 * 1e3:.2f} mm, {op.speed:g} m/s, "
                   f"{op.tension:g} N")
    for command, use in command_uses(a).items():
        runs = f" ({len(use['runs'])} run(s): {_names(use['runs'])})" if use["runs"] else ""
        out.append(f"{command}: {use['why']}{runs}")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    from tapeid.data import load_dataset
    from tapeid.ident import assess_dataset, summarise_runs

    dataset = load_dataset(args.dataset, strict_clock=args.strict_clock)
    summaries = summarise_runs(dataset)
    assessment = assess_dataset(dataset)
    if args.json:
        print(json.dumps(check_json(dataset, summaries, assessment), indent=2, allow_nan=False))
    else:
        print(check_text(dataset, summaries, assessment))
    if assessment.refusal is not None:
        print(f"tapeid dataset check: error: {assessment.refusal}", file=sys.stderr)
        return 2
    return 0
