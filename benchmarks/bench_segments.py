"""How short a noise-injection segment may be: the FRF of runs split at gaps against the truth.

A simulated 2x2 plant with one resonance (46 Hz, pole radius ``--radius``, default 0.99: lightly
damped like the tape's tension mode) and white output noise, 20 runs of 1024 samples at 500 Hz;
6 of the runs lose 2 samples (at 200 + 30 i) and are split there into segments of 229 to 793
samples. For a minimum segment length of 1/8, 1/4 and 1/2 of the whole runs (the reader's
``min_noise_segment`` is 1/2), the segments at least that long are added to the 14 whole runs and
the response is estimated by the LPM on runs of unequal lengths (`estimate_frf_arrays`, direct).
Printed: the mean of |G - G_true|^2 / var over 2-250 Hz and within 5 Hz of the resonance (1 for
honest bounds and no bias; the whole runs' own LPM is already biased at so sharp a resonance), for
the whole gap-free runs (the baseline) and the segmented set, and the segmented set's standard
error over the gap-free one's (median, u1->V). Seeds 0..``--seeds``-1 averaged.

Usage: ``python benchmarks/bench_segments.py [--radius 0.99] [--seeds 6]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.ident import estimate_frf_arrays  # noqa: E402

FS, N, F0, WARM = 500.0, 1024, 46.0, 2000
B = [[[0.0, 0.05, 0.02], [0.0, 0.01, -0.005]], [[0.0, 0.03, 0.01], [0.0, -0.04, 0.02]]]   # B[o][i]
CUT = (1, 4, 7, 10, 13, 16)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.99)
    ap.add_argument("--seeds", type=int, default=6)
    args = ap.parse_args()
    a = [1.0, -2 * args.radius * np.cos(2 * np.pi * F0 / FS), args.radius ** 2]

    def sim(rng):
        u = rng.standard_normal((N + WARM, 2))
        y = np.zeros_like(u)
        for o in range(2):
            for i in range(2):
                y[:, o] += lfilter(B[o][i], a, u[:, i])
        return u[WARM:], y[WARM:] + 0.1 * rng.standard_normal((N, 2))

    def truth(f):
        z = np.exp(-2j * np.pi * f / FS)
        return np.array([[np.polyval(B[o][i][::-1], z) / np.polyval(a[::-1], z) for i in range(2)]
                         for o in range(2)]).transpose(2, 0, 1)

    def score(frf):
        g = truth(frf.freqs_hz)
        var = np.stack([frf.covariance[:, j, j].real for j in range(4)], 1).reshape(-1, 2, 2).transpose(0, 2, 1)
        e = np.abs(frf.response - g) ** 2 / var
        near = np.abs(frf.freqs_hz - F0) < 5
        return np.mean(e[frf.freqs_hz >= 2]), np.mean(e[near])

    print(f"resonance {F0} Hz, pole radius {args.radius}; 20 runs of {N}, 6 split at a 2-sample gap; "
          f"{args.seeds} seeds")
    print(f"{'segments kept':<22}{'runs':>5}{'err2/var all':>14}{'near res.':>11}{'whole: all':>12}"
          f"{'near res.':>11}{'se / whole':>12}")
    for frac in (8, 4, 2):
        seg_s, whole_s, ratio = [], [], []
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            runs = [sim(rng) for _ in range(20)]
            whole = estimate_frf_arrays(np.stack([r[0] for r in runs]), np.stack([r[1] for r in runs]), None, FS,
                                        "direct")
            pieces = []
            for i, (u, y) in enumerate(runs):
                k = 200 + 30 * i
                pieces += [(u[:k], y[:k]), (u[k + 2:], y[k + 2:])] if i in CUT else [(u, y)]
            pieces = [p for p in pieces if len(p[0]) >= N // frac]
            seg = estimate_frf_arrays([p[0] for p in pieces], [p[1] for p in pieces], None, FS, "direct")
            seg_s.append(score(seg))
            whole_s.append(score(whole))
            ratio.append(np.median(seg.std("u1->V") / whole.std("u1->V")))
        s, w = np.mean(seg_s, 0), np.mean(whole_s, 0)
        print(f"{'>= 1/' + str(frac) + ' of a run':<22}{len(pieces):>5}{s[0]:>14.2f}{s[1]:>11.2f}{w[0]:>12.2f}"
              f"{w[1]:>11.2f}{np.mean(ratio):>12.2f}")


if __name__ == "__main__":
    main()
