"""The identification job on the shipped lab datasets: the numbers issue 4 asks for."""

from __future__ import annotations

import argparse
import dataclasses
import json
import warnings
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
from conftest import DATASETS, PAPER_DESIGN, PAPER_FIT_PARAMETERS

from tapeid.commands import _identify as identify_command
from tapeid.control import load_design
from tapeid.data import write_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident import assess_dataset, estimate_frf, identify, operating_point_of
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, noise_injection
from tapeid.lab._measurement import NoiseLevels  # the sensor noise the lab draws: hum added to it
from tapeid.model import PlantParameters, TransportModel, linearise, sampled_response


def test_paper_fig4_fit_recovers_the_labs_truth(paper_plant, paper_fig4):
    truth = paper_fig4.truth["reported"]  # the test may look; identify never does
    p = paper_plant.fit.params
    assert p["K"] == pytest.approx(truth["air_entrainment"]["K_eff"], rel=0.05)
    assert abs(p["tau"] - truth["transport_delay"]["tau"]) < 0.5e-3
    assert p["sensor_lag.tau"] == pytest.approx(truth["sensor_lag"]["tau"], rel=0.05)
    assert p["amplifier_lag.tau"] == pytest.approx(truth["amplifier_lag"]["tau"], rel=0.05)
    assert paper_plant.fit.status == "Solve_Succeeded"
    assert 2 * paper_plant.fit.cost / paper_plant.fit.dof < 1.5  # the model explains the data to their noise level
    assert all(0 < paper_plant.fit.standard_errors[n] < 0.05 * abs(p[n]) for n in ("K", "D", "sensor_lag.tau"))
    assert all(paper_plant.crlb[n] > 0 for n in paper_plant.fit.names)


def test_paper_fig4_fitted_model_reproduces_fig4(paper_plant):
    f_mode, lag = paper_plant.fit.tension_mode()
    assert f_mode == pytest.approx(22.0, abs=1.0)
    assert lag == pytest.approx(128.0, abs=10.0)


def test_nominal_noise_instrumented_estimate_covers_the_true_response(nominal_noise):
    ds = nominal_noise
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frf = estimate_frf(ds)
    op = operating_point_of(ds)
    lin = linearise(TransportModel(), ds.plant, op)
    true = sampled_response(lin.A, lin.B, lin.C, lin.D, frf.freqs_hz, 1 / ds.sample_rate_hz, lin.delay, lin.delay,
                            velocity_average=True)
    band = (frf.freqs_hz >= 2) & (frf.freqs_hz <= 100)
    for ch, (o, i) in (("u1->T", (1, 0)), ("u2->T", (1, 1))):
        # 95 % region of a circular complex estimate: |error|^2 / variance < chi2(2 dof, 0.95)/2
        z2 = np.abs(frf.channel(ch) - true[:, o, i]) ** 2 / frf.variance(ch)
        inside = np.mean(z2[band] < 5.991 / 2)
        assert inside >= 0.90, (ch, inside)


def test_nominal_noise_auto_selection_finds_the_nominal_structure_and_reports_the_direct_bias():
    res = identify(DATASETS / "nominal-noise")
    # the lab's nominal plant has no delay and no lag: the start structure's delay is eliminated
    assert set(res.fit.names) == {"K", "D"} and res.structure == ()
    assert res.fit.params["K"] == pytest.approx(PlantParameters().K, rel=0.01)
    assert res.adequate and res.adequacy.ratio < 1.2
    drops = [t for t in res.selection if t.action == "drop" and t.effect == "transport_delay"]
    assert drops and drops[-1].decision == "dropped" and drops[-1].lr < drops[-1].threshold
    b = res.direct_bias
    assert set(b.gain_db) == {"u1->V", "u1->T", "u2->V", "u2->T"}
    assert all(np.isfinite(v) for v in (*b.gain_db.values(), *b.phase_deg.values()))
    doc = res.to_json()
    assert doc["adequate"] is True and doc["structure"] == [] and doc["automatic_structure"] is True
    tried = {t["effect"] for t in doc["selection"] if t["action"] == "add"}
    assert tried == {"measurement_delay", "sensor_lag", "amplifier_lag", "torque_mismatch", "sensor_gain"}
    assert not any(t["decision"] == "taken" for t in doc["selection"])


