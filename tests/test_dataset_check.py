"""``tapeid dataset check DIR``: what tapeid sees in a dataset before any work (issue 23, item 3).

On every shipped dataset and on copies of paper-fig4 with a jittered clock, a gap, a slack run and
no logged injection: the runs, kinds, rates and excitation found, the loader's clock records and
the runs the assessment (`tapeid.ident.assess_dataset`) gives each command; ``--json`` says the
same as the text.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tapeid.cli import main

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
FIG4 = DATASETS / "paper-fig4"


def check(capsys, folder, *extra):
    """(exit status, text, JSON document, stderr) of ``tapeid dataset check folder``."""
    code = main(["dataset", "check", str(folder), *extra])
    text, err = capsys.readouterr()
    code_json = main(["dataset", "check", str(folder), "--json", *extra])
    doc = json.loads(capsys.readouterr().out)
    assert code_json == code
    return code, text, doc, err


def edited_copy(dest, edit, source=FIG4):
    """A copy of ``source`` with ``edit(run_index, lines) -> lines`` applied to each run file."""
    shutil.copytree(source, dest)
    for p in sorted(dest.glob("run-*.csv")):
        p.write_text("\n".join(edit(int(p.stem[-2:]), p.read_text().splitlines())) + "\n")
    return dest


def agrees(text, doc):
    """Every run of the JSON is a line of the text with its kind and sample count, and each command's
    runs and reason are the text's."""
    lines = text.splitlines()
    for run in doc["runs"]:
        assert any(ln.split()[:1] == [run["run"].split()[0]] and run["kind"] in ln and f" {run['samples']} " in ln
                   for ln in lines), run["run"]
    for command, use in doc["commands"].items():
        (line,) = [ln for ln in lines if ln.startswith(f"{command}: ")]
        assert use["why"] in line and (not use["runs"] or f"({len(use['runs'])} run(s): " in line)


@pytest.mark.parametrize("name, kind, n_runs, samples, source, estimator, offset_n", [
    ("paper-fig4", "noise_injection", 20, 1024, "frequency_response", "instrumented", 0.002),
    # the nominal plant's tension loop runs at x0.03 of the design's gain: its mean is ~10 mN high
    ("nominal-noise", "noise_injection", 20, 1024, "frequency_response", "instrumented", 0.015),
    ("paper-startup", "startup", 3, 500, "time_fit", None, 0.005),
])
def test_every_shipped_dataset(capsys, name, kind, n_runs, samples, source, estimator, offset_n):
    code, text, doc, err = check(capsys, DATASETS / name)
    assert code == 0 and err == ""
    assert doc["sample_rate_hz"] == 500.0 and doc["clock"] == []
    assert [(r["kind"], r["samples"], r["duration_s"]) for r in doc["runs"]] == [(kind, samples, samples / 500)] * n_runs
    assert text.startswith(f"{name} ({DATASETS / name}): {n_runs} run(s) at 500 Hz: {n_runs} {kind}\n")
    assert "clock: uniform in every run" in text
    a = doc["assessment"]
    assert (a["source"], a["estimator"], a["refusal"]) == (source, estimator, None)
    files = [f"run-{i:02d}.csv" for i in range(n_runs)]
    assert a["used"] == files and a["excluded"] == []
    assert doc["commands"]["identify"]["runs"] == doc["commands"]["diagnose"]["runs"] == files
    for run in doc["runs"]:
        assert run["slack_samples"] == 0 and abs(run["tension_offset_n"]) < offset_n
        for u in ("u1", "u2"):
            assert run["inputs"][u]["saturated_samples"] == 0
            if kind == "noise_injection":
                assert run["inputs"][u]["excited"] is True and 0.05 < run["inputs"][u]["excitation_rms_v"] < 0.1
            else:  # no injection logged: null, and why
                assert run["inputs"][u]["excited"] is None and run["inputs"][u]["excitation_rms_v"] is None
                assert run["null_reasons"][f"{u}.excitation"] == f"d{u[1]} is not logged"
    speeds = [r["mean_speed_m_s"] for r in doc["runs"]]
    assert all(4.6 < v < 5.1 for v in speeds)
    if kind == "startup":
        assert "identify: the time-domain fit of 3 operating run(s)" in text
    else:
        assert "identify: the frequency response of 20 noise-injection run(s), instrumented estimator" in text
    agrees(text, doc)


def test_a_jittered_clock_is_reported_with_its_rms_and_maximum(capsys, tmp_path):
    rng = np.random.default_rng(7)

    def jitter(i, lines):  # run 4's stamps off by up to 10 % of a sample, independently
        if i != 4:
            return lines
        return [lines[0]] + [f"{float(ln.split(',', 1)[0]) + rng.uniform(-0.1, 0.1) / 500:.9f},"
                             + ln.split(",", 1)[1] for ln in lines[1:]]

    code, text, doc, _ = check(capsys, edited_copy(tmp_path / "jitter", jitter))
    assert code == 0
    (f,) = doc["clock"]
    assert (f["file"], f["kind"], f["count"]) == ("run-04.csv", "clock_jitter", 0)
    assert 0.05 < f["values"]["rms"] < 0.065 and 0.09 < f["values"]["max"] < 0.11  # uniform +-0.1: rms 0.0577
    assert f"  {f['message']}" in text.splitlines()
    assert len(doc["assessment"]["used"]) == 20  # jitter excludes nothing
    # the strict reader refuses it: the loader's error, exit 2
    assert main(["dataset", "check", str(tmp_path / "jitter"), "--strict-clock"]) == 2
    assert "run-04.csv" in capsys.readouterr().err


