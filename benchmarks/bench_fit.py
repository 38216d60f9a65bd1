"""Speed and statistical quality of the fitting engine's frequency-domain ML fit, next to the retired fitter.

1. K, D and the input delay of the exact sampled-data plant (`tapeid.model.PlantModel`, 500 Hz
   hold) from a synthetic FRF: 204 lines 0.98-100 Hz at the paper's resolution, correlated
   circular complex Gaussian errors of a known covariance, 3 % of |G|. The engine
   (`engine_problem`: its build, once per grid; a fit from screened starts, `Selector.fit_given`)
   next to the retired `FrequencyDomainFit` (one build per parameter list), run on the same data
   from its last commit's tree (`_baseline`) in a child process.
2. Monte-Carlo: M noise realisations, the mean against the truth (in standard errors of the mean)
   and the sample variance against the Cramer-Rao bound (the Fisher information at the truth),
   with the known covariance and with a covariance estimated from q = 74 degrees of freedom (what
   the LPM gives for 20 runs, R = 3, order 2).

Run:  python benchmarks/bench_fit.py [--mc 200]
Targets: a fit < 1 s, MC mean within 2 SE, variance <= 1.5x CRLB.
(The time-domain fit of logs is benchmarked by bench_logs.py.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _baseline import baseline_tree
from _record import record  # benchmarks/_record.py, beside this script

from tapeid.ident import Solution, engine_problem, inverse_fisher

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_fit import FREE, FREQS, HOLD, OP, PLANT, TRUTH, fit, synthetic, truth_response  # noqa: E402

Q_DOF = 74  # LPM dof: 20 runs * (2*3 + 1 - 3) - 3 * 2

BASELINE = """
import json, time
import numpy as np
from tapeid.ident import FrequencyDomainFit, FrequencyResponse
from tapeid.model import OperatingPoint, PlantParameters
d = np.load({data!r})
frf = FrequencyResponse(d["freqs"], d["g"], d["cov"], np.ones((len(d["freqs"]), 2)), np.ones(len(d["freqs"])),
                        "instrumented", 20)
fit = FrequencyDomainFit(["K", "D", "tau"], hold={hold!r})
t = time.perf_counter(); fit.problem(frf.freqs_hz, PlantParameters.table_ii(), OperatingPoint())
build = time.perf_counter() - t
times = []
for _ in range(3):
    t = time.perf_counter(); fit.fit(frf, PlantParameters.table_ii(), OperatingPoint()); times.append(time.perf_counter() - t)
