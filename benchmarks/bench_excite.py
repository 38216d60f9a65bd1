"""Benchmark of issue 17: ``tapeid excite``, the periodic FRF, and the multisine against noise injection.

Prints, each next to its baseline from the same run:

* the time of ``tapeid excite`` (the whole command in a fresh process) next to ``tapeid model`` (the
  start-up cost of any command), and of `design_multisine` in-process (target: excite under 2 s);
* the time of the periodic FRF (`analyze_periodic`) of a 2x2 multisine experiment of 20 periods and of
  the full 40-period one (20 runs x 2 periods x 512 samples) next to the noise-injection FRF
  (`estimate_frf_arrays`, LPM) of the same data length, 20 x 1024 (target: under 50 ms);
* the median FRF variance over 5-60 Hz per channel of the multisine (designed with the tension inside
  +-20 % of 0.28 N, and at the noise injection's own convention, tension std 20 %) next to the
  20 x 1024 noise injection at tension std 20 %, and the lab's tension range; and the peak design next
  to a noise injection scaled to the same tension peak.

Usage: ``python benchmarks/bench_excite.py``.
"""

from __future__ import annotations

import subprocess
import sys
import time
import warnings
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
from _record import record  # benchmarks/_record.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.control import load_design  # noqa: E402
from tapeid.ident import (  # noqa: E402
    analyze_periodic,
    design_multisine,  # noqa: E402
    estimate_frf_arrays,
)
from tapeid.lab import (  # noqa: E402
    PAPER_FIG4_EFFECTS,  # noqa: E402
    Lab,
    lab_plant_model,
    multisine,
    noise_injection,
)


def best_of(f, n=5):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def arrays(res, names):
    return np.stack([np.column_stack([r[n] for n in names]) for r in res.runs])


