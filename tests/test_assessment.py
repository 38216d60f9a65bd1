"""The one assessment of a dataset (`tapeid.ident.assess_dataset`): per-run uses and findings, a bad
run excluded (not the dataset), one refusal when too few usable runs remain, the estimator and the
operating point chosen once."""

from __future__ import annotations

import numpy as np
import pytest

from tapeid.data import dataset_in_memory
from tapeid.diagnose._evidence import gather  # the evidence the diagnosis compares models with
from tapeid.errors import DatasetError
from tapeid.ident import (
    HUM_HALF_WIDTH_LINES,
    AssessmentFinding,
    assess_dataset,
    estimate_frf,
    fitted_lines,
    hum_lines,
)


def _edited(ds, edit):
    """``ds`` with ``edit(k, columns) -> columns`` applied to each run's columns."""
    runs = []
    for k, run in enumerate(ds.runs):
        cols = {"t": np.asarray(run.t), **{c: np.array(v) for c, v in run.signals.items()}}
        runs.append(({"file": f"run-{k:02d}.csv", "kind": run.kind, "r1": run.r1, "r2": run.r2}, edit(k, cols)))
    return dataset_in_memory(ds.name, ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point)


def test_a_clean_dataset_uses_every_run_for_the_response(nominal_noise):
    a = assess_dataset(nominal_noise)
    assert a.refusal is None and a.source == "frequency_response" and a.estimator == "instrumented"
    assert len(a.used) == 20 and a.excluded == ()
    # its weak tension loop holds the mean 8-10 mN high: the one line every output says
    assert a.notes == ("tension off its set point in 20 of 20 run(s) holding the set point: +7.82 to +10.2 mN (a "
                       "sensor offset or a loop that does not hold it; the frequency response does not see it)",)
    assert all("frequency_response" in r.uses and "lines" in r.uses for r in a.runs)
    eps = nominal_noise.plant.thickness
    r1 = np.mean([np.mean(r.radii(eps)[0]) for r in nominal_noise.runs])
    assert a.operating_point.r1 == pytest.approx(r1, rel=1e-12)
    assert (a.operating_point.speed, a.operating_point.tension) == (5.0, 0.28)
    assert len(a.dataset.runs) == 20


def test_one_slack_run_is_excluded_not_the_dataset(nominal_noise):
    def slack(k, cols):
        if k == 3:
            cols["T"][500:514] = 0.0  # 14 samples: 1.4 % of the run
        return cols

    a = assess_dataset(_edited(nominal_noise, slack))
    assert a.refusal is None and [r.file for r in a.excluded] == ["run-03.csv"]
    assert "slack" in a.excluded[0].reason and "14 of 1024" in a.excluded[0].reason
    assert len(a.dataset.runs) == 19 and "run-03.csv" not in {r.file.name for r in a.dataset.runs}
    assert a.notes[0].startswith("run-03.csv excluded: the tape is slack")
    assert a.to_json()["excluded"] == [{"run": "run-03.csv", "reason": a.excluded[0].reason}]


def test_runs_exciting_one_input_at_a_time_are_usable(nominal_noise):
    def one_at_a_time(k, cols):
        cols["d2" if k % 2 == 0 else "d1"] = np.zeros_like(cols["d1"])
        return cols

    a = assess_dataset(_edited(nominal_noise, one_at_a_time))
    assert a.refusal is None and a.excluded == () and a.estimator == "instrumented"
    # nominal-noise's weak tension loop holds its mean about 9 mN high: a tension_offset note in each run
    assert {f.code for r in a.runs for f in r.findings} == {"one_input", "tension_offset"}
    assert sum(f.code == "one_input" for r in a.runs for f in r.findings) == 20
    assert all(f.severity == "note" for r in a.runs for f in r.findings)