print(json.dumps({{"build": build, "fit": min(times), "params": fit.params_, "se": fit.se_, "cost": fit.cost_}}))
"""


def estimated_covariance(cov: np.ndarray, rng: np.random.Generator, q: int = Q_DOF) -> np.ndarray:
    """Sample covariance from q complex Gaussian vectors per frequency (complex Wishart / q)."""
    chol = np.linalg.cholesky(cov)
    white = (rng.standard_normal((len(cov), 4, q)) + 1j * rng.standard_normal((len(cov), 4, q))) / np.sqrt(2)
    v = np.einsum("kij,kjq->kiq", chol, white)
    return v @ v.conj().transpose(0, 2, 1) / q


def bench_frequency(G: np.ndarray) -> dict:
    print(f"== frequency-domain ML fit of K, D, tau: {len(FREQS)} lines, {FREQS[0]:.2f}..{FREQS[-1]:.1f} Hz ==")
    g, cov = synthetic(G, seed=1)
    t = time.perf_counter()
    problem = engine_problem(FREQS, HOLD, PLANT, OP)
    t_build = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        sol, data = fit(problem, g, cov)
        times.append(time.perf_counter() - t)
    se = np.sqrt(np.diag(inverse_fisher(problem.fisher(sol, data))))
    print(f"engine   : build {t_build:.2f} s (once per grid and sample period, every structure), "
          f"fit {min(times) * 1e3:.0f} ms (screened starts), status {sol.status}")
    for i, n in enumerate(FREE):
        print(f"           {n:20s} = {sol.value(n):.6g} +- {se[i]:.3g}  (truth {TRUTH[n]:g})")
    print(f"           cost {sol.cost:.2f}, dof {problem.n_res - len(FREE)}")
    with tempfile.TemporaryDirectory() as tmp, baseline_tree() as tree:
        path = Path(tmp) / "frf.npz"
        np.savez(path, freqs=FREQS, g=g, cov=cov)
        out = subprocess.run([sys.executable, "-c", BASELINE.format(data=str(path), hold=HOLD)], cwd=tree,
                             capture_output=True, text=True, check=True).stdout
    doc = json.loads(out.strip().splitlines()[-1])
    print(f"retired  : build {doc['build']:.2f} s (once per parameter list), fit {doc['fit'] * 1e3:.0f} ms; "
          f"K {doc['params']['K']:.6g} +- {doc['se']['K']:.3g}, D {doc['params']['D']:.6g}, "
          f"tau {doc['params']['tau']:.6g}, cost {doc['cost']:.2f}  (FrequencyDomainFit, its last commit)")
    return {"build_s": t_build, "fit_s": min(times), "baseline_build_s": doc["build"], "baseline_fit_s": doc["fit"],
            "K": sol.value("K"), "baseline_K": doc["params"]["K"]}


def monte_carlo(G: np.ndarray, M: int) -> dict:
    print(f"== Monte-Carlo: {M} noise realisations ==")
    problem = engine_problem(FREQS, HOLD, PLANT, OP)
    _, cov = synthetic(G, seed=0)
    data = problem.data(G, cov, PLANT, OP)
    at_truth = problem.solve(data, TRUTH, ())
    crlb = inverse_fisher(problem.fisher(Solution(at_truth.theta, at_truth.z, 0.0, at_truth.status, 0, FREE), data))
    n = 4
    theory = Q_DOF * (Q_DOF - n) / ((Q_DOF - n) ** 2 - 1)
    figures = {"theory_var_x": theory, "theory_se2_x": (Q_DOF - n) / Q_DOF}
    for label, est in (("known covariance", False), (f"covariance estimated (q = {Q_DOF} dof)", True)):
        rng = np.random.default_rng(100 + est)
        vals, ses = [], []
        t = time.perf_counter()
        for k in range(M):
            g, c = synthetic(G, seed=1000 * (1 + est) + k)
            if est:
                c = estimated_covariance(c, rng)
            sol, d = fit(problem, g, c)
            vals.append([sol.value(s) for s in FREE])
            ses.append(np.sqrt(np.diag(inverse_fisher(problem.fisher(sol, d)))))
        vals, ses = np.array(vals), np.array(ses)
        mine = figures.setdefault("estimated" if est else "known", {})
        print(f"-- {label}: {time.perf_counter() - t:.1f} s ({(time.perf_counter() - t) / M * 1e3:.0f} ms per fit)")
        print(f"   {'':20s} {'truth':>10s} {'mean':>12s} {'(mean-truth)/SE':>16s} {'var/CRLB':>9s} "
              f"{'mean se^2/CRLB':>15s}")
        for i, s in enumerate(FREE):
            m = vals[:, i].mean()
            se_mean = vals[:, i].std(ddof=1) / np.sqrt(M)
            ratio = vals[:, i].var(ddof=1) / crlb[i, i]
            print(f"   {s:20s} {TRUTH[s]:10.5g} {m:12.6g} {(m - TRUTH[s]) / se_mean:16.2f} {ratio:9.3f} "
                  f"{np.mean(ses[:, i] ** 2) / crlb[i, i]:15.3f}")
            mine[s] = {"mean_minus_truth": m - TRUTH[s], "mean_minus_truth_in_se": (m - TRUTH[s]) / se_mean,
                       "var_over_crlb": ratio, "se2_over_crlb": np.mean(ses[:, i] ** 2) / crlb[i, i],
                       "crlb_sd": float(np.sqrt(crlb[i, i]))}
    print("   CRLB sd: " + ", ".join(f"{s} {np.sqrt(crlb[i, i]):.3g}" for i, s in enumerate(FREE)))
    print(f"   theory for an estimated covariance (complex Wishart, q = {Q_DOF}, 4 channels): variance "
          f"x {theory:.3f}, reported se^2 x {(Q_DOF - n) / Q_DOF:.3f}")
    return figures


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mc", type=int, default=200)
    args = ap.parse_args()
    G = truth_response()
    figures = bench_frequency(G)
    if args.mc > 0:
        figures["mc"] = monte_carlo(G, args.mc)
    record("bench_fit", sys.argv[1:], figures)


if __name__ == "__main__":
    main()
