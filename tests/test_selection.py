"""The fitting engine on data it was not tuned to: structure selection, adequacy, honest errors, exactness.

The selection set (tests/selection_set.py) is made here by the virtual lab and by the independent
generator (tapeid.generator2), over random seeds, single effects and pairs, at two operating points;
`identify` never sees the truth.
"""

from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path

import generator2_files
import numpy as np
import pytest
import selection_set as S
from conftest import DATASETS, PAPER_DESIGN, in_workers, one_analysis_per_dataset, tool

from tapeid.artefacts import write_dataset_folder
from tapeid.control import load_design
from tapeid.data import load_dataset, write_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident import Selector, engine_problem, estimate_frf, identify, operating_point_of
from tapeid.ident._selection import assess_adequacy
from tapeid.lab import DATASET_DIGITS, PAPER_FIG4_EFFECTS, Lab, noise_injection
from tapeid.model import PlantModel, air_spring_constant, reference_response, sampled_response

figures = tool("readme_figures")  # README.md quotes the selection set's scores

#: The candidates of the selection; both generators make each of them.
EFFECTS = ("transport_delay", "measurement_delay", "sensor_lag", "amplifier_lag", "torque_mismatch")


@pytest.fixture(scope="module")
def selection_scores():
    """The 32 cases, each made and identified in one of two worker processes (`conftest.in_workers`):
    their scores and trials (`selection_set.run_case`), in the cases' order."""
    scored = in_workers(S.run_case, S.draw_cases(32, seed=2026))
    scores, results = [s for s, _ in scored], [t for _, t in scored]
    print("\n" + S.table(scores))
    return scores, results


@pytest.mark.slow  # 32 datasets made and identified: minutes
def test_selection_set_right_structure_and_parameters(selection_scores):
    scores, _ = selection_scores
    assert len(scores) >= 30
    assert {s.case.generator for s in scores} == {"lab", "generator2"}
    for gen in ("lab", "generator2"):
        assert {(s.case.speed, s.case.tension) for s in scores if s.case.generator == gen} == set(S.POINTS)
    assert any(len(s.case.structure) == 2 for s in scores) and any(len(s.case.structure) == 1 for s in scores)
    right = sum(s.structure_ok for s in scores) / len(scores)
    within = sum(s.ok for s in scores) / len(scores)
    assert right >= 0.95, S.table([s for s in scores if not s.structure_ok])
    assert within >= 0.95, S.table([s for s in scores if not s.ok])


def test_the_readme_quotes_todays_selection_scores(selection_scores):
    """README.md's row of the selection set (right structures, parameters within the tolerances it
    names, a quiet adequacy gate) against this run's scores (tools/readme_figures.py)."""
    scores, _ = selection_scores
    right = [s for s in scores if s.structure_ok]
    values = {"cases": len(scores), "right": len(right), "within": sum(s.ok for s in scores),
              "quiet": sum(s.adequate for s in scores), "K_tol_pct": 100 * S.TOLERANCE["K"][1],
              "delay_tol_ms": 1e3 * S.TOLERANCE["transport_delay"][1], "lag_tol_pct": 100 * S.TOLERANCE["sensor_lag"][1],
              "ratio_tol_pct": 100 * S.TOLERANCE["torque_mismatch"][1]}
    assert S.TOLERANCE["measurement_delay"] == S.TOLERANCE["transport_delay"]
    assert S.TOLERANCE["amplifier_lag"] == S.TOLERANCE["sensor_lag"]
    stale = figures.stale("tests/test_selection.py", values)
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)


def test_no_nested_trial_ends_above_its_parent(selection_scores):
    _, results = selection_scores
    n = 0
    for res in results:
        for t in res.selection:
            if t.action == "add" and t.cost is not None and t.decision != "failed":
                n += 1
                assert t.cost <= t.parent_cost * (1 + 1e-6) + 1e-6, (res.dataset, t)
    assert n > 100


def test_adequacy_gate_quiet_on_every_right_structure(selection_scores):
    scores, _ = selection_scores
    right = [s for s in scores if s.structure_ok]
    assert right and all(s.adequate for s in right), [(s.case.label, s.chi2_ratio) for s in right if not s.adequate]


def _paper_fig4_lab(seed: int, path: Path) -> Path:
    lab = Lab.create(load_design(PAPER_DESIGN), PAPER_FIG4_EFFECTS)
    write_dataset_folder(noise_injection(lab, seed=seed, name=f"fig4-s{seed}").dataset, path, digits=DATASET_DIGITS)
    return path


