"""Identification from logs without injection (the time-domain output-error fit of start-up and
steady runs, and what they can and cannot identify) and from multisine datasets, on the lab."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import tool

from tapeid.artefacts import write_dataset_folder
from tapeid.cli import main
from tapeid.commands._identify import summary_table
from tapeid.control import load_design
from tapeid.data import dataset_in_memory, write_dataset
from tapeid.errors import DatasetError
from tapeid.ident import design_multisine, identify
from tapeid.lab import (
    DATASET_DIGITS,
    PAPER_FIG4_EFFECTS,
    Lab,
    lab_plant_model,
    multisine,
    startup,
    steady,
)
from tapeid.lab._experiments import DATASET_COLUMNS
from tapeid.model import PlantParameters
from tapeid.report import Settings, run_pipeline, write_report

figures = tool("readme_figures")  # README.md quotes these fits (its row of the spring from logs)
ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "design" / "paper.toml"
#: The lab's Fig. 4 plant: K_eff 600 N/m (the spring with the air film at 5 m/s, 0.28 N), input
#: delay 2 ms, sensor lag 6 ms, amplifier lag 3 ms (tapeid/lab/_calibration.py).
TRUTH = {"air_entrainment.K_eff": 600.0, "tau": 2e-3, "sensor_lag.tau": 6e-3, "amplifier_lag.tau": 3e-3}


def _write(path, results, kinds):
    runs = []
    for res, kind in zip(results, kinds):
        meta = {"file": f"run-{len(runs):02d}.csv", "kind": kind, "r1": float(res["r1_true"][0]),
                "r2": float(res["r2_true"][0])}
        runs.append((meta, {"t": res.t, **{c: res[c] for c in DATASET_COLUMNS[kind]}}))
    return write_dataset(path, "logs", 500.0, runs, plant=PlantParameters().as_dict(),
                         operating_point={"speed": 5.0, "tension": 0.28}, digits=9)


@pytest.fixture(scope="module")
def lab():
    return Lab.create(load_design(DESIGN), PAPER_FIG4_EFFECTS)


@pytest.fixture(scope="module")
def logs(lab, tmp_path_factory):
    """Two start-ups from rest (two pairs of radii) and one steady run, 2 s each: no injection."""
    up = startup(lab, radii=((0.013, 0.019), (0.017, 0.015)), duration_s=2.0)
    run = steady(lab, duration_s=2.0, seed=1)
    path = _write(tmp_path_factory.mktemp("logs") / "logs", up.runs + run.runs, ["startup", "startup", "steady"])
    return path, identify(path)


def test_time_domain_fit_of_startup_and_steady_runs(logs):
    _, ident = logs
    fit = ident.fit
    assert fit.method == "time" and ident.frf is None and fit.status == "Converged"
    values = dict(zip(fit.names, fit.values))
    se = dict(zip(fit.names, fit.se))
    # the spring at the operating point: 661 +- 52 N/m on these 6 s (10 % above the lab's 600, 1.2
    # standard errors): the start-ups pass through the stiff tape at rest and the film builds after,
    # so that only the closed-loop response at speed to the sensor noise carries K_eff
    k = values["air_entrainment.K_eff"]
    assert abs(k - 600.0) < 2 * se["air_entrainment.K_eff"] and abs(k - 600.0) < 0.12 * 600.0
    assert se["air_entrainment.K_eff"] < 0.1 * k
    # the start-ups excite the lags and the delay: each within 3 % (0.1 ms for the delay)
    assert abs(values["tau"] - 2e-3) < 1e-4
    assert abs(values["sensor_lag.tau"] - 6e-3) < 0.03 * 6e-3
    assert abs(values["amplifier_lag.tau"] - 3e-3) < 0.03 * 3e-3
    assert abs(values["D"] - 2.0) < 3 * se["D"]
    verdict = {v.name: v for v in ident.identifiability}
    for name in ("tau", "sensor_lag.tau", "amplifier_lag.tau"):
        assert verdict[name].identifiable, verdict[name]
    # one verdict per quantity: the film's K_eff is the spring at 5 m/s, identifiable as a
    # parameter exactly when the operating point's verdict says so (else its reason points there)
    at_op = verdict.get("K_eff at 5 m/s")
    assert verdict["air_entrainment.K_eff"].identifiable == (at_op is None or at_op.identifiable)
    if at_op is not None and not at_op.identifiable:
        assert "(see K_eff at 5 m/s)" in verdict["air_entrainment.K_eff"].reason
    # the film's time constant: 0.44 +- 0.08 s (the lab's 0.5), above the 10 % the verdict asks for
    assert not verdict["air_entrainment.tau_air"].identifiable
    assert "fitted all the same" in verdict["air_entrainment.tau_air"].reason
    # the spring softens over the run: the film is taken against the plain spring by far
    film = next(t for t in ident.selection if t.effect == "air_entrainment")
    assert film.decision == "taken" and "likelihood ratio" in film.note
    # README.md's row of these runs (tools/readme_figures.py)
    stale = figures.stale("tests/test_logs.py::test_time_domain_fit_of_startup_and_steady_runs",
                          {"lr": film.lr, "threshold": film.threshold, "K_eff": k, "se": se["air_entrainment.K_eff"],
                           "bound_pct": 100 * se["air_entrainment.K_eff"] / k})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)
    assert "spring: the air film (likelihood ratio" in summary_table(ident)
    # the lab has no measurement delay: the runs tell (V witnesses the input delay), and it is left out
    assert verdict["measurement_delay.tau"].identifiable and verdict["measurement_delay.tau"].value < 3e-4
    assert "left out" in verdict["measurement_delay.tau"].reason and "measurement_delay" not in ident.structure
    assert ident.adequate and ident.adequacy.ratio < 1.2
    # issue 24's Fig. 4 check: K_eff within 5 % of 600 N/m or called not identifiable at 5 m/s with
    # the experiment to run (here 662 +- 52 N/m: observed at 5 m/s, but to 8 %)
    assert abs(k - 600.0) < 0.05 * 600.0 or (at_op is not None and not at_op.identifiable), at_op
    if at_op is not None:
        assert "not identifiable to 5 %" in at_op.reason and "tapeid excite --steps" in at_op.reason
        assert "K_eff at 5 m/s" in summary_table(ident)
    doc = ident.to_json()
    assert doc["method"] == "time" and doc["estimator"] == "output-error" and doc["solver_status"] == "Converged"
    assert set(doc["params"]["D"]) >= {"value", "se", "unit"} and doc["params"]["D"]["unit"] == "N s/m"
    assert doc["adequate"] is True and doc["identifiability"][0]["name"] == "air_entrainment.K_eff"
    json.dumps(doc, allow_nan=False)


def test_startups_of_a_plain_spring_give_k_and_no_air_film(tmp_path):
    """The Fig. 4 plant without its air film (a tape that entrains none): the same runs give the
    tape's spring K = E h w / L of the plant table (2010 N/m) within 2 % (one seed: the README says so), and no film."""
    plain = tuple(e for e in PAPER_FIG4_EFFECTS if not e.startswith("air_entrainment"))
    lab = Lab.create(load_design(DESIGN), plain)
    up = startup(lab, radii=((0.013, 0.019), (0.017, 0.015)), duration_s=2.0)
    run = steady(lab, duration_s=2.0, seed=1)
    ident = identify(_write(tmp_path / "plain", up.runs + run.runs, ["startup", "startup", "steady"]))
    values = dict(zip(ident.fit.names, ident.fit.values))
    se = dict(zip(ident.fit.names, ident.fit.se))
    k_true = PlantParameters().K
    # 1991 +- 21 N/m against 2010: the start-ups swing the tension through the tape's resonance
    assert abs(values["K"] - k_true) < 0.05 * k_true and abs(values["K"] - k_true) < 3 * se["K"]
    assert se["K"] < 0.02 * k_true
    assert "air_entrainment" not in ident.structure and ident.structure[0] == "transport_delay"
    film = next(t for t in ident.selection if t.effect == "air_entrainment")
    assert film.decision == "rejected" and "spring: plain, no air film" in summary_table(ident)
    stale = figures.stale("tests/test_logs.py::test_startups_of_a_plain_spring_give_k_and_no_air_film",
                          {"K": values["K"], "se": se["K"], "K_true": k_true, "film": "air_entrainment" in ident.structure,
                           "worst_timing_error_pct": 100 * max(abs(values[n] / t - 1) for n, t in TRUTH.items()
                                                               if n != "air_entrainment.K_eff")})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)
    assert abs(values["tau"] - 2e-3) < 1e-4
    assert abs(values["sensor_lag.tau"] - 6e-3) < 0.03 * 6e-3
    assert abs(values["amplifier_lag.tau"] - 3e-3) < 0.03 * 3e-3
    assert ident.adequate and all(np.isfinite(ident.fit.se))


