"""Parametric fitting (issue 4 item 3): frequency-domain ML and time-domain output error."""

import json

import numpy as np
import pytest

from tapeid.errors import DatasetError, ParameterError, SolverError
from tapeid.ident import (
    FitResult,
    FrequencyDomainFit,
    FrequencyResponse,
    TimeDomainFit,
    TimeRecords,
    response_mode,
    tension_mode,
    whitening,
)
from tapeid.model import (
    OperatingPoint,
    PlantParameters,
    Simulator,
    TransportModel,
    linearise,
    make_effects,
    sampled_response,
    trim,
)

PLANT = PlantParameters.table_ii()
OP = OperatingPoint()
FREQS = np.arange(2, 206) * 500 / 1024  # 0.98 .. 100 Hz at the paper's resolution
TRUTH = {"K": 1500.0, "D": 1.6, "tau": 0.004}


def fd(*args, **kwargs):
    """A fitter for FRFs computed from the continuous model (no zero-order hold to remove)."""
    return FrequencyDomainFit(*args, hold=None, **kwargs)


def _mixing(seed=7):
    rng = np.random.default_rng(seed)
    L = np.eye(4) + 0.3 * (rng.standard_normal((4, 4)) + 1j * rng.standard_normal((4, 4)))
    return L @ L.conj().T / 4  # a correlated, non-diagonal Cov(vec G) shape


def synthetic(lin, freqs=FREQS, rel=0.03, seed=0, scale_T=1.0):
    """FRF of ``lin`` plus circular complex Gaussian noise of a known (correlated) covariance."""
    G = lin.response(freqs)
    G[:, 1, :] *= scale_T
    vec = np.swapaxes(G, 1, 2).reshape(len(freqs), -1)
    level = (rel * np.abs(vec).mean(axis=1)) ** 2
    cov = level[:, None, None] * _mixing()[None]
    rng = np.random.default_rng(seed)
    white = (rng.standard_normal(vec.shape) + 1j * rng.standard_normal(vec.shape)) / np.sqrt(2)
    noise = np.einsum("kij,kj->ki", np.linalg.cholesky(cov), white)
    Gm = np.swapaxes((vec + noise).reshape(len(freqs), 2, 2), 1, 2)
    return FrequencyResponse(freqs, Gm, cov, np.ones((len(freqs), 2)), np.ones(len(freqs)), "instrumented", 20)


def truth_lin(effects=("transport_delay",), values=None, **plant_values):
    plant = PLANT.with_values(**{"K": TRUTH["K"], "D": TRUTH["D"], **plant_values})
    vals = {"transport_delay.tau": TRUTH["tau"], **(values or {})}
    model = TransportModel(make_effects(effects))
    vals = {k: v for k, v in vals.items() if k in model.parameter_names}
    return linearise(model, plant, OP, vals)


@pytest.fixture(scope="module")
def kdtau():
    """One fitter (its NLP built once) and the truth model."""
    return fd(["K", "D", "tau"]), truth_lin()


def test_whitening_gives_the_ml_cost():
    c = _mixing()[None] * 2.0
    Q = whitening(c)[0]
    r = np.array([0.3 + 0.1j, -0.2j, 0.5, 0.1 - 0.4j])
    direct = float(np.real(r.conj() @ np.linalg.solve(c[0], r)))
    eps = Q @ np.concatenate([r.real, r.imag])
    assert 0.5 * eps @ eps == pytest.approx(direct, rel=1e-12)  # r^H C^-1 r = ||eps||^2 / 2


def test_recovers_K_D_tau_within_standard_errors(kdtau):
    fit, lin = kdtau
    fit.fit(synthetic(lin, seed=1), PLANT, OP)
    assert fit.status_ == "Solve_Succeeded"
    for name, truth in TRUTH.items():
        assert abs(fit.params_[name] - truth) < 4 * fit.se_[name], (name, fit.params_[name], fit.se_[name])
        assert 0 < fit.se_[name] < 0.02 * truth
    # ML cost of a right model: 2*cost ~ chi2(dof)
    assert abs(2 * fit.cost_ - fit.result_.dof) < 5 * np.sqrt(2 * fit.result_.dof)


def test_standard_errors_match_the_scatter_and_the_crlb(kdtau):
    fit, lin = kdtau
    z, se = [], []
    for seed in range(10, 18):
        fit.fit(synthetic(lin, seed=seed), PLANT, OP)
        z.append([(fit.params_[n] - TRUTH[n]) / fit.se_[n] for n in TRUTH])
        se.append([fit.se_[n] for n in TRUTH])
    z = np.asarray(z)
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.5 < rms < 1.7, z  # 24 z-scores: rms ~ 1 when the standard errors are honest
    frf = synthetic(lin, seed=0)
    crlb = fit.cramer_rao_bound(frf.freqs_hz, frf.covariance, PLANT, OP, TRUTH)
    np.testing.assert_allclose(np.sqrt(np.diag(crlb)), np.mean(se, axis=0), rtol=0.05)


