"""The blind check's modes (issue 13): what it draws (combos, outside, points, nulls), how it scores
each kind of case, the lab refusing effects outside the library, and a small real run on the
independent generator (tapeid.generator2)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from conftest import DATASETS

import tapeid.diagnose
from tapeid.commands._diagnose import register
from tapeid.data import dataset_in_memory, load_dataset
from tapeid.diagnose import (
    DELAYS,
    OPERATING_RANGES,
    OUTSIDE_RANGES,
    RANGES,
    THICKNESSES,
    _blindcheck,
    draw_scenario,
    generator2_scenario,
    lab_scenario,
    nominal_scenario,
    run_blindcheck,
)
from tapeid.errors import ParameterError, SolverError


def test_draws_combos_outside_and_points_reproducibly():
    rng = np.random.default_rng(4)
    combos = [draw_scenario(rng, combos=True, points=True) for _ in range(40)]
    assert all(c["kind"] == "combination" and 2 <= len(c["effects"]) <= 3 for c in combos)
    assert all(set(c["effects"]) <= set(RANGES) for c in combos)
    assert any(len(c["effects"]) == 3 for c in combos) and any("measurement_delay" in c["effects"] for c in combos)
    for c in combos:
        assert OPERATING_RANGES["speed"][0] <= c["speed"] <= OPERATING_RANGES["speed"][1]
        assert OPERATING_RANGES["tension"][0] <= c["tension"] <= OPERATING_RANGES["tension"][1]
        assert c["thickness"] in THICKNESSES
    assert {c["thickness"] for c in combos} == set(THICKNESSES)
    outside = [draw_scenario(rng, outside=True) for _ in range(30)]
    assert all(c["kind"] == "outside" and any(e in OUTSIDE_RANGES for e in c["effects"]) for c in outside)
    assert {e for c in outside for e in c["effects"] if e in OUTSIDE_RANGES} == set(OUTSIDE_RANGES)
    assert all((c["speed"], c["tension"], c["thickness"]) == (5.0, 0.28, 10e-6) for c in outside)
    assert draw_scenario(np.random.default_rng(9), True, True, True) == draw_scenario(np.random.default_rng(9), True,
                                                                                      True, True)
    n = nominal_scenario(np.random.default_rng(1), points=True)
    assert n["kind"] == "null" and n["effects"] == {}


def test_the_lab_refuses_effects_outside_the_library(capsys):
    with pytest.raises(ParameterError, match="outside the library"):
        lab_scenario({"effects": {"load_cell_resonance": {"f_hz": 80.0, "zeta": 0.1}},
                      "speed": 5.0, "tension": 0.28, "thickness": 10e-6}, 1)
    with pytest.raises(ParameterError, match="generator2"):
        run_blindcheck(1, outside=True, scenario_generator=lab_scenario)
    parser = argparse.ArgumentParser(prog="tapeid")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["blindcheck", "--outside", "--cases", "1", "-q"])
    with pytest.raises(ParameterError, match="generator2"):
        args.func(args)


def _short_copy(name: str = "short"):
    """nominal-noise cut to 200 samples: inadequate data, every answer `none`."""
    ds = load_dataset(DATASETS / "nominal-noise")
    runs = [({"file": f"run-{k:02d}.csv", "kind": r.kind, "r1": r.r1, "r2": r.r2},
             {"t": np.asarray(r.t)[:200], **{c: np.asarray(v)[:200] for c, v in r.signals.items()}})
            for k, r in enumerate(ds.runs)]
    return dataset_in_memory(name, ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point)


def test_scoring_of_each_kind_of_case():
    """Inadequate data answer `none`: nulls right, combinations and outside cases wrong, and the
    tables count them per kind."""
    seen = []

    def gen(scenario, seed):
        seen.append(scenario)
        return _short_copy()

    res = run_blindcheck(4, seed=5, scenario_generator=gen, combos=True, outside=True, points=True, nulls=2)
    assert len(res.cases) == 6 == len(seen)
    t = res.tables()
    kinds = [c.kind for c in res.cases]
    assert kinds.count("null") == 2 and t["nulls"]["n"] == 2 and t["nulls"]["correct"] == 2
    assert t["nulls"]["false_positives"] == 0
    assert t["combos"]["n"] + t["outside"]["n"] == 4 and t["combos"]["correct"] == 0
    # outside cases: `none` is neither unexplained nor placed
    assert t["outside"]["correct"] == 0
    for c in res.cases:
        assert c.point == {k: seen[c.index][k] for k in ("speed", "tension", "thickness")}
        if any(e in DELAYS for e in c.truth_effects):
            assert c.delay_ok is False
    j = res.to_json()
    assert j["tables"] == t and j["n_cases"] == 6


@pytest.mark.slow
def test_a_small_blind_check_of_combinations_at_drawn_operating_points():
    """Two combination cases and a null on the independent generator at drawn operating points and
    tapes: the chains are exactly the truth with every parameter in tolerance, the null is `none`."""
    res = run_blindcheck(2, seed=11, scenario_generator=generator2_scenario(), combos=True, points=True, nulls=1,
                         name="generator2")
    t = res.tables()
    assert t["nulls"]["correct"] == 1
    assert t["combos"]["correct"] == 2, res.summary()


def test_sensor_gain_is_drawn_as_a_three_to_eight_percent_error_either_way():
    """The blind ranges of `sensor_gain` come from its registry entry: a gain 3-8 % high or low, no offset."""
    assert RANGES["sensor_gain"] == {"gain": (1.03, 1.08)}
    rng = np.random.default_rng(2)
    gains = [draw_scenario(rng)["effects"].get("sensor_gain", {}).get("gain") for _ in range(300)]
    gains = [g for g in gains if g is not None]
    assert len(gains) > 15
    assert all(1.03 <= g <= 1.08 or 0.92 <= g <= 0.97 for g in gains)
    assert any(g < 1 for g in gains) and any(g > 1 for g in gains)


def test_a_blind_check_case_of_sensor_gain_is_found_within_one_percent():
    """Seed 15 draws one single case, the tension sensor reading 7 % low (gain 0.929) on the virtual
    lab: the blinded diagnosis names sensor_gain alone, explained, its gain within 1 %."""
    res = run_blindcheck(1, seed=15, scenario_generator=lab_scenario)
    case, = res.cases
    assert case.truth == "sensor_gain" and abs(case.truth_params["gain"] - 0.9292) < 1e-4
    assert case.chain == ("sensor_gain",) and case.best == "sensor_gain" and case.explained, res.summary()
    assert case.correct
    assert abs(case.fitted["gain"] - case.truth_params["gain"]) <= 0.01 * case.truth_params["gain"], case.fitted


def _case_seeds(n: int, seed: int) -> list[int]:
    """The cases' seeds of ``run_blindcheck(n, seed)`` in its default mode (its plan, then the seeds)."""
    rng = np.random.default_rng(seed)
    plan = [draw_scenario(rng) for _ in range(n)]
    return [int(rng.integers(1, 2**31 - 1)) for _ in plan]


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_case_that_raises_is_scored_as_wrong_and_the_check_goes_on(monkeypatch, jobs):
    """Case 1's generation diverges, case 2's diagnosis fails: both are wrong with their one-line
    errors, the other two are scored as usual (inadequate data: `none`), in one process and in two."""
    seeds = _case_seeds(4, 5)
    real = _blindcheck.diagnose

    def gen(scenario, seed):
        if seed == seeds[1]:
            raise SolverError("the fixed-step simulation diverged\n(step 812 of 1024)")
        return _short_copy(f"short-{seed}")

    def diagnose(dataset):
        if dataset.name == f"short-{seeds[2]}":
            raise ValueError("a singular matrix")
        return real(dataset)

    monkeypatch.setattr(_blindcheck, "diagnose", diagnose)
    res = run_blindcheck(4, seed=5, scenario_generator=gen, jobs=jobs)
    assert [c.index for c in res.cases] == [0, 1, 2, 3] and [c.seed for c in res.cases] == seeds
    assert [c.error for c in res.cases] == [None, "generating: SolverError: the fixed-step simulation diverged",
                                             "diagnosing: ValueError: a singular matrix", None]
    assert [c.index for c in res.errored] == [1, 2]
    assert not res.cases[1].correct and not res.cases[2].correct and res.cases[1].best == "error"
    assert [c.best for c in (res.cases[0], res.cases[3])] == ["none", "none"]
    # counted as wrong: the right ones are the nominal cases among 0 and 3
    right = sum(c.truth == "none" for c in (res.cases[0], res.cases[3]))
    assert res.accuracy == right / 4
    j = res.to_json()
    assert j["n_errors"] == 2 and j["tables"]["errors"] == {"n": 2, "cases": [1, 2]}
    assert [c["error"] for c in j["cases"]] == [c.error for c in res.cases]
    summary = res.summary()
    assert "2 errored (scored as wrong)" in summary.splitlines()[0]
    assert f"case   1      single: {res.cases[1].truth} -> ERROR: generating: SolverError: the fixed-step " \
           "simulation diverged" in summary
    assert "case   2      single:" in summary and "-> ERROR: diagnosing: ValueError: a singular matrix" in summary


