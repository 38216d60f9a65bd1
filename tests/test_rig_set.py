"""A slice of the rig-artefact set (tests/rig_set.py; the whole set: benchmarks/bench_rig_set.py).

Four datasets as a test stand writes them, each through ``tapeid identify --json`` and ``tapeid
diagnose --json`` in this process: the lab at 500 Hz with its stamps jittered by up to 10 % of a
sample, 2 samples dropped in 3 runs, a 10-bit tension converter and a [columns] table (T in mN);
generator2 at 1 kHz with 4x the tension noise, a repeated and an out-of-order stamp, shuffled and
extra columns and every run in one CSV with a run column; a NaN sample in one run, which every
command leaves out with its reason; and one in every run, which every command refuses with one
message. Each command is right (identify: the structure, and K and the effects'
parameters within the selection set's tolerances; diagnose: the chain of the true effects) and the
two agree on the runs they use.
"""

from __future__ import annotations

import json

import pytest
import rig_set as R
from conftest import in_workers

from tapeid.data import load_dataset
from tapeid.diagnose import analyse

pytestmark = pytest.mark.slow

SLICE = ("L5-combo", "G1k-combo", "G5-nan", "G5-nan-all")


@pytest.fixture(scope="module")
def simulations() -> dict:
    """The module's simulations, shared between its fixtures (`rig_set.simulate`'s cache): G5-nan,
    G5-nan-all and the clock fits' three G5 cases are one generator2 simulation, made once."""
    return {}


@pytest.fixture(scope="module")
def scored(tmp_path_factory, simulations):
    """The slice's datasets, built here; each through both commands in one of two worker processes
    (`conftest.in_workers`), each command computing its own analysis as on the command line."""
    root = tmp_path_factory.mktemp("rigset")
    folders = [R.build(R.BY_LABEL[label], root / label, simulations) for label in SLICE]
    return {label: (R.score(R.BY_LABEL[label], o), o) for label, o in zip(SLICE, in_workers(R.run_commands, folders))}


def test_the_slice_holds_three_or_four_artefacts_at_once_on_both_generators_and_rates():
    cases = [R.BY_LABEL[c] for c in SLICE]
    assert {c.generator for c in cases} == {"lab", "generator2"} and {c.rate_hz for c in cases} == {500.0, 1000.0}
    assert all(3 <= len(c.artefacts) <= 4 for c in cases[:2])


def test_the_whole_set_holds_every_artefact_on_at_least_thirty_datasets():
    assert len(R.CASES) >= 30 and len(R.BY_LABEL) == len(R.CASES)
    seen = {a for c in R.CASES for a in c.artefacts}
    assert seen == set(R.ARTEFACTS)
    alone = {c.artefacts[0] for c in R.CASES if len(c.artefacts) == 1}
    assert alone == set(R.ARTEFACTS)       # each artefact alone, and
    assert sum(len(c.artefacts) >= 3 for c in R.CASES) >= 4   # three or four combined
    assert {(c.generator, c.rate_hz, c.controller) for c in R.CASES} >= {
        ("lab", 500.0, "paper"), ("lab", 1000.0, "paper"), ("lab", 500.0, "stiff"),
        ("generator2", 500.0, "paper"), ("generator2", 1000.0, "paper"), ("generator2", 500.0, "stiff")}
    assert any(not c.effects for c in R.CASES) and any(c.effects for c in R.CASES)


@pytest.mark.parametrize("label", SLICE[:2])
def test_identify_and_diagnose_are_right_and_agree(scored, label):
    s, o = scored[label]
    assert s.agree and s.identify_ok and s.diagnose_ok, s.why
    assert set(s.structure) == set(s.case.effects) == set(s.chain)
    # every true parameter within its tolerance, and within a few of its reported standard errors
    assert set(s.errors) == {"K", *s.case.effects}
    assert all(ok and abs(z) < 4 for _, _, ok, z in s.errors.values()), s.errors
    assert o["identify"]["assessment"]["excluded"] == o["diagnose"]["assessment"]["excluded"] == []


def test_the_clock_and_the_layout_are_read_as_the_format_says(scored):
    lab = scored["L5-combo"][1]["identify"]
    # 2 samples dropped in runs 3, 9, 15: each split, its longer segment used; all 20 runs used
    assert len(lab["assessment"]["used"]) == 20
    g2 = scored["G1k-combo"][1]["identify"]
    assert len(g2["assessment"]["used"]) == 20
    assert g2["operating_point"]["tension"] == pytest.approx(0.28) and g2["dataset"] == "G1k-combo"