def test_a_failed_air_film_trial_keeps_the_plain_spring_and_says_why(lab, tmp_path, monkeypatch):
    """The film's probe is an optional trial: when its replay fails, the plain spring's fit stands."""
    from tapeid.errors import SolverError
    from tapeid.ident import _fit_logs

    plain_probe = _fit_logs._probe

    def failing(plant, op, win, sigma0, film, **options):
        if film:
            raise SolverError("the replay of the logged inputs diverged (non-finite output)", "diverged")
        return plain_probe(plant, op, win, sigma0, film, **options)

    monkeypatch.setattr(_fit_logs, "_probe", failing)
    up = startup(lab, radii=((0.013, 0.019),), duration_s=1.0)
    ident = identify(_write(tmp_path / "one", up.runs, ["startup"]))
    film = next(t for t in ident.selection if t.effect == "air_entrainment")
    assert film.decision == "failed" and film.status == "diverged" and "plain spring is kept" in film.note
    assert "air_entrainment" not in ident.structure and "K" in ident.fit.names
    assert "its fit failed" in summary_table(ident)
    json.dumps(ident.to_json(), allow_nan=False)


def test_a_steady_run_alone_names_the_lags_it_cannot_identify(lab, tmp_path):
    """At speed without injection only the sensor noise fed back moves the plant: too little to see
    a lag of a few ms; the fit says so, with the bound and the reason. Holding them at no lag moves
    the fit beyond the backward step's threshold, so they stay in it (their values no estimates) and
    the spring's error carries their uncertainty."""
    path = _write(tmp_path / "steady", steady(lab, duration_s=2.0, seed=3).runs, ["steady"])
    ident = identify(path)
    verdict = {v.name: v for v in ident.identifiability}
    missing = [n for n in ("sensor_lag.tau", "amplifier_lag.tau") if not verdict[n].identifiable]
    assert missing, verdict
    refused = [t for t in ident.selection if t.action == "drop" and t.decision == "rejected"]
    for n in missing:
        assert "do not excite" in verdict[n].reason or "cannot be told" in verdict[n].reason
        if n in ident.fit.names:                 # kept: held at no lag the fit is worse (the LR says)
            assert "kept in the fit all the same" in verdict[n].reason and refused and refused[0].lr > refused[0].threshold
        else:                                    # held at its neutral value: no lag
            assert "held at no" in verdict[n].reason
    assert "K" in ident.fit.names                 # at one speed the film is steady: K is the spring there