def test_an_input_no_run_excites_is_one_refusal_naming_it(nominal_noise):
    def no_u2(k, cols):
        cols["d2"] = np.zeros_like(cols["d2"])
        return cols

    a = assess_dataset(_edited(nominal_noise, no_u2))
    assert a.refusal is not None and "input u2 is not excited" in a.refusal
    with pytest.raises(DatasetError, match="u2 is not excited"):
        a.check()


def test_without_the_injection_logged_the_direct_estimator_is_chosen(nominal_noise):
    a = assess_dataset(_edited(nominal_noise, lambda k, c: {n: v for n, v in c.items() if n not in ("d1", "d2")}))
    assert a.refusal is None and a.estimator == "direct" and a.excluded == ()
    assert any(f.code == "direct_estimator" and f.severity == "limits" for f in a.findings)
    assert any("direct estimator" in n for n in a.notes)


def test_too_few_usable_runs_is_one_refusal_naming_them(nominal_noise):
    def unexcited(k, cols):
        cols["d1"] = np.zeros_like(cols["d1"])
        cols["d2"] = np.zeros_like(cols["d2"])
        return cols

    a = assess_dataset(_edited(nominal_noise, unexcited))
    assert a.source is None and len(a.excluded) == 20
    assert "too few usable runs" in a.refusal and "run-00.csv: unexcited" in a.refusal and "run-19.csv" in a.refusal
    assert a.operating_point is not None  # where the refused runs ran, for the report that says so


def test_a_run_with_non_finite_samples_is_excluded(nominal_noise):
    def nan(k, cols):
        if k == 2:
            cols["T"][100] = np.nan
        return cols

    a = assess_dataset(_edited(nominal_noise, nan))
    assert [r.file for r in a.excluded] == ["run-02.csv"] and "non-finite samples in T" in a.excluded[0].reason
    assert np.isfinite(a.operating_point.r1)


def test_dataset_level_findings_fold_in(nominal_noise):
    """Findings another stage makes (the loader's clock records): a run's excluding one leaves that
    run out, a dataset-level one joins the notes."""
    a = assess_dataset(nominal_noise).with_findings([
        AssessmentFinding("clock_gap", "excludes", "a gap of 3 samples in t", "run-05.csv"),
        AssessmentFinding("clock_jitter", "limits", "the clock jitters by 2 % of a sample")])
    assert [r.file for r in a.excluded] == ["run-05.csv"] and len(a.dataset.runs) == 19
    assert "the clock jitters by 2 % of a sample" in a.notes


def _hum(lines, seed=3):
    """``edit`` adding sinusoids ``[(column, f_hz, amplitude), ...]``, each run and line its own phase."""
    rng = np.random.default_rng(seed)

    def edit(k, cols):
        for name, f, amp in lines:
            cols[name] = cols[name] + amp * np.sin(2 * np.pi * f * cols["t"] + rng.uniform(0, 2 * np.pi))
        return cols
    return edit