def test_a_nan_sample_excludes_its_run_in_every_command(scored):
    s, o = scored["G5-nan"]
    assert s.identify_status == s.diagnose_status == "answered" and s.agree and s.identify_ok, s.why
    for name in ("identify", "diagnose"):
        (gone,) = o[name]["assessment"]["excluded"]
        assert gone["run"] == "run-02.csv" and "non-finite" in json.dumps(gone), gone
    assert len(o["identify"]["assessment"]["used"]) == 19


def test_a_nan_sample_in_every_run_is_refused_by_every_command_with_one_message(scored):
    s, o = scored["G5-nan-all"]
    assert s.identify_status == s.diagnose_status == "refused" and s.agree, s.why
    assert "run-02.csv" in o["err_identify"] and "run-02.csv" in o["err_diagnose"] + str(o["diagnose"])


@pytest.fixture(scope="module")
def clock_fits(tmp_path_factory, simulations):
    """generator2's G5 (a 5 ms sensor lag, 20 runs at 500 Hz) and the same logs with a PC clock's
    stamps (up to 10 % of a sample) and with 2 samples dropped in 3 of the 20 runs: identify's fits,
    in two worker processes."""
    root, labels = tmp_path_factory.mktemp("rigclock"), ("G5", "G5-jitter10", "G5-gaps")
    folders = [R.build(R.BY_LABEL[label], root / label, simulations) for label in labels]
    return {label: o["identify"] for label, o in zip(labels, in_workers(R.run_identify, folders))}


def test_jittered_stamps_leave_the_parameters_within_0_2_standard_errors_of_the_clean_log(clock_fits):
    # tests/test_dataset.py asserts it on the lab's paper-fig4; here on the independent generator
    clean, jittered = clock_fits["G5"], clock_fits["G5-jitter10"]
    assert jittered["structure"] == clean["structure"] == ["sensor_lag"]
    diff = R.compared_with_base(jittered, clean)
    assert set(diff) == {"K", "D", "sensor_lag.tau"} and all(abs(v) < 0.2 for v in diff.values()), diff


def test_gaps_in_3_of_20_runs_leave_the_parameters_within_1_standard_error_of_the_gap_free_log(clock_fits):
    clean, gapped = clock_fits["G5"], clock_fits["G5-gaps"]
    assert gapped["structure"] == clean["structure"] and len(gapped["assessment"]["used"]) == 20
    diff = R.compared_with_base(gapped, clean)
    assert set(diff) == {"K", "D", "sensor_lag.tau"} and all(abs(v) < 1.0 for v in diff.values()), diff


def test_a_direct_response_missed_within_its_closed_loop_bias_bound_is_none_with_a_note(tmp_path):
    # L1ks-combo: the lab at 1 kHz, the stiff controller, no effect, drift + offset and no d columns.
    # The direct estimate misses the nominal model by 45 % (u1->V) and 40 % (u1->T) near 2 Hz, where
    # the feedback dominates; beyond its per-line bias bound only at 1.95 Hz (one line, no band).
    # identify says none; so must the diagnosis, with the miss as a note, not an unexplained gap.
    a = analyse(load_dataset(R.build(R.BY_LABEL["L1ks-combo"], tmp_path / "L1ks-combo")), jackknife=False)
    d = a.diagnosis
    assert a.identification.frf.estimator == "direct" and a.identification.structure == ()
    assert (d.best, d.explained) == ("none", True), d.summary()
    assert not [g for g in d.gaps if "->" in g.channel] and not d.verdict.reasons
    assert {n.split()[0] for n in d.bias_notes} == {"u1->V", "u1->T"}
    assert all("closed-loop bias bound" in n and "d logged" in n for n in d.bias_notes)
    assert set(d.bias_notes) <= set(d.to_json()["warnings"])


def test_60_hz_hum_where_a_reel_turns_near_60_hz_is_not_called_its_eccentricity(tmp_path):
    # G5n-hum60: generator2, no effect, 3 mN of 60 Hz hum in the loop; reel 1 turns at 59-65 Hz.
    # The assessment finds the hum; the reel's line that sweeps through its band is left out of the
    # evidence (before, it was diagnosed as reel 1's eccentricity, e = 0.29 um).
    a = analyse(load_dataset(R.build(R.BY_LABEL["G5n-hum60"], tmp_path / "G5n-hum60")), jackknife=False)
    assert 60 in {round(ln.freq_hz) for ln in a.assessment.hum if ln.signal == "T" and ln.run is None}
    assert a.identification.structure == () and (a.diagnosis.best, a.diagnosis.explained) == ("none", True)
    crossing = [w for w in a.diagnosis.to_json()["warnings"] if "crosses the mains-hum band" in w]
    assert crossing and all("reel 1's once-per-revolution line" in w for w in crossing), crossing