def test_noise_free_fit_is_exact_with_extra_states():
    # amplifier lag and sensor lag add three states: the rational evaluation must stay exact
    values = {"sensor_lag.tau": 0.003, "amplifier_lag.tau": 0.0008}
    lin = truth_lin(("transport_delay", "sensor_lag", "amplifier_lag"), values)
    frf = synthetic(lin, rel=1e-4)
    fit = fd(["K", "D", "tau", "sensor_lag"], effects=["amplifier_lag"],
                             effect_params={"amplifier_lag.tau": 0.0008}).fit(frf, PLANT, OP)
    assert fit.params_["K"] == pytest.approx(TRUTH["K"], rel=1e-4)
    assert fit.params_["tau"] == pytest.approx(TRUTH["tau"], rel=1e-3)
    assert fit.params_["sensor_lag.tau"] == pytest.approx(0.003, rel=1e-3)


def test_recovers_sensor_lag_and_tension_gain():
    lin = truth_lin(("transport_delay", "sensor_lag"), {"sensor_lag.tau": 0.003})
    frf = synthetic(lin, seed=3, scale_T=1.1)
    fit = fd(["K", "D", "tau", "sensor_lag", "T_gain"]).fit(frf, PLANT, OP)
    truth = dict(TRUTH, **{"sensor_lag.tau": 0.003, "T_gain": 1.1})
    for name, value in truth.items():
        assert abs(fit.params_[name] - value) < 4 * fit.se_[name], (name, fit.params_[name], fit.se_[name])
    assert set(fit.result_.effects) == {"transport_delay", "sensor_lag"}


def test_delay_multimodality_is_handled_by_the_starts(kdtau):
    _, lin = kdtau
    frf = synthetic(lin, seed=4)
    single = fd(["K", "D", "tau"], start={"tau": 0.02}, delay_starts=()).fit(frf, PLANT, OP)
    screened = fd(["K", "D", "tau"], start={"tau": 0.02}).fit(frf, PLANT, OP)
    assert abs(single.params_["tau"] - TRUTH["tau"]) > 1e-3  # a wrong local minimum from 20 ms
    assert single.cost_ > 10 * screened.cost_
    assert abs(screened.params_["tau"] - TRUTH["tau"]) < 4 * screened.se_["tau"]
    assert len(screened.starts_) >= 2


def test_ipopt_failure_raises_solver_error(kdtau):
    _, lin = kdtau
    with pytest.raises(SolverError) as err:
        fd(["K", "D", "tau"], max_iter=1, delay_starts=()).fit(synthetic(lin), PLANT, OP)
    assert err.value.status == "Maximum_Iterations_Exceeded"


def test_bad_input_is_named():
    with pytest.raises(ParameterError, match="'Q'"):
        fd(["K", "Q"]).fit(synthetic(truth_lin()), PLANT, OP)
    with pytest.raises(ParameterError, match="bounds of 'K'"):
        fd(["K", "D"], bounds={"K": (3000.0, 1000.0)}).fit(synthetic(truth_lin()), PLANT, OP)
    frf = synthetic(truth_lin())
    bad = FrequencyResponse(frf.freqs_hz, frf.response, -frf.covariance, frf.coherence, frf.condition_number,
                            "instrumented", 20)
    with pytest.raises(ParameterError, match="not positive definite"):
        fd(["K", "D"]).fit(bad, PLANT, OP)
    with pytest.raises(ParameterError, match="fmin, fmax"):
        fd(["K", "D"], fmin=300.0).fit(frf, PLANT, OP)


def test_json_round_trip_and_fitted_linear_model(kdtau):
    fit, lin = kdtau
    fit.fit(synthetic(lin, seed=5), PLANT, OP)
    doc = json.loads(json.dumps(fit.result_.to_json()))
    assert set(doc["params"]) == {"K", "D", "tau"}
    assert doc["params"]["K"]["unit"] == "N/m" and doc["params"]["tau"]["unit"] == "s"
    assert doc["solver_status"] == "Solve_Succeeded"
    assert doc["model"]["effects"]["transport_delay"]["tau"] == pytest.approx(fit.params_["tau"])
    assert doc["model"]["plant"]["K"] == pytest.approx(fit.params_["K"])
    # the mode as the fitted data show it (sampled data: the held inputs' half-sample delay included)
    hold = fit.result_.hold
    def true_u1_t(f):
        if not hold:
            return lin.response(f)[:, 1, 0]
        return sampled_response(lin.A, lin.B, lin.C, lin.D, f, hold, lin.delay, lin.delay,
                                fit.result_.velocity_average)[:, 1, 0]

    f_true, lag_true = response_mode(true_u1_t, 249.0)
    assert doc["tension_mode_hz"] == pytest.approx(f_true, rel=0.01)
    assert doc["phase_lag_at_mode_deg"] == pytest.approx(lag_true, abs=1.0)
    back = FitResult.from_json(doc)
    np.testing.assert_allclose(back.values, fit.result_.values)
    np.testing.assert_allclose(back.covariance, fit.result_.covariance)
    other = back.linear_model(r1=0.018, r2=0.014)
    assert other.operating_point.r1 == 0.018 and other.delay == pytest.approx(fit.params_["tau"])
    np.testing.assert_allclose(back.linear_model().response(FREQS[:5]),
                               fit.result_.linear_model().response(FREQS[:5]))
    with pytest.raises(ParameterError, match="not a tapeid fit JSON"):
        FitResult.from_json({"params": {}})


