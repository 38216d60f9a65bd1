"""Speed and statistical quality of the parametric fits (issue 4, item 3 and its benchmarks).

1. Frequency-domain ML fit of K, D, tau to a synthetic FRF (the paper's resolution, 0.49 Hz lines
   up to Nyquist, correlated complex Gaussian errors of a known covariance, 3 % of |G|):
   tapeid (IPOPT, exact CasADi derivatives, delay screening + multistart) against scipy
   ``least_squares`` with 2-point finite differences on the same whitened residual, same starts.
2. Time-domain output-error fit of K, D, tau over 20 runs x 1024 samples (open-loop replay of
   noisy inputs about the 5 m/s, 0.28 N trim, output noise 1 mm/s and 2 mN): tapeid (IPOPT,
   Gauss-Newton Hessian from exact forward-mode Jacobians, compiled C) against scipy
   ``least_squares`` with 2-point finite differences on the same compiled residual.
3. Sampled data: simulated runs with held inputs through `estimate_frf_arrays`, fitted as the
   continuous model (tau absorbs the half-sample hold delay) and as the sampled-data model.
4. Monte-Carlo: M >= 200 noise realisations of experiment 1, the mean against the truth and the
   sample variance against the Cramer-Rao bound, with the known covariance and with a covariance
   estimated from q = 74 degrees of freedom (what the LPM gives for 20 runs, R = 3, order 2).

Run:  python benchmarks/bench_fit.py [--mc 200] [--skip-time]
Targets: FD fit < 1 s, TD fit of 20 runs < 30 s, MC mean within 2 SE, variance <= 1.5x CRLB.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from tapeid.ident import FrequencyDomainFit, FrequencyResponse, TimeDomainFit, TimeRecords
from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, linearise, make_effects, trim

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_fit import TRUTH as SAMPLED_TRUTH  # noqa: E402  (the tests' simulated runs, shared)
from test_fit import simulated_sampled_frf  # noqa: E402

PLANT = PlantParameters.table_ii()
OP = OperatingPoint()
TRUTH = {"K": 1500.0, "D": 1.6, "tau": 0.0045}
FREQS = np.arange(1, 513) * 500.0 / 1024
Q_DOF = 74  # LPM dof: 20 runs * (2*3 + 1 - 3) - 3 * 2


def truth_model():
    model = TransportModel(make_effects(["transport_delay"]))
    return model, PLANT.with_values(K=TRUTH["K"], D=TRUTH["D"]), {"transport_delay.tau": TRUTH["tau"]}


def experiment(rel=0.03, seed=7):
    model, plant, vals = truth_model()
    G = linearise(model, plant, OP, vals).response(FREQS)
    vec = np.swapaxes(G, 1, 2).reshape(len(FREQS), -1)
    rng = np.random.default_rng(seed)
    L = np.eye(4) + 0.3 * (rng.standard_normal((4, 4)) + 1j * rng.standard_normal((4, 4)))
    cov = ((rel * np.abs(vec).mean(axis=1)) ** 2)[:, None, None] * (L @ L.conj().T / 4)[None]
    return vec, cov, np.linalg.cholesky(cov)


def cn(rng, shape):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2)


def realisation(vec, chol, rng):
    noisy = vec + np.einsum("kij,kj->ki", chol, cn(rng, vec.shape))
    return np.swapaxes(noisy.reshape(len(FREQS), 2, 2), 1, 2)


def frf(G, cov):
    return FrequencyResponse(FREQS, G, cov, np.ones((len(FREQS), 2)), np.ones(len(FREQS)), "instrumented", 20)


def estimated_covariance(chol, rng, q=Q_DOF):
    """Sample covariance from q complex Gaussian vectors per frequency (complex Wishart / q)."""
    v = np.einsum("kij,kjq->kiq", chol, cn(rng, (len(chol), 4, q)))
    return v @ v.conj().transpose(0, 2, 1) / q


def bench_frequency(vec, cov, chol):
    print("== frequency-domain ML fit of K, D, tau:", len(FREQS), "lines, 0.49..250 Hz ==")
    rng = np.random.default_rng(1)
    data_frf = frf(realisation(vec, chol, rng), cov)
    fit = FrequencyDomainFit(["K", "D", "tau"], hold=None)
    t = time.perf_counter()
    prob = fit.problem(FREQS, PLANT, OP)
    t_build = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        fit.fit(data_frf, PLANT, OP)
        times.append(time.perf_counter() - t)
    print(f"tapeid : build {t_build:.2f} s (once per grid), fit {min(times) * 1e3:.0f} ms "
          f"({len(fit.starts_)} IPOPT start(s) after screening the cost at 41 delays), status {fit.status_}")
    for n in TRUTH:
        print(f"         {n:4s} = {fit.params_[n]:.6g} +- {fit.se_[n]:.3g}  (truth {TRUTH[n]:g})")
    print(f"         cost {fit.cost_:.2f}, dof {fit.result_.dof}")
    # baseline: scipy least_squares, 2-point finite differences, same whitened residual and starts
    data = prob.data_vector(data_frf.response, data_frf.covariance)

    def residual(th):
        return np.asarray(prob.residual(np.concatenate([th, prob.trim_at(th)]), data)).ravel()

    lb = [q.lower / q.scale for q in prob.fitted]
    ub = [q.upper / q.scale for q in prob.fitted]
    t = time.perf_counter()
    best = None
    for th0 in prob.starts(data, None, 2):
        r = least_squares(residual, th0, jac="2-point", bounds=(lb, ub), x_scale="jac")
        if best is None or r.cost < best.cost:
            best = r
    t_sp = time.perf_counter() - t
    sp = best.x * [q.scale for q in prob.fitted]
    print(f"scipy  : fit {t_sp * 1e3:.0f} ms (least_squares, 2-point FD, {best.nfev} fevals on the best start), "
          f"K {sp[0]:.6g}, D {sp[1]:.6g}, tau {sp[2]:.6g}, cost {best.cost:.2f}")
    print(f"speed-up {t_sp / min(times):.1f}x")
    return fit


def bench_time():
    print("== time-domain output-error fit of K, D, tau: 20 runs x 1024 samples ==")
    model, plant, vals = truth_model()
    p = model.parameter_vector(plant, vals)
    x0, u0 = trim(model, plant, OP, p)
    rng = np.random.default_rng(3)
    R, N = 20, 1024
    u = u0[None, None, :] + 0.05 * rng.standard_normal((R, N, 2))
    res = Simulator(model, 0.002, 4).simulate_runs(np.repeat(x0[None], R, 0), u, p)
    y = np.stack([r.y for r in res]) + rng.standard_normal((R, N, 2)) * np.array([1e-3, 2e-3])
    rec = TimeRecords(u, y, np.repeat([[OP.r1, OP.r2]], R, 0), 0.002)
    fit = TimeDomainFit(["K", "D", "tau"], start={"tau": 0.005})
    t = time.perf_counter()
    fit.fit(rec, PLANT, OP)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    fit.fit(rec, PLANT, OP)
    t_fit = time.perf_counter() - t
    print(f"tapeid : {t_fit:.1f} s per fit with the compiled functions cached ({t_first:.1f} s on first use, "
          f"including C compilation), statuses {fit.statuses_}")
    for n in TRUTH:
        print(f"         {n:4s} = {fit.params_[n]:.6g} +- {fit.se_[n]:.3g}  (truth {TRUTH[n]:g})")
    print(f"         noise sigma estimated {fit.noise_std_}")
    resid, pvec, w0, lbx, ubx, scales = fit.problem_
    t = time.perf_counter()
    r = least_squares(lambda w: np.asarray(resid(w, pvec)).ravel(), np.clip(w0, lbx, ubx), jac="2-point",
                      bounds=(lbx, ubx), x_scale="jac", max_nfev=40)
    t_sp = time.perf_counter() - t
    print(f"scipy  : {t_sp:.1f} s (least_squares, 2-point FD over {len(w0)} unknowns, {r.nfev} fevals, "
          f"status {r.status}); K {r.x[0] * scales[0]:.6g}, D {r.x[1] * scales[1]:.6g}, "
          f"tau {r.x[2] * scales[2]:.6g}")


def bench_sampled():
    print("== sampled data: 6 simulated runs (ZOH inputs, 500 Hz) -> estimate_frf_arrays (LPM) -> fit, 1..100 Hz ==")
    thin, data = simulated_sampled_frf(compile=True)
    for hold in (None, 0.002):
        # the simulated velocities are instantaneous samples, not encoder differences
        fit = FrequencyDomainFit(["K", "D", "tau"], hold=hold, velocity_average=False)
        t = time.perf_counter()
        fit.problem(data.freqs_hz, thin, OP)
        t_build = time.perf_counter() - t
        t = time.perf_counter()
        fit.fit(data, thin, OP)
        t_fit = time.perf_counter() - t
        est = ", ".join(f"{n} {fit.params_[n]:.6g} +- {fit.se_[n]:.2g} (truth {SAMPLED_TRUTH[n]:g})"
                        for n in SAMPLED_TRUTH)
        kind = "exact sampled" if hold else "continuous"
        print(f"hold {hold} ({kind}): build {t_build:.1f} s, fit {t_fit * 1e3:.0f} ms; {est}; "
              f"2 cost/dof {2 * fit.cost_ / fit.result_.dof:.3f}")


def monte_carlo(vec, cov, chol, M):
    print(f"== Monte-Carlo: {M} noise realisations ==")
    fit = FrequencyDomainFit(["K", "D", "tau"], hold=None)
    crlb = fit.cramer_rao_bound(FREQS, cov, PLANT, OP, TRUTH)
    n = 4
    theory = Q_DOF * (Q_DOF - n) / ((Q_DOF - n) ** 2 - 1)
    for label, est in (("known covariance", False), (f"covariance estimated (q = {Q_DOF} dof)", True)):
        rng = np.random.default_rng(100 + est)
        vals, ses = [], []
        t = time.perf_counter()
        for _ in range(M):
            G = realisation(vec, chol, rng)
            c = estimated_covariance(chol, rng) if est else cov
            fit.fit(frf(G, c), PLANT, OP)
            vals.append([fit.params_[k] for k in TRUTH])
            ses.append([fit.se_[k] for k in TRUTH])
        vals, ses = np.array(vals), np.array(ses)
        print(f"-- {label}: {time.perf_counter() - t:.1f} s")
        print(f"   {'':4s} {'truth':>10s} {'mean':>12s} {'(mean-truth)/SE':>16s} {'var/CRLB':>9s} {'mean se^2/CRLB':>15s}")
        for i, k in enumerate(TRUTH):
            m = vals[:, i].mean()
            se_mean = vals[:, i].std(ddof=1) / np.sqrt(M)
            ratio = vals[:, i].var(ddof=1) / crlb[i, i]
            print(f"   {k:4s} {TRUTH[k]:10.5g} {m:12.6g} {(m - TRUTH[k]) / se_mean:16.2f} {ratio:9.3f} "
                  f"{np.mean(ses[:, i] ** 2) / crlb[i, i]:15.3f}")
    print(f"   CRLB sd: K {np.sqrt(crlb[0, 0]):.3g} N/m, D {np.sqrt(crlb[1, 1]):.3g} N s/m, tau {np.sqrt(crlb[2, 2]):.3g} s")
    print(f"   theory for an estimated covariance (complex Wishart, q = {Q_DOF}, 4 channels): variance "
          f"x {theory:.3f}, reported se^2 x {(Q_DOF - n) / Q_DOF:.3f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mc", type=int, default=200)
    ap.add_argument("--skip-time", action="store_true")
    ap.add_argument("--skip-sampled", action="store_true")
    args = ap.parse_args()
    vec, cov, chol = experiment()
    bench_frequency(vec, cov, chol)
    if not args.skip_time:
        bench_time()
    if not args.skip_sampled:
        bench_sampled()
    if args.mc > 0:
        monte_carlo(vec, cov, chol, args.mc)


if __name__ == "__main__":
    main()
