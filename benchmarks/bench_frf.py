"""Speed of the MIMO FRF estimation against a per-frequency Python loop, in the same run.

Task: 20 runs x 1024 samples x 2 inputs x 2 outputs at 500 Hz (the paper's Appendix B
experiment), both estimators, Local Polynomial Method (R = 3, order 2), every DFT line up to
Nyquist (512 lines). tapeid: ``estimate_frf_arrays``, vectorised over frequency (batched Gram
matrices, one GEMM for the local projections). Baseline: the obvious implementation, a Python
loop over the 512 lines with one ``numpy.linalg.lstsq`` per line on the same local-polynomial
regression (the runs' transients as explicit unknowns), written here only as the baseline; the
largest difference of the two results is printed so that "the same answer" can be read off.

Run:  python benchmarks/bench_frf.py [--repeats 15]
Target: tapeid under 20 ms (median of the repeats) on 20 x 1024 x 2 x 2.
The machine may be shared: the minimum of the repeats is printed too.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np
from _record import record  # benchmarks/_record.py, beside this script

from tapeid.ident import estimate_frf_arrays

FS = 500.0
RUNS, SAMPLES = 20, 1024
HALF_WIDTH, ORDER = 3, 2


def data(seed: int = 0):
    """Random inputs through a fixed 2x2 FIR plant, with output noise; d = the inputs."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((RUNS, SAMPLES, 2))
    h = rng.standard_normal((8, 2, 2)) * np.exp(-np.arange(8) / 3.0)[:, None, None]
    y = np.zeros((RUNS, SAMPLES, 2))
    for lag in range(8):
        y[:, lag:] += u[:, :SAMPLES - lag] @ h[lag].T
    y += 0.05 * rng.standard_normal(y.shape)
    return u, y, u.copy()


def baseline_direct(u, y):
    """Per-line loop: at each DFT line, remove each run's transient polynomial from the local
    window (projection onto the complement of the polynomials) and solve the local-polynomial
    least squares for G with ``numpy.linalg.lstsq``."""
    nl = SAMPLES // 2
    uf = np.fft.rfft(u, axis=1)[:, 1:nl + 1]
    yf = np.fft.rfft(y, axis=1)[:, 1:nl + 1]
    w = 2 * HALF_WIDTH + 1
    g = np.empty((nl, 2, 2), dtype=complex)
    for k in range(nl):
        start = min(max(k - HALF_WIDTH, 0), nl - w)
        s = (np.arange(start, start + w) - k) / HALF_WIDTH
        basis = s[:, None] ** np.arange(ORDER + 1)                      # (W, P)
        q, _ = np.linalg.qr(basis, mode="complete")
        proj = q[:, ORDER + 1:].T                                       # (W - P, W)
        x = uf[:, start:start + w]                                      # (N, W, 2)
        reg = np.concatenate([proj @ (basis[:, p, None] * x) for p in range(ORDER + 1)],
                             axis=2)                                    # (N, W-P, 2P)
        rhs = proj @ yf[:, start:start + w]                             # (N, W-P, 2)
        theta, *_ = np.linalg.lstsq(reg.reshape(-1, reg.shape[2]), rhs.reshape(-1, 2),
                                    rcond=None)
        g[k] = theta[:2].T
    return g


def median_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times)), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    u, y, d = data()
    warnings.simplefilter("error")         # a dropped frequency would be a benchmark bug
    estimate_frf_arrays(u, y, d, FS, "instrumented")   # warm-up
    print(f"FRF estimation, {RUNS} runs x {SAMPLES} samples x 2 inputs x 2 outputs, LPM "
          f"R={HALF_WIDTH} order {ORDER}, {SAMPLES // 2} lines; median (min) of "
          f"{args.repeats} repeats")
    results = {}
    for est in ("direct", "instrumented"):
        med, mn, frf = median_ms(lambda: estimate_frf_arrays(u, y, d, FS, est), args.repeats)  # noqa: B023 (called at once)
        results[est] = frf, med
        ok = "OK" if med < 20.0 else "over the 20 ms target"
        print(f"  tapeid {est:<13s} {med:7.2f} ms ({mn:6.2f} ms)   {ok}")
    med_b, mn_b, g_b = median_ms(lambda: baseline_direct(u, y), max(3, args.repeats // 3))
    print(f"  baseline per-line loop (direct) {med_b:7.1f} ms ({mn_b:6.1f} ms)")
    frf_d, med_d = results["direct"]
    diff = np.max(np.abs(frf_d.response - g_b)) / np.max(np.abs(g_b))
    print(f"  speed-up of tapeid direct over the loop: {med_b / med_d:.0f}x; largest difference "
          f"of the two estimates {diff:.1e} (relative to max |G|)")
    record("bench_frf", sys.argv[1:] if argv is None else list(argv),
           {"direct_ms": med_d, "instrumented_ms": results["instrumented"][1], "baseline_ms": med_b,
            "largest_difference": float(diff)})


if __name__ == "__main__":
    main()
