"""The fitting engine's frequency-domain ML fit (issue 4 item 3; one engine since issue 22 item 4).

The engine (`tapeid.ident.engine_problem`) is what `identify` and the diagnosis fit with. Here it
fits a known sampled-data plant (`tapeid.model.PlantModel`) from a synthetic FRF with circular
complex Gaussian errors of a known, correlated covariance: the estimates are unbiased, their
standard errors (the inverse Fisher information) match the scatter over noise realisations and
the Cramer-Rao bound, and the cost is the ML cost ``sum_k r_k^H Cov_k^-1 r_k``.
"""

import numpy as np
import pytest

from tapeid.errors import ParameterError
from tapeid.ident import (
    FrequencyResponse,
    Selector,
    Solution,
    engine_problem,
    estimate_frf_arrays,
    inverse_fisher,
    tension_mode,
    whitening,
)
from tapeid.model import (
    OperatingPoint,
    PlantModel,
    PlantParameters,
    Simulator,
    TransportModel,
    linearise,
    make_effects,
    trim,
)

PLANT = PlantParameters.table_ii()
OP = OperatingPoint()
HOLD = 0.002
FREQS = np.arange(2, 206) * 500 / 1024  # 0.98 .. 100 Hz at the paper's resolution
TRUTH = {"K": 1500.0, "D": 1.6, "transport_delay.tau": 0.0045}  # mid-sample: 2.25 periods
FREE = ("K", "D", "transport_delay.tau")


def _mixing(seed=7):
    rng = np.random.default_rng(seed)
    L = np.eye(4) + 0.3 * (rng.standard_normal((4, 4)) + 1j * rng.standard_normal((4, 4)))
    return L @ L.conj().T / 4  # a correlated, non-diagonal Cov(vec G) shape


def truth_response(freqs=FREQS, velocity_average=True):
    """The exact sampled response of the truth (K, D, a 4 ms input delay) on ``freqs``."""
    plant = PLANT.with_values(K=TRUTH["K"], D=TRUTH["D"])
    pm = PlantModel(plant, ("transport_delay",), {"transport_delay.tau": TRUTH["transport_delay.tau"]}, 1.0, OP,
                    HOLD, velocity_average)
    return pm.response(freqs)


def synthetic(G, rel=0.03, seed=0):
    """``G`` plus circular complex Gaussian noise of a known (correlated) covariance: (G_meas, Cov)."""
    vec = np.swapaxes(G, 1, 2).reshape(len(G), -1)
    level = (rel * np.abs(vec).mean(axis=1)) ** 2
    cov = level[:, None, None] * _mixing()[None]
    rng = np.random.default_rng(seed)
    white = (rng.standard_normal(vec.shape) + 1j * rng.standard_normal(vec.shape)) / np.sqrt(2)
    noise = np.einsum("kij,kj->ki", np.linalg.cholesky(cov), white)
    return np.swapaxes((vec + noise).reshape(len(G), 2, 2), 1, 2), cov


@pytest.fixture(scope="module")
def engine():
    """The engine on FREQS (built once) and the truth's response."""
    return engine_problem(FREQS, HOLD, PLANT, OP), truth_response()


def fit(problem, g, cov, plant=PLANT):
    """K, D and the input delay from their screened starts (`Selector.fit_given`); (solution, data)."""
    data = problem.data(g, cov, plant, OP)
    res = Selector(problem, data, ("K", "D")).fit_given(["transport_delay"])
    return res.solution, data


def test_whitening_gives_the_ml_cost():
    c = _mixing()[None] * 2.0
    Q = whitening(c)[0]
    r = np.array([0.3 + 0.1j, -0.2j, 0.5, 0.1 - 0.4j])
    direct = float(np.real(r.conj() @ np.linalg.solve(c[0], r)))
    eps = Q @ np.concatenate([r.real, r.imag])
    assert 0.5 * eps @ eps == pytest.approx(direct, rel=1e-12)  # r^H C^-1 r = ||eps||^2 / 2


def test_whitening_refuses_a_covariance_that_is_not_positive_definite():
    with pytest.raises(ParameterError, match="not positive definite at frequency index"):
        whitening(-_mixing()[None])
    with pytest.raises(ParameterError, match=r"shape \(nf, m, m\)"):
        whitening(np.ones((3, 4, 2)))


def test_inverse_fisher_gives_infinite_variances_never_a_nan():
    cov = inverse_fisher(np.array([[4.0, 2.0], [2.0, 1.0]]))  # one direction the data do not see
    assert np.all(np.isinf(np.diag(cov))) and not np.any(np.isnan(cov))
    np.testing.assert_allclose(inverse_fisher(np.diag([4.0, 1e-4])), np.diag([0.25, 1e4]))