def test_a_table_ii_value_fitted_by_name_has_its_own_derivatives():
    """The engine's Jacobians and Hessian leave out beta, Kt and J_m (the selection never frees
    them); a fit that names one solves with derivatives that include it: beta of the bare model's
    data recovered within its standard error, which is finite (a zero derivative would make it
    infinite, and IPOPT would not move beta off its start)."""
    res = identify(DATASETS / "nominal-noise", parameters=["K", "D", "beta"], jackknife=False)
    beta, se = res.fit.params["beta"], res.fit.standard_errors["beta"]
    assert 0 < se < 0.01 * PlantParameters().beta
    assert abs(beta - PlantParameters().beta) < 3 * se
    assert res.fit.params["K"] == pytest.approx(PlantParameters().K, rel=0.01)


def test_cli_json_has_the_documented_keys_and_writes_files(tmp_path, capsys):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    identify_command.register(sub)
    args = p.parse_args(["identify", str(DATASETS / "nominal-noise"), "--fit", "K,D,tau", "--json", "-o", str(tmp_path)])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("params", "tension_mode_hz", "phase_lag_at_mode_deg", "cost", "solver_status", "files"):
        assert key in doc
    assert set(doc["params"]["K"]) == {"value", "se", "se_fisher", "se_runs", "unit", "at_bound"}
    assert doc["params"]["K"]["unit"] == "N/m"
    assert doc["params"]["K"]["se"] == max(doc["params"]["K"]["se_fisher"], doc["params"]["K"]["se_runs"])
    assert doc["adequate"] is True and doc["sampling"] == "exact"
    assert doc["tension_mode_hz"] == pytest.approx(46.0, abs=1.0)
    for path in doc["files"].values():
        assert Path(path).is_file() and Path(path).stat().st_size > 0
    saved = json.loads(Path(doc["files"]["fit"]).read_text())
    assert saved["params"]["K"]["value"] == doc["params"]["K"]["value"]


def _tiny_dataset(path, d_scale=1.0, op=True):
    rng = np.random.default_rng(0)
    n = 256
    t = np.arange(n) / 500.0
    runs = []
    for k in range(3):
        d = d_scale * rng.normal(0, 0.05, (n, 2))
        runs.append(({"file": f"run-{k}.csv", "kind": "noise_injection", "r1": 0.013, "r2": 0.019},
                     {"t": t, "u1": 1.4 + d[:, 0], "u2": 1.3 + d[:, 1], "omega1": np.full(n, 384.0),
                      "omega2": np.full(n, 263.0), "T": 0.28 + rng.normal(0, 0.01, n), "d1": d[:, 0], "d2": d[:, 1]}))
    return write_dataset(path, "tiny", 500.0, runs, operating_point={"speed": 5.0, "tension": 0.28} if op else None)


def test_zero_injection_with_the_instrumented_estimator_is_refused(tmp_path):
    path = _tiny_dataset(tmp_path / "zero", d_scale=0.0)
    with pytest.raises((DatasetError, ParameterError), match="d"):
        identify(path, parameters=["K", "D", "tau"])


def test_missing_operating_point_is_refused_naming_the_table(tmp_path):
    path = _tiny_dataset(tmp_path / "noop", op=False)
    with pytest.raises(DatasetError, match=r"\[operating_point\]"):
        identify(path, parameters=["K", "D", "tau"])