def test_a_ctrl_c_in_a_case_still_stops_the_blind_check():
    def gen(scenario, seed):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_blindcheck(3, seed=5, scenario_generator=gen)


def test_blindcheck_command_says_how_many_cases_errored(monkeypatch, capsys, tmp_path):
    """``tapeid blindcheck``: the errored case in the summary, on stderr and in blindcheck.json;
    the exit status is their number."""
    seeds = _case_seeds(3, 2)

    def gen(scenario, seed):
        if seed == seeds[0]:
            raise SolverError("the fixed-step simulation diverged")
        return _short_copy()

    monkeypatch.setattr(tapeid.diagnose, "lab_scenario", gen)
    parser = argparse.ArgumentParser(prog="tapeid")
    register(parser.add_subparsers(dest="command"))
    out = tmp_path / "bc"
    args = parser.parse_args(["blindcheck", "--cases", "3", "--seed", "2", "-q", "-o", str(out)])
    assert args.func(args) == 1
    captured = capsys.readouterr()
    assert "ERROR: generating: SolverError: the fixed-step simulation diverged" in captured.out
    assert "tapeid blindcheck: 1 of 3 cases errored (scored as wrong): case 0" in captured.err
    report = json.loads((out / "blindcheck.json").read_text())
    assert report["n_errors"] == 1 and report["cases"][0]["error"].startswith("generating: SolverError")
    assert sorted(p.name for p in (out / "cases").iterdir()) == ["case-001", "case-002"]


def test_a_worker_that_dies_stops_the_check_with_an_error_instead_of_a_wait_for_ever():
    """A forked worker killed in a case (SIGKILL here: out of memory, a SIGINT of its own) sends no
    result: the parent names it within a poll (`WORKER_POLL_S`) instead of waiting on its queue."""
    import os
    import signal
    import time

    from tapeid.diagnose import _blindcheck
    from tapeid.errors import SolverError

    def run_case(i):
        if i == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return f"case {i}"

    seen = []
    t0 = time.perf_counter()
    with pytest.raises(SolverError, match=r"a worker process ended \(exit status -9\) with \d of 4 cases not done"):
        _blindcheck._in_workers(run_case, 4, 2, lambda case, done: seen.append(case))
    assert time.perf_counter() - t0 < 10 * _blindcheck.WORKER_POLL_S + 5
    # the cases done (by the other worker) were told before the error
    assert set(seen) <= {"case 0", "case 2", "case 3"}
    # and all is well when no worker dies: every case, in index order
    assert _blindcheck._in_workers(lambda i: f"case {i}", 4, 2, lambda case, done: None) == \
        ["case 0", "case 1", "case 2", "case 3"]