def test_a_gap_splits_its_run_and_is_reported(capsys, tmp_path):
    code, text, doc, _ = check(capsys, edited_copy(tmp_path / "gap", lambda i, ln: ln[:301] + ln[303:] if i == 3
                                                   else ln))
    assert code == 0
    gaps = [f for f in doc["clock"] if f["kind"] == "gap"]
    assert [(f["file"], f["count"]) for f in gaps] == [("run-03.csv", 2)]
    assert gaps[0]["time_s"] == pytest.approx(299 / 500)
    assert gaps[0]["message"] in text
    split = [r for r in doc["runs"] if r["run"].startswith("run-03.csv")]
    assert split and all("segment" in r["run"] for r in split)
    assert sum(r["samples"] for r in split) <= 1022
    agrees(text, doc)


def test_a_slack_run_is_excluded_with_its_count(capsys, tmp_path):
    def slack(i, lines):  # run 7: the tension falls to 1 mN in 100 rows (0.05 * 0.28 N = 14 mN is slack)
        if i != 7:
            return lines
        col = lines[0].split(",").index("T")
        out = list(lines)
        for k in range(401, 501):
            cells = out[k].split(",")
            cells[col] = "0.001"
            out[k] = ",".join(cells)
        return out

    code, text, doc, _ = check(capsys, edited_copy(tmp_path / "slack", slack))
    assert code == 0
    (run7,) = [r for r in doc["runs"] if r["run"] == "run-07.csv"]
    assert run7["slack_samples"] == 100
    assert [r["slack_samples"] for r in doc["runs"] if r["run"] != "run-07.csv"] == [0] * 19
    a = doc["assessment"]
    assert [e["run"] for e in a["excluded"]] == ["run-07.csv"] and "slack" in a["excluded"][0]["reason"]
    assert "run-07.csv" not in doc["commands"]["identify"]["runs"] and len(doc["commands"]["identify"]["runs"]) == 19
    assert f"  run-07.csv: excluded: {a['excluded'][0]['reason']}" in text.splitlines()
    assert "identify: the frequency response of 19 noise-injection run(s)" in text
    agrees(text, doc)


def test_without_the_injection_columns_the_direct_estimator_is_noted(capsys, tmp_path):
    def no_d(i, lines):
        header = lines[0].split(",")
        keep = [j for j, c in enumerate(header) if c not in ("d1", "d2")]
        return [",".join(ln.split(",")[j] for j in keep) for ln in lines]

    code, text, doc, _ = check(capsys, edited_copy(tmp_path / "no-d", no_d))
    assert code == 0
    a = doc["assessment"]
    assert (a["source"], a["estimator"]) == ("frequency_response", "direct")
    assert [f["code"] for f in a["findings"]] == ["direct_estimator"]
    assert "direct estimator (Appendix B)" in text
    assert "identify: the frequency response of 20 noise-injection run(s), direct estimator" in text
    assert all(r["inputs"]["u1"]["excited"] is None and r["null_reasons"]["u1.excitation"] == "d1 is not logged"
               for r in doc["runs"])
    agrees(text, doc)


def test_a_refused_dataset_prints_what_was_found_and_exits_2(capsys, tmp_path):
    def unexcited(i, lines):  # d2 constant in every run: u2 is excited by no run
        col = lines[0].split(",").index("d2")
        out = [lines[0]]
        for ln in lines[1:]:
            cells = ln.split(",")
            cells[col] = "0"
            out.append(",".join(cells))
        return out

    code, text, doc, err = check(capsys, edited_copy(tmp_path / "u2", unexcited))
    assert code == 2
    refusal = doc["assessment"]["refusal"]
    assert "input u2 is not excited" in refusal and err == f"tapeid dataset check: error: {refusal}\n"
    assert all(r["inputs"]["u2"]["excited"] is False and r["inputs"]["u1"]["excited"] is True for r in doc["runs"])
    assert doc["commands"]["identify"] == {"runs": [], "why": f"refused: {refusal}"}
    assert len(doc["runs"]) == 20 and f"identify: refused: {refusal}" in text


def test_a_malformed_dataset_gives_the_loaders_error(capsys, tmp_path):
    folder = edited_copy(tmp_path / "bad", lambda i, ln: [ln[0].replace(",T,", ",tension,")] + ln[1:] if i == 2
                         else ln)
    assert main(["dataset", "check", str(folder)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "run-02.csv" in err and "'T'" in err