def test_nominal_mode_and_lag_match_the_paper():
    # Section II-D: at run time the lag at the resonance was 128 deg, 'about 60 deg greater than expected'
    f, lag = tension_mode(linearise(TransportModel(), PLANT, OP))
    assert 40 < f < 50 and 60 < lag < 76


def _records(R=2, N=300, seed=2):
    truth = PLANT.with_values(K=1600.0, D=1.7)
    model = TransportModel()
    p = model.parameter_vector(truth)
    x0, u0 = trim(model, truth, OP, p)
    rng = np.random.default_rng(seed)
    u = u0[None, None, :] + 0.05 * rng.standard_normal((R, N, 2))
    res = Simulator(model, 0.002, 4).simulate_runs(np.repeat(x0[None], R, 0), u, p)
    y = np.stack([r.y for r in res]) + rng.standard_normal((R, N, 2)) * np.array([1e-3, 2e-3])
    return TimeRecords(u, y, np.repeat([[OP.r1, OP.r2]], R, 0), 0.002)


def test_time_domain_fit_recovers_K_D():
    fit = TimeDomainFit(["K", "D"]).fit(_records(), PLANT, OP)
    for name, truth in (("K", 1600.0), ("D", 1.7)):
        assert abs(fit.params_[name] - truth) < 4 * fit.se_[name], (name, fit.params_[name], fit.se_[name])
        assert fit.se_[name] < 0.01 * truth
    np.testing.assert_allclose(fit.noise_std_, [1e-3, 2e-3], rtol=0.1)  # residual noise estimated
    assert fit.result_.method == "time" and fit.x0_.shape == (2, 3)


def test_time_records_refuse_nan():
    rec = _records(R=1, N=20)
    y = np.array(rec.y)
    y[0, 7, 1] = np.nan
    with pytest.raises(DatasetError, match="run 0, sample 7"):
        TimeRecords(rec.u, y, rec.radii, 0.002)


def simulated_sampled_frf(compile: bool = False):
    """Six simulated runs of Table II with a 2 ms delay (ZOH inputs, 500 Hz, instrumented FRF 1-100 Hz).

    Returns (plant, frf). A very thin tape keeps the radii (the operating point) fixed over the 2 s
    runs: at 10 um r1 drifts by 1.2 mm per run at 5 m/s, which a fit at one operating point cannot
    represent. Shared with benchmarks/bench_fit.py.
    """
    from tapeid.ident import estimate_frf_arrays

    thin = PLANT.with_values(thickness=1e-9)
    model = TransportModel(make_effects(["transport_delay"]))
    truth = thin.with_values(K=TRUTH["K"], D=TRUTH["D"])
    p = model.parameter_vector(truth, {"transport_delay.tau": TRUTH["tau"]})
    x0, u0 = trim(model, truth, OP, p)
    rng = np.random.default_rng(11)
    R, N = 6, 1024
    d = 0.05 * rng.standard_normal((R, N, 2))
    res = Simulator(model, 0.002, 4, compile=compile).simulate_runs(np.repeat(x0[None], R, 0), u0 + d, p)
    y = np.stack([r.y for r in res]) + rng.standard_normal((R, N, 2)) * np.array([2e-4, 2e-3])
    return thin, estimate_frf_arrays(u0 + d, y, d, 500.0, "instrumented").select(1.0, 100.0)


def test_end_to_end_from_simulated_runs_through_the_frf_estimator():
    thin, frf = simulated_sampled_frf()
    # sampled data, held inputs; the simulated velocities are instantaneous samples, not encoder differences
    fit = FrequencyDomainFit(["K", "D", "tau"], hold=0.002, velocity_average=False).fit(frf, thin, OP)
    for name, value in TRUTH.items():
        assert abs(fit.params_[name] - value) < 5 * fit.se_[name], (name, fit.params_[name], fit.se_[name])
    # the sampled-data model the fit used: cost recomputed from FitResult.frequency_response
    r = np.swapaxes(frf.response - fit.result_.frequency_response(frf.freqs_hz), 1, 2).reshape(len(frf.freqs_hz), -1)
    cost = sum(float(np.real(rk.conj() @ np.linalg.solve(ck, rk))) for rk, ck in zip(r, frf.covariance))
    assert cost == pytest.approx(fit.cost_, rel=1e-6)
    assert abs(2 * fit.cost_ / fit.result_.dof - 1) < 0.3  # the sampled-data model explains the data