def fig4_seed(seed: int) -> dict:
    """datasets/make.py's paper-fig4 recipe with ``seed``, identified: what the ten-seeds test reads
    of it (an `Identification` does not pickle; this runs in a worker process)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = _paper_fig4_lab(seed, Path(tmp) / f"s{seed}")
        level = float(np.std(np.concatenate([r.signals["T"] for r in load_dataset(path).runs])))
        res = identify(path)
    return {"level": level, "structure": set(res.structure), "params": dict(res.fit.params),
            "se_K": res.fit.standard_errors["K"], "fisher_K": float(res.fit.se_fisher[res.fit.names.index("K")]),
            "adequate": res.adequate, "reason": res.adequacy.reason}


def test_paper_fig4_recipe_over_ten_seeds_with_honest_errors():
    # datasets/make.py's paper-fig4 recipe (the calibrated Fig. 4 plant) with seeds 11..20, in two
    # worker processes (`conftest.in_workers`)
    K_true = air_spring_constant(2000.0, 600.0, 5.0, 0.28)
    Ks, ses, levels, fisher = [], [], [], []
    for seed, res in zip(range(11, 21), in_workers(fig4_seed, range(11, 21))):
        p = res["params"]
        levels.append(res["level"])
        assert res["structure"] == {"transport_delay", "sensor_lag", "amplifier_lag"}, (seed, res["structure"])
        assert p["K"] == pytest.approx(K_true, rel=0.02), seed
        assert p["sensor_lag.tau"] == pytest.approx(0.006, rel=0.15), seed
        assert p["amplifier_lag.tau"] == pytest.approx(0.003, rel=0.15), seed
        assert abs(p["tau"] - 0.002) < 0.5e-3, seed
        assert res["adequate"], (seed, res["reason"])
        Ks.append(p["K"])
        ses.append(res["se_K"])
        fisher.append(res["fisher_K"])
    scatter = float(np.std(Ks, ddof=1))
    se = float(np.mean(ses))
    # The recipe sets the injection by pilot runs, so the tension variation differs from seed to
    # seed (+-10 %), and the air film's compliance (c ~ T^-2/3, averaged over 0.5 s) makes the
    # linearised K depend on it: a difference between datasets that no single dataset shows. The
    # scatter the reported error must match is the one at a given level (regression residual).
    X = np.column_stack([np.ones(len(Ks)), np.square(levels)])
    resid = np.asarray(Ks) - X @ np.linalg.lstsq(X, np.asarray(Ks), rcond=None)[0]
    at_level = float(np.sqrt(np.sum(resid**2) / (len(Ks) - 2)))
    print(f"\nK over 10 seeds: mean {np.mean(Ks):.2f} N/m, scatter {scatter:.3f} (at a given tension variation "
          f"{at_level:.3f}; correlation with it {np.corrcoef(levels, Ks)[0, 1]:.2f}), mean reported se {se:.3f} "
          f"(Fisher alone {np.mean(fisher):.3f})")
    assert 0.5 <= at_level / se <= 2.0
    assert scatter / np.mean(fisher) > 2.0  # the Fisher error alone would understate it


@pytest.fixture(scope="module")
def fig4_band():
    """paper-fig4, its measured response in 2-150 Hz (the covariance of a real experiment) and its operating point."""
    ds = load_dataset(DATASETS / "paper-fig4")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frf = estimate_frf(ds).select(2.0, 150.0)
    return ds, frf, operating_point_of(ds)


def test_noise_free_sampled_response_is_fitted_without_bias(fig4_band):
    # a known plant with every effect, its exact sampled response as the "measurement", the
    # covariance of paper-fig4's FRF: the fit must return it (bias < 0.1 standard error)
    ds, frf, op = fig4_band
    truth = {"K": 650.0, "D": 1.7, "transport_delay.tau": 0.0023, "measurement_delay.tau": 0.0011,
             "sensor_lag.tau": 0.005, "amplifier_lag.tau": 0.0031, "torque_mismatch.ratio": 1.06}
    plant = ds.plant.with_values(K=truth["K"], D=truth["D"])
    effects = ("transport_delay", "measurement_delay", "sensor_lag", "amplifier_lag", "torque_mismatch")
    pm = PlantModel(plant, effects, {k: v for k, v in truth.items() if "." in k}, 1.0, op, 1 / ds.sample_rate_hz)
    G = pm.response(frf.freqs_hz)
    problem = engine_problem(frf.freqs_hz, 1 / ds.sample_rate_hz, ds.plant, op)
    data = problem.data(G, frf.covariance, ds.plant, op)
    free = ("K", "D") + tuple(k for k in truth if "." in k)
    sol = problem.solve(data, {"K": 600.0, "D": 2.0, "transport_delay.tau": 0.002, "measurement_delay.tau": 0.001,
                               "sensor_lag.tau": 0.006, "amplifier_lag.tau": 0.003, "torque_mismatch.ratio": 1.0},
                        free)
    assert sol.ok, sol.status
    cov = np.linalg.inv(problem.fisher(sol, data))
    for i, name in enumerate(free):
        bias = sol.value(name) - truth[name]
        assert abs(bias) < 0.1 * math.sqrt(cov[i, i]), (name, bias, math.sqrt(cov[i, i]))
    assert 2 * sol.cost < 1e-6  # the exact model reproduces its own response


def test_exact_sampled_response_matches_the_independent_reference():
    lin = PlantModel(load_dataset(DATASETS / "paper-fig4").plant, ("transport_delay", "sensor_lag", "amplifier_lag",
                                                                    "measurement_delay"),
                     {"transport_delay.tau": 0.0027, "measurement_delay.tau": 0.0013, "sensor_lag.tau": 0.006,
                      "amplifier_lag.tau": 0.003}, 1.0, operating_point_of(load_dataset(DATASETS / "paper-fig4")),
                     0.002)
    f = np.linspace(0.5, 240.0, 200)
    lm = lin.linear()
    keep = [i for i, n in enumerate(lm.state_names) if not n.startswith("theta")]
    A, B, C = lm.A[np.ix_(keep, keep)], lm.B[keep], lm.C[:, keep]
    ref = reference_response(A, B, C, f, 0.002, lm.delay, lm.delay + lm.output_delay)
    got = sampled_response(A, B, C, lm.D, f, 0.002, lm.delay, lm.delay + lm.output_delay)
    assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-6
    assert np.max(np.abs(lin.response(f) - ref) / np.abs(ref)) < 1e-6


def test_adequacy_gate_fires_on_an_effect_the_model_cannot_express(fig4_band):
    # a load-cell mounting mode (80 Hz, zeta 0.08) on the T channels of an otherwise right plant,
    # measured with paper-fig4's noise: no structure of the engine expresses it
    ds, frf, op = fig4_band
    pm = PlantModel(ds.plant.with_values(K=600.0), ("transport_delay", "sensor_lag"),
                    {"transport_delay.tau": 0.002, "sensor_lag.tau": 0.005}, 1.0, op, 1 / ds.sample_rate_hz)
    G = pm.response(frf.freqs_hz)
    s = 2j * np.pi * frf.freqs_hz
    wr = 2 * np.pi * 80.0
    G[:, 1, :] *= (wr**2 / (s**2 + 2 * 0.08 * wr * s + wr**2))[:, None]
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(frf.covariance)
    noise = L @ ((rng.normal(size=(len(G), 4, 1)) + 1j * rng.normal(size=(len(G), 4, 1))) / math.sqrt(2))
    G_meas = G + np.swapaxes(noise[:, :, 0].reshape(-1, 2, 2), 1, 2)
    problem = engine_problem(frf.freqs_hz, 1 / ds.sample_rate_hz, ds.plant, op)
    data = problem.data(G_meas, frf.covariance, ds.plant, op)
    sel = Selector(problem, data, ("K", "D")).run(["transport_delay"],
                                                   ["measurement_delay", "sensor_lag", "amplifier_lag",
                                                    "torque_mismatch"])
    a = assess_adequacy(problem, data, sel.solution, sel.dof, G_meas, frf.covariance)
    assert not a.adequate and a.ratio > 2 * a.limit, a
    # the T channels carry the misfit (the fit bends the plant to the mode, so V takes a little)
    print("\nload-cell mode: 2V/nu", round(a.ratio, 1), {k: round(v, 2) for k, v in a.channel_ratio.items()})
    assert min(a.channel_ratio["u1->T"], a.channel_ratio["u2->T"]) > 10 * max(a.channel_ratio["u1->V"],
                                                                              a.channel_ratio["u2->V"])
    # and without the mode the same noise is adequate
    G_ok = pm.response(frf.freqs_hz) + np.swapaxes(noise[:, :, 0].reshape(-1, 2, 2), 1, 2)
    data = problem.data(G_ok, frf.covariance, ds.plant, op)
    sel = Selector(problem, data, ("K", "D")).run(["transport_delay"], ["measurement_delay", "sensor_lag"])
    assert assess_adequacy(problem, data, sel.solution, sel.dof, G_ok, frf.covariance).adequate
    assert set(sel.members) == {"transport_delay", "sensor_lag"}


def test_unknown_or_unidentifiable_fit_names_list_the_valid_ones():
    for bad in (["K", "wobble"], ["K", "air_entrainment.tau_air"], ["K", "coulomb_friction.C"]):
        with pytest.raises(ParameterError, match=r"cannot be identified.*valid names are .*sensor_lag"):
            identify(DATASETS / "nominal-noise", parameters=bad)


def test_band_above_nyquist_is_refused():
    with pytest.raises(ParameterError, match="Nyquist frequency 250 Hz"):
        identify(DATASETS / "nominal-noise", band_hz=(2.0, 300.0))


def test_a_dataset_without_a_usable_run_is_named(tmp_path):
    """Start-up runs are fitted in the time domain (tests/test_logs.py); fault runs alone leave nothing."""
    ds = load_dataset(DATASETS / "paper-startup")
    runs = [({"file": f"run-{k:02d}.csv", "kind": "fault", "r1": r.r1, "r2": r.r2},
             {"t": np.asarray(r.t), **{c: np.asarray(v) for c, v in r.signals.items()}}) for k, r in enumerate(ds.runs)]
    path = write_dataset(tmp_path / "faults", "faults", ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point)
    with pytest.raises(DatasetError, match=r"too few usable runs: 0 usable noise-injection run\(s\) of 0 \(at least 2 give "
                       r"the frequency response\) and no usable start-up, steady or other run \(kinds present: fault\)"):
        identify(path)


def test_an_unexcited_input_is_refused_with_a_reason(tmp_path):
    ds = load_dataset(DATASETS / "nominal-noise")
    runs = []
    for k, r in enumerate(ds.runs_of_kind("noise_injection")):
        cols = {"t": np.asarray(r.t), **{c: np.asarray(v).copy() for c, v in r.signals.items()}}
        cols["u2"] = cols["u2"] - cols["d2"]  # input 2 not excited
        cols["d2"] = np.zeros_like(cols["d2"])
        runs.append(({"file": f"run-{k:02d}.csv", "kind": "noise_injection", "r1": r.r1, "r2": r.r2}, cols))
    path = write_dataset(tmp_path / "unexcited", "unexcited", ds.sample_rate_hz, runs, ds.plant_table,
                         ds.operating_point)
    with pytest.raises(DatasetError, match=r"input u2 is not excited .* K, D, the delays and the lags cannot be "
                                           r"identified"):
        identify(path)


def test_a_load_cell_resonance_fails_the_gate_and_strict_exits_3(tmp_path, capsys):
    # generator2's load-cell mounting mode: no structure of the library expresses it
    from tapeid.cli import main

    generator2_files.make_dataset(tmp_path / "loadcell", {"load_cell_resonance": {"f_hz": 85.0, "zeta": 0.1}}, seed=4)
    # the two command runs render one analysis (what --strict changes is the exit status alone)
    with one_analysis_per_dataset() as analyses:
        assert main(["identify", str(tmp_path / "loadcell"), "--strict", "-q"]) == 3
        err = capsys.readouterr().err
        assert err.count("warning:") == 1 and "inadequate" in err
        assert main(["identify", str(tmp_path / "loadcell"), "-q"]) == 0  # without --strict: a warning only
        assert capsys.readouterr().err.count("warning:") == 1
    # that analysis's identification (the commands' one, not a second fit of the same data)
    (res,) = [value for key, (value, _) in analyses.items() if key[0] == "identify"]
    assert not res.adequate and res.adequacy.ratio > 2 * res.adequacy.limit
    assert res.to_json()["adequate"] is False and "misses the data" in res.to_json()["adequacy"]["reason"]


def test_every_trial_is_recorded_with_status_and_decision():
    res = identify(DATASETS / "paper-fig4", jackknife=False)
    doc = res.to_json()
    assert doc["adequate"] is True and doc["structure"] == ["transport_delay", "sensor_lag", "amplifier_lag"]
    decisions = {t["decision"] for t in doc["selection"]}
    assert {"start", "taken", "rejected", "kept"} <= decisions
    for t in doc["selection"]:
        assert t["solver_status"] and t["threshold"] > 10
        if t["decision"] in ("taken", "rejected", "kept", "dropped"):
            assert t["cost"] is not None and t["lr"] is not None
    assert doc["solver_status"] == res.fit.status
    # the engine is built once: a second dataset on the same grid reuses it
    from tapeid.ident import _engine as engine
    n = len(engine._CACHE)
    identify(DATASETS / "nominal-noise", jackknife=False)
    assert len(engine._CACHE) == n
