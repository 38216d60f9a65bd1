"""``tapeid dataset check DIR``: what tapeid sees in a dataset before any work (issue 23, item 3).

On every shipped dataset and on copies of paper-fig4 with each artefact of a rig's logs: a jittered
clock, a gap, a repeated stamp, mains hum at 50 Hz (and harmonics) and at 60 Hz, a tension offset and
a drift, a slack run, a non-finite sample, a saturated command, one motor excited at a time and no
logged injection; and a generator2 dataset whose eccentricity line sweeps through 60 Hz (not hum).
Asserted: the runs, kinds, rates and excitation found, the loader's clock records, the sensor
artefacts (`tapeid.ident._sensor`) and the runs the assessment (`tapeid.ident.assess_dataset`)
gives each command; ``--json`` says the same as the text.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from generator2_files import make_dataset

from tapeid.cli import main
from tapeid.ident import HUM_HALF_WIDTH_LINES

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


def column_copy(dest, edit, source=FIG4):
    """A copy of ``source`` with ``edit(run_index, columns)`` applied to each run's columns (a dict of
    arrays, edited in place; ``t`` among them), the file rewritten with every value round-tripped."""
    shutil.copytree(source, dest)
    for p in sorted(dest.glob("run-*.csv")):
        header = p.read_text().splitlines()[0].split(",")
        data = np.loadtxt(p, delimiter=",", skiprows=1)
        cols = {c: data[:, j].copy() for j, c in enumerate(header)}
        edit(int(p.stem[-2:]), cols)
        rows = np.column_stack([cols[c] for c in header])
        p.write_text(",".join(header) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows))
    return dest


def hum(lines, seed=5):
    """``edit`` adding sinusoids ``[(column, f_hz, amplitude), ...]``, each run and line its own phase."""
    rng = np.random.default_rng(seed)

    def edit(i, cols):
        for name, f, a in lines:
            cols[name] = cols[name] + a * np.sin(2 * np.pi * f * cols["t"] + rng.uniform(0, 2 * np.pi))
    return edit


def codes(doc, run=None):
    """The finding codes of the assessment's ``run`` (all runs' with None)."""
    return [f["code"] for r in doc["assessment"]["runs"] if run in (None, r["run"]) for f in r["findings"]]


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


@pytest.mark.parametrize("name, kind, n_runs, samples, source, estimator, offset_n, sensor_notes", [
    ("paper-fig4", "noise_injection", 20, 1024, "frequency_response", "instrumented", 0.002, []),
    # the nominal plant's tension loop runs at x0.03 of the design's gain: its mean is 8 to 10 mN
    # high, above 2 % of the set point (and 3 standard errors) in every run: each has its offset note
    ("nominal-noise", "noise_injection", 20, 1024, "frequency_response", "instrumented", 0.015,
     ["tension_offset"] * 20),
    # a start-up passes through its transient: no offset or drift is noted for it
    ("paper-startup", "startup", 3, 500, "time_fit", None, 0.005, []),
])
def test_every_shipped_dataset(capsys, name, kind, n_runs, samples, source, estimator, offset_n, sensor_notes):
    code, text, doc, err = check(capsys, DATASETS / name)
    assert doc["assessment"]["hum_lines"] == [] and doc["assessment"]["excluded_hz"] == []
    assert "hum: no line at 50 or 60 Hz or their harmonics in T, u1, u2 or V" in text.splitlines()
    assert codes(doc) == sensor_notes
    for f in (f for r in doc["assessment"]["runs"] for f in r["findings"]):
        assert f["severity"] == "note" and f"    note: {f['message']}" in text.splitlines()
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


def test_mains_hum_at_50_hz_and_its_harmonics_is_found_and_its_lines_left_out(capsys, tmp_path):
    # 3 mN at 50 Hz and 1 mN at 100 and 150 Hz: below the tension's noise in one run near the
    # 46 Hz resonance, found in the 20 runs together
    lines = [("T", 50.0, 3e-3), ("T", 100.0, 1e-3), ("T", 150.0, 1e-3)]
    code, text, doc, _ = check(capsys, column_copy(tmp_path / "hum50", hum(lines)))
    assert code == 0
    a = doc["assessment"]
    together = {(h["signal"], h["mains_hz"], h["harmonic"]): h for h in a["hum_lines"] if h["run"] is None}
    assert sorted(together) == [("T", 50.0, 1), ("T", 50.0, 2), ("T", 50.0, 3)]
    for (_, _, k), (_, f, amp) in zip(sorted(together), lines):
        h = together[("T", 50.0, k)]
        assert h["n_runs"] == 20 and h["freq_hz"] == pytest.approx(f, abs=0.1) and h["unit"] == "N"
        assert h["amplitude"] == pytest.approx(amp, rel=0.2) and h["p_value"] < 1e-7
    half = HUM_HALF_WIDTH_LINES * 500 / 1024
    assert len(a["excluded_hz"]) == 3
    for (lo, hi), (_, f, _) in zip(a["excluded_hz"], lines):
        assert lo < f < hi and hi - lo == pytest.approx(2 * half)
    (finding,) = [f for f in a["findings"] if f["code"] == "hum"]
    said = re.search(r"in T: 50 Hz ([0-9.]+) mN, 100 Hz ([0-9.]+) mN, 150 Hz ([0-9.]+) mN", finding["message"])
    assert [float(x) for x in said.groups()] == pytest.approx([3.0, 1.0, 1.0], rel=0.2)
    assert finding["severity"] == "limits" and f"  limits: {finding['message']}" in text.splitlines()
    assert f"  T: 50 Hz {said.group(1)} mN at " in text
    assert f"  left out of the fits and the diagnosis: {a['excluded_hz'][0][0]:.2f}-" in text
    assert a["used"] == [f"run-{i:02d}.csv" for i in range(20)]  # hum excludes no run
    assert a["source"] == "frequency_response" and a["estimator"] == "instrumented"
    agrees(text, doc)


def test_strong_hum_at_60_hz_in_the_tension_and_an_input_is_found_in_each_run(capsys, tmp_path):
    edit = hum([("T", 60.0, 20e-3), ("T", 120.0, 5e-3), ("u1", 60.0, 0.03)])
    code, text, doc, _ = check(capsys, column_copy(tmp_path / "hum60", edit))
    assert code == 0
    a = doc["assessment"]
    t60 = [h for h in a["hum_lines"] if h["run"] is not None and h["signal"] == "T" and h["mains_hz"] == 60.0
           and h["harmonic"] == 1]
    assert sorted(h["run"] for h in t60) == [f"run-{i:02d}.csv" for i in range(20)]
    assert all(h["amplitude"] == pytest.approx(0.020, rel=0.15) for h in t60)
    u1 = [h for h in a["hum_lines"] if h["run"] is None and h["signal"] == "u1"]
    assert [(h["mains_hz"], h["harmonic"], h["unit"]) for h in u1] == [(60.0, 1, "V")]
    assert u1[0]["amplitude"] == pytest.approx(0.03, rel=0.2)
    assert not any(h["mains_hz"] == 50.0 for h in a["hum_lines"])
    assert codes(doc).count("hum") == 20 and all(
        f["severity"] == "limits" for r in a["runs"] for f in r["findings"] if f["code"] == "hum")
    assert [round((lo + hi) / 2) for lo, hi in a["excluded_hz"]] == [60, 120]
    assert "    limits: mains hum in T: 60 Hz 20" in text
    agrees(text, doc)


def test_an_offset_and_a_drift_are_noted_for_their_runs(capsys, tmp_path):
    _, _, clean, _ = check(capsys, FIG4)

    def edit(i, cols):
        if i == 5:
            cols["T"] = cols["T"] + 0.020  # reads 20 mN high
        if i == 0:
            cols["T"] = cols["T"] + 0.020 * (cols["t"] - cols["t"].mean())  # drifts by 20 mN/s, no offset
    code, text, doc, _ = check(capsys, column_copy(tmp_path / "trend", edit))
    assert code == 0
    assert codes(doc) == ["tension_drift", "tension_offset"]
    assert codes(doc, "run-00.csv") == ["tension_drift"] and codes(doc, "run-05.csv") == ["tension_offset"]
    run0, run5 = doc["runs"][0], doc["runs"][5]
    assert run5["tension_offset_n"] == pytest.approx(clean["runs"][5]["tension_offset_n"] + 0.020, abs=1e-9)
    assert run0["tension_drift_n_s"] == pytest.approx(clean["runs"][0]["tension_drift_n_s"] + 0.020, abs=1e-6)
    assert run0["tension_offset_n"] == pytest.approx(clean["runs"][0]["tension_offset_n"], abs=1e-6)
    notes = {r["run"]: r["findings"][0] for r in doc["assessment"]["runs"] if r["findings"]}
    assert notes["run-05.csv"]["severity"] == notes["run-00.csv"]["severity"] == "note"
    assert notes["run-05.csv"]["value"] == pytest.approx(run5["tension_offset_n"], abs=1e-9)
    assert notes["run-00.csv"]["value"] == pytest.approx(run0["tension_drift_n_s"], abs=1e-9)
    offset = re.search(r"mean tension is ([-+0-9.]+) mN off the set point 0.28 N", notes["run-05.csv"]["message"])
    assert float(offset.group(1)) == pytest.approx(1e3 * run5["tension_offset_n"], abs=0.05)
    drift = re.search(r"drifts by ([-+0-9.]+) mN/s", notes["run-00.csv"]["message"])
    assert float(drift.group(1)) == pytest.approx(1e3 * run0["tension_drift_n_s"], abs=0.05)
    assert f"    note: {notes['run-00.csv']['message']}" in text.splitlines()
    assert doc["assessment"]["used"] == clean["assessment"]["used"] and doc["assessment"]["hum_lines"] == []
    agrees(text, doc)


def test_a_repeated_stamp_is_dropped_and_reported(capsys, tmp_path):
    code, text, doc, _ = check(capsys, edited_copy(tmp_path / "dup", lambda i, ln: ln[:101] + ln[100:] if i == 2
                                                   else ln))
    assert code == 0
    (f,) = doc["clock"]
    assert (f["file"], f["kind"], f["count"]) == ("run-02.csv", "dropped_stamp", 1)
    assert f"  {f['message']}" in text.splitlines()
    assert doc["runs"][2]["samples"] == 1024 and len(doc["assessment"]["used"]) == 20
    agrees(text, doc)


def test_a_non_finite_sample_in_a_file_excludes_its_run_with_the_reason(capsys, tmp_path):
    # a CSV cell "nan" in a signal: the reader keeps the run and the assessment leaves it out (the
    # dataset is refused only when too few usable runs are left: tests/test_rig_set.py)
    def nan(i, cols):
        if i == 2:
            cols["T"][100] = np.nan
    code, text, doc, err = check(capsys, column_copy(tmp_path / "nan", nan))
    assert code == 0 and err == ""
    assert "  run-02.csv: excluded: non-finite samples in T (1 sample of T, the first at t = 0.2 s)" in text.splitlines()
    (gone,) = doc["assessment"]["excluded"]
    assert gone["run"] == "run-02.csv" and "non-finite samples in T" in json.dumps(gone)
    assert len(doc["assessment"]["used"]) == 19 and "run-02.csv" not in doc["assessment"]["used"]
    agrees(text, doc)


def test_a_saturated_command_excludes_its_run(capsys, tmp_path):
    def clip(i, cols):
        if i == 4:  # u1 stuck at its 97th percentile in 3 % of the samples
            cols["u1"] = np.minimum(cols["u1"], np.quantile(cols["u1"], 0.97))
    code, text, doc, _ = check(capsys, column_copy(tmp_path / "sat", clip))
    assert code == 0
    a = doc["assessment"]
    assert [e["run"] for e in a["excluded"]] == ["run-04.csv"] and "u1 is saturated" in a["excluded"][0]["reason"]
    assert doc["runs"][4]["inputs"]["u1"]["saturated_samples"] == 31  # 3 % of 1024, and the top one
    assert all(r["inputs"]["u1"]["saturated_samples"] == 0 for k, r in enumerate(doc["runs"]) if k != 4)
    assert len(doc["commands"]["identify"]["runs"]) == 19
    agrees(text, doc)


def test_one_motor_excited_at_a_time_uses_every_run(capsys, tmp_path):
    def one(i, cols):
        cols["d2" if i % 2 == 0 else "d1"] = np.zeros_like(cols["d1"])
    code, text, doc, _ = check(capsys, column_copy(tmp_path / "one", one))
    assert code == 0
    a = doc["assessment"]
    assert (a["source"], a["estimator"], a["excluded"]) == ("frequency_response", "instrumented", [])
    assert codes(doc) == ["one_input"] * 20
    assert [r["inputs"]["u1"]["excited"] for r in doc["runs"]] == [k % 2 == 0 for k in range(20)]
    assert [r["inputs"]["u2"]["excited"] for r in doc["runs"]] == [k % 2 == 1 for k in range(20)]
    assert "    note: excites u1 only (d2 is constant)" in text.splitlines()
    assert len(doc["commands"]["identify"]["runs"]) == 20
    agrees(text, doc)


def test_an_eccentricity_line_sweeping_through_60_hz_is_not_hum(capsys, tmp_path):
    # reel 1's once-per-revolution line at 5 m/s: 58-64 Hz over each noise-injection run (r1 13 mm),
    # 44-58 Hz over the steady run; a resonance of the plant near 46 Hz; neither is mains hum
    # (3e-5 m: the line holds some 2000 times the tension's power at 70-80 Hz; the tape stays taut)
    make_dataset(tmp_path / "ecc", {"reel_eccentricity": {"reel": 1, "e": 3e-5}}, 5, runs=8, steady=True)
    code, text, doc, _ = check(capsys, tmp_path / "ecc")
    assert code == 0
    assert doc["assessment"]["hum_lines"] == [] and doc["assessment"]["excluded_hz"] == []
    assert "hum" not in codes(doc)
    assert "hum: no line at 50 or 60 Hz or their harmonics in T, u1, u2 or V" in text.splitlines()
    assert [r["kind"] for r in doc["runs"]] == ["noise_injection"] * 8 + ["steady"]
    assert len(doc["assessment"]["used"]) == 9
    agrees(text, doc)