def test_a_measurement_delay_is_fitted_in_the_time_domain(tmp_path):
    """The Fig. 4 plant with the tension measured 2 ms late (V not delayed): the start-ups tell it
    from the input delay, and the fit puts it back."""
    lab = Lab.create(load_design(DESIGN), (*PAPER_FIG4_EFFECTS, "measurement_delay:tau=0.002"))
    up = startup(lab, radii=((0.013, 0.019), (0.017, 0.015)), duration_s=2.0)
    path = _write(tmp_path / "late", up.runs, ["startup", "startup"])
    ident = identify(path)
    values = dict(zip(ident.fit.names, ident.fit.values))
    assert "measurement_delay" in ident.structure
    assert abs(values["measurement_delay.tau"] - 2e-3) < 2e-4 and abs(values["tau"] - 2e-3) < 2e-4
    assert abs(values["sensor_lag.tau"] - 6e-3) < 0.05 * 6e-3


def test_a_dataset_without_a_usable_run_is_named(lab, tmp_path):
    res = steady(lab, duration_s=0.05).runs
    path = _write(tmp_path / "short", res, ["steady"])
    # the assessment's one refusal names each run and why it is left out
    with pytest.raises(DatasetError, match=r"too few usable runs: .*excluded: run-00\.csv: too short \(25 samples"):
        identify(path)