def test_recovers_K_D_tau_within_standard_errors(engine):
    problem, G = engine
    sol, data = fit(problem, *synthetic(G, seed=1))
    assert sol.ok, sol.status
    se = np.sqrt(np.diag(inverse_fisher(problem.fisher(sol, data))))
    for i, name in enumerate(FREE):
        assert abs(sol.value(name) - TRUTH[name]) < 4 * se[i], (name, sol.value(name), se[i])
        assert 0 < se[i] < 0.02 * TRUTH[name]
    dof = problem.n_res - len(FREE)
    assert abs(2 * sol.cost - dof) < 5 * np.sqrt(2 * dof)  # a right model: 2V ~ chi2(nu)


def test_the_cost_is_the_ml_cost_of_the_fitted_response(engine):
    problem, G = engine
    g, cov = synthetic(G, seed=2)
    sol, data = fit(problem, g, cov)
    r = np.swapaxes(g - problem.model_response(sol, data), 1, 2).reshape(len(FREQS), -1)
    direct = sum(float(np.real(rk.conj() @ np.linalg.solve(ck, rk))) for rk, ck in zip(r, cov))
    assert sol.cost == pytest.approx(direct, rel=1e-9)  # V = sum r^H C^-1 r = ||eps||^2 / 2


def test_standard_errors_match_the_scatter_and_the_crlb(engine):
    problem, G = engine
    z, se = [], []
    for seed in range(10, 18):
        g, cov = synthetic(G, seed=seed)
        sol, data = fit(problem, g, cov)
        s = np.sqrt(np.diag(inverse_fisher(problem.fisher(sol, data))))
        z.append([(sol.value(n) - TRUTH[n]) / s[i] for i, n in enumerate(FREE)])
        se.append(s)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.5 < rms < 1.7, z  # 24 z-scores: rms ~ 1 when the standard errors are honest
    # the Cramer-Rao bound: the Fisher information at the truth (its trim solved with every slot held)
    _, cov = synthetic(G, seed=0)
    data = problem.data(G, cov, PLANT, OP)
    at_truth = problem.solve(data, TRUTH, ())
    # the engine's model is the truth's, but for its lags held at their neutral 1 us (not 0)
    assert at_truth.ok and 2 * at_truth.cost < 0.01 * problem.n_res
    crlb = inverse_fisher(problem.fisher(Solution(at_truth.theta, at_truth.z, 0.0, at_truth.status, 0, FREE), data))
    np.testing.assert_allclose(np.sqrt(np.diag(crlb)), np.mean(se, axis=0), rtol=0.05)


def test_nominal_mode_and_lag_match_the_paper():
    # Section II-D: at run time the lag at the resonance was 128 deg, 'about 60 deg greater than expected'
    f, lag = tension_mode(linearise(TransportModel(), PLANT, OP))
    assert 40 < f < 50 and 60 < lag < 76


def simulated_sampled_frf(compile: bool = False) -> tuple[PlantParameters, FrequencyResponse]:
    """Six simulated runs of K, D and a 4.5 ms delay (ZOH inputs, 500 Hz, instrumented FRF 1-100 Hz).

    Returns (plant, frf). A very thin tape keeps the radii (the operating point) fixed over the 2 s
    runs: at 10 um r1 drifts by 1.2 mm per run at 5 m/s, which a fit at one operating point cannot
    represent.
    """
    thin = PLANT.with_values(thickness=1e-9)
    model = TransportModel(make_effects(["transport_delay"]))
    truth = thin.with_values(K=TRUTH["K"], D=TRUTH["D"])
    p = model.parameter_vector(truth, {"transport_delay.tau": TRUTH["transport_delay.tau"]})
    x0, u0 = trim(model, truth, OP, p)
    rng = np.random.default_rng(11)
    R, N = 6, 1024
    d = 0.05 * rng.standard_normal((R, N, 2))
    res = Simulator(model, HOLD, 4, compile=compile).simulate_runs(np.repeat(x0[None], R, 0), u0 + d, p)
    y = np.stack([r.y for r in res]) + rng.standard_normal((R, N, 2)) * np.array([2e-4, 2e-3])
    return thin, estimate_frf_arrays(u0 + d, y, d, 1 / HOLD, "instrumented").select(1.0, 100.0)


def test_end_to_end_from_simulated_runs_through_the_frf_estimator():
    thin, frf = simulated_sampled_frf()
    # the simulated velocities are instantaneous samples, not encoder differences
    problem = engine_problem(frf.freqs_hz, HOLD, thin, OP, velocity_average=False)
    sol, data = fit(problem, frf.response, frf.covariance, thin)
    se = np.sqrt(np.diag(inverse_fisher(problem.fisher(sol, data))))
    for i, name in enumerate(FREE):
        assert abs(sol.value(name) - TRUTH[name]) < 5 * se[i], (name, sol.value(name), se[i])
    assert abs(2 * sol.cost / (problem.n_res - len(FREE)) - 1) < 0.3  # the sampled-data model explains the data