def test_mains_hum_limits_the_runs_and_its_bands_are_left_out(nominal_noise):
    # nominal-noise's tension is loud near its 50 Hz resonance (the bare model, a weak loop): 40 mN there
    # are 10 times the floor, found in the 20 runs together (20 mN only just); a run alone needs some
    # 100 times its floor (its floor is fitted to fewer lines), which the 30 mV on u2 reach in some runs
    a = assess_dataset(_edited(nominal_noise, _hum([("T", 50.0, 0.04), ("u2", 60.0, 0.03)])))
    assert a.refusal is None and a.excluded == () and len(a.used) == 20
    together = sorted((h.signal, h.nominal_hz) for h in a.hum if h.run is None)
    assert together == [("T", 50.0), ("u2", 60.0)]
    for h in (h for h in a.hum if h.run is None):
        assert h.n_runs == 20 and h.amplitude == pytest.approx(0.04 if h.signal == "T" else 0.03, rel=0.15)
        assert abs(h.freq_hz - h.nominal_hz) < 0.1 and h.unit == ("N" if h.signal == "T" else "V")
    per_run = {h.run for h in a.hum if h.run is not None}
    assert {h.signal for h in a.hum if h.run is not None} == {"u2"} and 3 <= len(per_run) <= 10
    assert all(h.ratio > 80 and h.amplitude == pytest.approx(0.03, rel=0.3) for h in a.hum if h.run is not None)
    assert {r.file for r in a.runs if any(f.code == "hum" for f in r.findings)} == per_run
    half = HUM_HALF_WIDTH_LINES * 500 / 1024
    assert len(a.excluded_hz) == 2
    for (lo, hi), f in zip(a.excluded_hz, (50.0, 60.0)):
        # around each measured frequency of the line (the runs' own and theirs together), merged
        assert 2 * half - 1e-9 <= hi - lo <= 2 * half + 0.3 and (lo + hi) / 2 == pytest.approx(f, abs=0.15)
    (hum,) = [f for f in a.findings if f.code == "hum"]
    assert hum.severity == "limits" and hum.run is None and hum.message in a.notes  # every output says it
    assert all(f.severity == "limits" for r in a.runs for f in r.findings if f.code == "hum")
    doc = a.to_json()
    assert len(doc["hum_lines"]) == len(a.hum) and doc["excluded_hz"] == [list(b) for b in a.excluded_hz]
    # the loader's findings folded in later keep the hum and its bands
    b = a.with_findings([AssessmentFinding("clock_jitter", "note", "jitter", "run-01.csv")])
    assert b.hum == a.hum and b.excluded_hz == a.excluded_hz


def test_a_clean_dataset_has_no_hum_and_its_offset_is_noted(nominal_noise, paper_fig4):
    for ds in (nominal_noise, paper_fig4):
        a = assess_dataset(ds)
        assert a.hum == () and a.excluded_hz == ()
    # nominal-noise's tension sits 8-10 mN above its set point (a weak tension loop), 3 % of it
    notes = [f for r in assess_dataset(nominal_noise).runs for f in r.findings]
    assert len(notes) == 20 and {(f.code, f.severity) for f in notes} == {("tension_offset", "note")}
    assert {f.code for r in assess_dataset(paper_fig4).runs for f in r.findings} == set()


def test_the_fitted_lines_and_the_diagnosis_evidence_leave_the_hum_bands_out(nominal_noise):
    bands = ((48.0, 52.0), (98.0, 102.0))
    frf = estimate_frf(nominal_noise)
    fitted = fitted_lines(frf, (2.0, 150.0), bands)
    f = fitted.freqs_hz
    assert not np.any(((f >= 48) & (f <= 52)) | ((f >= 98) & (f <= 102)))
    whole = frf.select(2.0, 150.0).freqs_hz
    inside = ((whole >= 48) & (whole <= 52)) | ((whole >= 98) & (whole <= 102))
    assert np.array_equal(f, whole[~inside]) and inside.sum() == 2 * 8  # 8 lines of 0.49 Hz in each 4 Hz
    ev = gather(nominal_noise, frf, assess_dataset(nominal_noise).operating_point, (2.0, 150.0), "instrumented", bands)
    assert np.array_equal(ev.frf_band.freqs_hz, f) and ev.excluded_hz == bands
    assert not np.any((ev.frf.freqs_hz >= 48) & (ev.frf.freqs_hz <= 52))


def test_a_periodic_excitations_own_line_at_a_mains_harmonic_is_not_hum(paper_fig4):
    # 30 mV at 50 Hz on u1 is hum, unless the excitation puts a line there (a multisine's grid)
    lines = _edited(paper_fig4, _hum([("u1", 50.0, 0.03)])).runs
    found = [h for h in hum_lines(lines, 500.0) if h.run is None]
    assert [(h.signal, h.nominal_hz) for h in found] == [("u1", 50.0)]
    assert hum_lines(lines, 500.0, excited_hz=[49.0, 50.0, 51.0]) == ()