def main() -> None:
    design_file = ROOT / "design" / "paper.toml"
    env = {"PYTHONPATH": str(ROOT)}
    import os

    env = {**os.environ, **env}
    with TemporaryDirectory() as tmp:
        t_cli, _ = best_of(lambda: subprocess.run([sys.executable, "-m", "tapeid.cli", "excite", "--design",
                                                   str(design_file), "-o", f"{tmp}/x", "--overwrite", "-q"],
                                                  check=True, capture_output=True, env=env), 3)
        t_model, _ = best_of(lambda: subprocess.run([sys.executable, "-m", "tapeid.cli", "model", "--json"],
                                                    check=True, capture_output=True, env=env), 3)
    design = load_design(design_file)
    lab = Lab.create(design, PAPER_FIG4_EFFECTS)
    pm = lab_plant_model(lab, 0.013, 0.019, 5.0, 0.28)
    op = pm.operating_point
    t_design, ex = best_of(lambda: design_multisine(pm, design, op, period=512, periods=2, runs=20), 3)
    print(f"tapeid excite (fresh process): {t_cli:.2f} s   [baseline tapeid model: {t_model:.2f} s]; "
          f"design_multisine in-process {t_design * 1e3:.0f} ms")

    ni = noise_injection(lab)
    u, y, d = arrays(ni, ["u1", "u2"]), arrays(ni, ["V", "T"]), arrays(ni, ["d1", "d2"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_lpm, g_noise = best_of(lambda: estimate_frf_arrays(u, y, d, 500.0))
    figures = {"excite_s": t_cli, "model_s": t_model, "design_s": t_design, "lpm_ms": 1e3 * t_lpm}
    rows = {}
    for label, kw in (("peak: tension inside +-20 %", {}), ("std: tension std 20 %", {"band_measure": "std"})):
        e = design_multisine(pm, design, op, period=512, periods=2, runs=20, **kw)
        res = multisine(lab, e)
        U, Y, D = arrays(res, ["u1", "u2"]), arrays(res, ["V", "T"]), arrays(res, ["d1", "d2"])
        blocks, reals = [r % 2 for r in range(e.runs)], [r // 2 for r in range(e.runs)]
        t_full, an = best_of(lambda: analyze_periodic(U, Y, D, e.period, 500.0, blocks=blocks, realisations=reals))  # noqa: B023 (called at once)
        t_half, _ = best_of(lambda: analyze_periodic(U[:10], Y[:10], D[:10], e.period, 500.0, blocks=blocks[:10],  # noqa: B023
                                                     realisations=reals[:10]))  # noqa: B023
        T = np.concatenate([r["T_true"] for r in res.runs])
        rows[label] = (an, t_full, t_half, T.min(), T.max())
    an0, t_full, t_half = rows["peak: tension inside +-20 %"][:3]
    print(f"periodic FRF 2x2, 20 periods: {t_half * 1e3:.1f} ms, 40 periods: {t_full * 1e3:.1f} ms   "
          f"[baseline noise-injection LPM FRF, 20 x 1024: {t_lpm * 1e3:.1f} ms]")
    nz = g_noise.select(5, 60)
    print("median FRF variance 5-60 Hz (noise injection / multisine = the factor the multisine gains):")
    for label, (an, _, _, tmin, tmax) in rows.items():
        ms = an.frf.select(5, 60)
        ratios = {ch: float(np.median(nz.variance(ch)) / np.median(ms.variance(ch))) for ch in ms.channels}
        lv = an.levels()
        figures[label.split(":")[0] + " ratios"] = ratios
        figures[label.split(":")[0] + " tension_n"] = [float(tmin), float(tmax)]
        print(f"  {label:28s} " + ", ".join(f"{c} x{r:.2f}" for c, r in ratios.items())
              + f"; lab tension [{tmin:.3f}, {tmax:.3f}] N; distortion/noise at the detection lines "
              f"V {lv['V']['distortion'] / lv['V']['noise']:.2f}, T {lv['T']['distortion'] / lv['T']['noise']:.2f}")
    Tn = np.concatenate([r["T_true"] for r in ni.runs])
    figures.update({"periodic_20_ms": 1e3 * t_half, "periodic_40_ms": 1e3 * t_full,
                    "noise_tension_n": [float(Tn.min()), float(Tn.max())]})
    print(f"  [baseline noise injection 20 x 1024: tension [{Tn.min():.3f}, {Tn.max():.3f}] N, std {Tn.std():.4f} N]")
    # like with like in the peak reading: the noise's level scaled (the loop is linear in it) so that
    # its tension peak is that of the multisine designed to stay inside +-20 %
    an_peak, _, _, tmin, tmax = rows["peak: tension inside +-20 %"]
    peak = max(0.28 - tmin, tmax - 0.28)
    level = 0.2 * peak / float(np.max(np.abs(Tn - 0.28)))
    ni_peak = noise_injection(lab, tension_variation=level)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g_peak = estimate_frf_arrays(arrays(ni_peak, ["u1", "u2"]), arrays(ni_peak, ["V", "T"]),
                                     arrays(ni_peak, ["d1", "d2"]), 500.0).select(5, 60)
    ms = an_peak.frf.select(5, 60)
    Tp = np.concatenate([r["T_true"] for r in ni_peak.runs])
    print(f"  {'peak, noise at the same peak':28s} "
          + ", ".join(f"{c} x{np.median(g_peak.variance(c)) / np.median(ms.variance(c)):.2f}" for c in ms.channels)
          + f"; noise injection at tension std {100 * level:.1f} %: tension [{Tp.min():.3f}, {Tp.max():.3f}] N")
    figures["peak, noise at the same peak ratios"] = {
        c: float(np.median(g_peak.variance(c)) / np.median(ms.variance(c))) for c in ms.channels}
    figures["same_peak_noise_std_pct"] = 100 * level
    record("bench_excite", sys.argv[1:], figures)


if __name__ == "__main__":
    main()