def test_identify_reads_a_multisine_dataset(lab, tmp_path, capsys):
    design = load_design(DESIGN)
    pm = lab_plant_model(lab, 0.013, 0.019, 5.0, 0.28)
    ex = design_multisine(pm, design, pm.operating_point, period=512, periods=2, runs=20)
    write_dataset_folder(multisine(lab, ex).dataset, tmp_path / "ms", digits=DATASET_DIGITS)
    assert main(["identify", str(tmp_path / "ms"), "--json", "-q"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["structure"] == ["transport_delay", "sensor_lag", "amplifier_lag"]
    assert abs(doc["params"]["K"]["value"] - 600.0) < 0.02 * 600.0
    assert doc["params"]["K"]["se_runs"] is not None          # the jackknife over the realisations
    assert doc["adequate"] is True                              # 2V/nu against 9/(9 - 4) for 10 realisations
    assert doc["adequacy"]["limit"] > 1.8


def test_report_includes_the_time_domain_fit(logs, tmp_path):
    path, _ = logs
    result = run_pipeline(path)
    assert result.ok, result.document["error"]
    doc = write_report(result, tmp_path, Settings())
    section = doc["stages"]["identify"]
    assert section["method"] == "time"
    assert abs(section["fit"]["params"]["air_entrainment.K_eff"]["value"] - 600.0) < 0.12 * 600.0
    assert any(v["name"] == "amplifier_lag.tau" and v["identifiable"] for v in section["fit"]["identifiability"])
    html = (tmp_path / "report.html").read_text()
    assert "Time-domain fit" in html and "What these runs identify" in html
    assert (tmp_path / "report.pdf").stat().st_size > 1000 and (tmp_path / "fit.json").exists()


def test_the_spring_at_the_operating_speed_is_not_claimed_from_runs_elsewhere(lab, tmp_path):
    """Issue 24 item 1: one start-up and a steady run at 0.5 m/s (the dataset's operating point 5 m/s):
    most of the spring's information comes from below 5 m/s, so K_eff at 5 m/s is called not
    identifiable, with where the runs observe the spring and the run that would identify it."""
    up = startup(lab, radii=((0.013, 0.019),), duration_s=2.0)
    slow = steady(lab, duration_s=2.0, speed=0.5, seed=1)
    ident = identify(_write(tmp_path / "slow", up.runs + slow.runs, ["startup", "steady"]))
    verdict = {v.name: v for v in ident.identifiability}
    at_op = verdict["K_eff at 5 m/s"]
    assert not at_op.identifiable
    assert "where these runs observe it" in at_op.reason and "from the tape at rest" in at_op.reason
    assert "speed-step or tension-set-point-step run at 5 m/s" in at_op.reason
    # the experiment named is a command line that runs: tapeid excite --steps ... -o steps
    command = at_op.reason.split("`")[1]
    assert command.startswith("tapeid excite --steps ") and command.endswith(" -o steps")
    argv = command.split()[1:]
    argv[argv.index("--design") + 1] = str(DESIGN)
    argv[argv.index("-o") + 1] = str(tmp_path / "steps")
    assert main([*argv, "-q"]) == 0 and (tmp_path / "steps" / "steps.csv").is_file()
    spring = "air_entrainment.K_eff" if "air_entrainment.K_eff" in ident.fit.names else "K"
    where = ident.observed[spring]
    assert where.share_at_operating_speed < 0.5 and 0.5 < where.speed < 5.0
    doc = ident.to_json()
    assert doc["params"][spring]["observed_at"]["speed_m_s"] == pytest.approx(where.speed)
    assert "K_eff at 5 m/s" in summary_table(ident)
    json.dumps(doc, allow_nan=False)


def test_the_compiled_chain_is_exact_and_equals_casadi_s_virtual_machine():
    # the plain probe's structure (cached by the other tests' fits): the chain's sensitivities are
    # the derivatives of its states and outputs, and the chain without a compiler gives the same
    from tapeid.ident._fit_logs import CANDIDATES
    from tapeid.ident._logs_chain import SensitivityStep  # not on the package face: the fit's chain
    from tapeid.model import STATE_NAMES, OperatingPoint, TransportModel, make_effects, trim

    model = TransportModel(make_effects(CANDIDATES))
    n_dir = 7 + 3 + model.n_states - len(STATE_NAMES)
    step = SensitivityStep.of(model, 2e-3, 4, n_dir)
    assert step.chain is not None  # a C compiler is there (cc): the compiled driver runs
    p = model.parameter_vector(PlantParameters(), {"transport_delay.tau": 2e-3, "measurement_delay.tau": 1e-3,
                                                    "sensor_lag.tau": 6e-3, "amplifier_lag.tau": 3e-3,
                                                    "torque_mismatch.ratio": 1.02})
    k, delay = model.parameter_names.index("K"), model.parameter_names.index("transport_delay.tau")
    x, u = trim(model, PlantParameters(), OperatingPoint(0.013, 0.019, 5.0, 0.28), p)
    R, W = 2, 40
    rng = np.random.default_rng(3)
    x0 = np.tile(x, (R, 1))
    x0[1, 0] *= 1.01
    U = np.asarray(u, float)[None, None, :] * (1 + 0.02 * rng.standard_normal((R, W + 1, 2)))
    S0 = rng.standard_normal((R, model.n_states, n_dir)) * 1e-3
    dP = np.zeros((len(p), n_dir))
    dP[k, 0], dP[delay, 1] = 1.0, 1e-3  # K and the input delay
    dfr, dg = np.zeros(n_dir), np.zeros(n_dir)
    dfr[1] = 1e-3 / 2e-3
    args = (U[:, :-1], U[:, 1:], p, dP, 0.6, dfr, 0.4, dg)
    X, Y, T, S, dY, dT = step.run(x0, S0, *args)
    # a directional derivative: K up by h and the initial state along S0[:, :, 0] by h
    h = 1e-3
    p_h = p.copy()
    p_h[k] += h
    X_h, Y_h, T_h, *_ = step.run(x0 + h * S0[:, :, 0], S0, U[:, :-1], U[:, 1:], p_h, dP, 0.6, dfr, 0.4, dg,
                                 sensitivities=False)
    scale = np.max(np.abs(S[..., 0]))
    assert np.max(np.abs((X_h - X) / h - S[..., 0])) < 1e-4 * scale
    assert np.max(np.abs((T_h - T) / h - dT[..., 0])) < 1e-4 * np.max(np.abs(dT[..., 0]))
    # the virtual machine's chain (no compiler): the same numbers
    vm = SensitivityStep.__new__(SensitivityStep)
    vm.__dict__.update(step.__dict__, chain=None, maps={})
    for a, b in zip(vm.run(x0, S0, *args), (X, Y, T, S, dY, dT)):
        assert np.allclose(a, b, rtol=1e-10, atol=1e-12 * np.max(np.abs(b)))


def _logs_of(name, effects, added=None, seed=0):
    """One 2 s start-up from rest (13/19 mm) and one 2 s steady run at 0.5 m/s of the lab with
    ``effects`` (the plain spring of the plant table), ``added(t, rng)`` [N] on the logged tension."""
    lab = Lab.create(load_design(DESIGN), effects)
    logged = startup(lab, radii=[(0.013, 0.019)], duration_s=2.0, seed=seed).dataset.runs + steady(
        lab, duration_s=2.0, speed=0.5, seed=seed + 1).dataset.runs
    rng = np.random.default_rng(seed + 7)
    runs = []
    for i, r in enumerate(logged):
        signals = dict(r.signals)
        if added is not None:
            signals["T"] = signals["T"] + added(r.t, rng)
        runs.append((dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **signals}))
    return dataset_in_memory(name, 1.0 / lab.closed_loop.dt, runs, plant=PlantParameters().as_dict(),
                             operating_point={"speed": 5.0, "tension": 0.28})


LAGS = ("transport_delay:tau=0.002", "sensor_lag:tau=0.006", "amplifier_lag:tau=0.003")


def test_a_drifting_tension_sensor_gets_an_offset_per_window_and_the_torque_ratio_stays_right():
    """A torque ratio of 1.08 with a tension sensor whose zero drifts (a random walk of 1 mN/sqrt(s)):
    without an offset per window the drift pulled the ratio to 1.0786 +- 0.0003 (-4.4 se; Fisher's
    error 5e-5, -28 of them); the score test asks for the offsets and the ratio comes back within
    3 se of 1.08 (1.0801 +- 7e-5)."""
    drift = lambda t, rng: np.cumsum(rng.normal(0.0, 1e-3 * np.sqrt(t[1] - t[0]), len(t)))  # noqa: E731
    ident = identify(_logs_of("kt-drift", (*LAGS, "torque_mismatch:ratio=1.08"), drift))
    offsets = next(t for t in ident.selection if t.effect == "tension offsets")
    assert offsets.decision == "taken" and offsets.lr > 10 * offsets.threshold, offsets
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    ratio = values["torque_mismatch.ratio"]
    assert abs(ratio - 1.08) < 3 * se["torque_mismatch.ratio"] and se["torque_mismatch.ratio"] < 1e-3
    assert abs(values["tau"] - 2e-3) < 3 * se["tau"] and abs(values["amplifier_lag.tau"] - 3e-3) < 3e-4
    assert ident.adequate


def test_a_sensor_that_holds_its_zero_gets_no_offsets(logs):
    """The Fig. 4 runs (no drift): the score test of the offsets stays below its threshold."""
    _, ident = logs
    offsets = next(t for t in ident.selection if t.effect == "tension offsets")
    assert offsets.decision == "rejected" and offsets.lr < 0.5 * offsets.threshold, offsets


def test_a_measurement_delay_near_the_loop_s_limit_ends_in_the_true_minimum_not_a_neighbour():
    """The lab with 1 ms of measurement delay on top of its 2 ms input delay and 6/3 ms lags (the
    start-up swings down to 0.02 N): every start ended at an input delay of 2.13 ms with the damping
    +12 and the amplifier lag -11 of their errors off, a likelihood ratio of 48 worse than the
    minimum at the truth; the probe's restarts from the lags' typical values (`restarts`) find it."""
    ident = identify(_logs_of("meas-delay", (*LAGS, "measurement_delay:tau=0.001")))
    truth = {"K": PlantParameters().K, "D": PlantParameters().D, "tau": 2e-3, "measurement_delay.tau": 1e-3,
             "sensor_lag.tau": 6e-3, "amplifier_lag.tau": 3e-3}
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    assert set(truth) <= set(values), ident.fit.names
    for name, true in truth.items():
        assert abs(values[name] - true) < 3 * se[name], (name, values[name], se[name])
    assert abs(values["tau"] - 2e-3) < 5e-5 and abs(values["D"] - truth["D"]) < 0.02


def test_the_encoder_speed_compared_as_the_tape_position_has_white_quantisation_noise():
    """V is each reel's quantised angle differenced over a sample: its noise, white on the angle
    (uniform over a count), is lag-1 autocorrelated at -0.5 on V. Its running sum over a window
    (`encoder_position`) is white: unit variance per sample and no correlation between samples
    (its common term, the count before the window, whitened away), the samples a window does not
    count (its tail) left at 0."""
    from tapeid.ident._logs_problem import encoder_position  # not on the package face: the fit's residual

    rng = np.random.default_rng(1)
    n_windows, W, dt, step = 4000, 40, 2e-3, 1.5e-6  # a count of tape [m]
    q = rng.uniform(-0.5, 0.5, (n_windows, W + 1)) * step  # the angle's quantisation, the count before the window first
    v = np.diff(q, axis=1) / dt  # (n_windows, W) [m/s]
    rho_v = np.mean(v[:, 1:] * v[:, :-1]) / np.mean(v ** 2)
    assert -0.53 < rho_v < -0.47
    counted = np.ones((n_windows, W))
    counted[:, W - 5:] = 0.0  # a last window's tail, counted in the window before
    p = encoder_position(v, counted, dt)
    assert np.all(p[:, W - 5:] == 0.0)
    cov = np.cov(p[:, :W - 5], rowvar=False) / (step ** 2 / 12)  # in units of the quantisation's variance
    assert np.allclose(np.diag(cov), 1.0, atol=0.08)
    off = cov[~np.eye(W - 5, dtype=bool)]
    assert np.max(np.abs(off)) < 0.08 and abs(np.mean(off)) < 0.01
    # linear: the Jacobian's columns take the same map
    J = rng.normal(size=(n_windows, W, 3))
    mapped = encoder_position(J, counted, dt)
    assert np.allclose(mapped[:, :, 1], encoder_position(J[:, :, 1], counted, dt))