def test_mains_hum_is_harmless_its_lines_are_left_out_and_said(paper_plant, paper_fig4):
    # 20 mN at 50 Hz and 5 mN at 100 and 150 Hz on the logged tension, 30 mV at 60 Hz on u1, each
    # run its own phase: the same parameters as without (within half a standard error: the lines
    # left out alone move them by up to 0.33 of one, benchmarks/bench_hum.py), the lines not fitted
    rng = np.random.default_rng(11)
    runs = []
    for r in paper_fig4.runs:
        s = {k: np.array(v) for k, v in r.signals.items()}
        t = np.asarray(r.t)
        for name, f, a in (("T", 50.0, 0.02), ("T", 100.0, 0.005), ("T", 150.0, 0.005), ("u1", 60.0, 0.03)):
            s[name] = s[name] + a * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
        runs.append(dataclasses.replace(r, signals=MappingProxyType(s)))
    said = []
    res = identify(dataclasses.replace(paper_fig4, runs=tuple(runs)), parameters=list(PAPER_FIT_PARAMETERS),
                   progress=said.append)
    bands = res.assessment.excluded_hz
    assert [round((lo + hi) / 2) for lo, hi in bands] == [50, 60, 100, 150]
    f = res.engine[0].freqs
    assert not any(np.any((f >= lo) & (f <= hi)) for lo, hi in bands)
    clean = paper_plant.engine[0].freqs
    inside = np.zeros(len(clean), bool)
    for lo, hi in bands:
        inside |= (clean >= lo) & (clean <= hi)
    assert np.array_equal(f, clean[~inside]) and inside.sum() >= 3 * 8  # 8 lines of 0.49 Hz in a whole band
    for n in paper_plant.fit.names:
        assert abs(res.fit.params[n] - paper_plant.fit.params[n]) < 0.5 * paper_plant.fit.standard_errors[n], n
    assert res.adequate == paper_plant.adequate
    doc = res.to_json()
    (hum,) = [x for x in doc["assessment"]["findings"] if x["code"] == "hum"]
    assert hum["severity"] == "limits" and hum["message"] in doc["notes"]
    assert "in T: 50 Hz 20" in hum["message"] and "in u1: 60 Hz 3" in hum["message"]
    assert any("48.0" in line and "left out of the fit (mains hum)" in line for line in said)


def test_hum_the_controller_sees_biases_the_direct_estimate_unless_its_lines_are_left_out(monkeypatch):
    # the lab's tension sensor hums (20 mN at 50 Hz, 5 mN at 150 Hz) and the tension loop feeds it
    # back: the hum is in T and, through the controller, in u1 and u2, correlated. The direct
    # estimator (no d logged) takes it for the plant's response at those lines: left in, tau is off
    # by some 11 standard errors; left out (as identify does) every parameter stays within one
    # (benchmarks/bench_hum_loop.py prints both estimators)
    plain = NoiseLevels.draw

    def humming(self, rng, n_runs, n_samples):
        d, n = plain(self, rng, n_runs, n_samples)
        t = np.arange(n_samples) / 500.0
        phase = np.random.default_rng(9).uniform(0, 2 * np.pi, (n_runs, 2))
        return d, n + 0.02 * np.sin(2 * np.pi * 50 * t + phase[:, :1]) + 0.005 * np.sin(2 * np.pi * 150 * t
                                                                                          + phase[:, 1:])

    def direct_log(hum):
        if hum:
            monkeypatch.setattr(NoiseLevels, "draw", humming)
        lab = Lab.create(load_design(PAPER_DESIGN), PAPER_FIG4_EFFECTS)
        ds = noise_injection(lab, seed=2, runs=20, gain_scale=(0.5, 0.5)).dataset  # as datasets/paper-fig4
        monkeypatch.setattr(NoiseLevels, "draw", plain)
        runs = [dataclasses.replace(r, signals=MappingProxyType({k: v for k, v in r.signals.items()
                                                                  if k not in ("d1", "d2")})) for r in ds.runs]
        return dataclasses.replace(ds, runs=tuple(runs))

    clean, hummed = direct_log(False), direct_log(True)
    names = list(PAPER_FIT_PARAMETERS)
    base = identify(clean, parameters=names)
    a = assess_dataset(hummed)
    assert a.estimator == "direct" and [round((lo + hi) / 2) for lo, hi in a.excluded_hz] == [50, 150]
    masked = identify(hummed, parameters=names, assessment=a)
    unmasked = identify(hummed, parameters=names, assessment=dataclasses.replace(a, excluded_hz=()))
    z = {n: (masked.fit.params[n] - base.fit.params[n]) / base.fit.standard_errors[n] for n in base.fit.names}
    z_in = {n: (unmasked.fit.params[n] - base.fit.params[n]) / base.fit.standard_errors[n] for n in base.fit.names}
    assert max(abs(v) for v in z.values()) < 1.0, z
    assert abs(z_in["tau"]) > 5.0 and abs(z_in["D"]) > 3.0, z_in
