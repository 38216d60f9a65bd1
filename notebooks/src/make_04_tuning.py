"""Writes notebooks/04-tuning.ipynb (unexecuted); the test suite executes it."""
from pathlib import Path

import nbformat as nbf

nb = nbf.v4.new_notebook()
md = nbf.v4.new_markdown_cell
code = nbf.v4.new_code_cell
nb.cells = [
md("""# 04 — Auto-tuning the paper's controller on the plant identified from `paper-fig4`

Mathur & Messner (1998), section III: the tension compensator of eq. (20) was tuned by hand ("a difficult,
iterative process"). `tapeid tune` (`tapeid.tune`, spec `design/tune.toml`) re-tunes the same structure
(integrator, the 22 Hz and 59 Hz notches, the lead, the roll-off poles, the velocity PI) on the fitted plant at
three reel radii and the gain schedule's cases, maximising the tension loop's (lowest) crossover subject to
PM >= 45 deg, GM >= 6 dB and peak sensitivity <= 6 dB per loop, each loop broken with the other closed.

1. identify the plant from the shipped `paper-fig4` noise-injection dataset (K, D, delay, sensor and amplifier lags);
2. tune, and verify both designs independently (discrete loops at 500 Hz with the fitted delay);
3. Bode and Nyquist plots of the tension loop at three radii, and the margin table;
4. the start-up transient of each design in the lab's nonlinear closed loop against Table I."""),
code("""%matplotlib inline
import tempfile
import time
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from tapeid.artefacts import write_design
from tapeid.control import load_design
from tapeid.ident import identify
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, startup, steady
from tapeid.tune import load_spec, loop_functions, plant_set_for, tune, verify

ROOT = Path.cwd().parent
t0 = time.perf_counter()
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    ident = identify(ROOT / "datasets" / "paper-fig4", parameters=["K", "D", "tau", "sensor_lag", "amplifier_lag"])
fit = ident.fit
for name, v, se in zip(fit.names, fit.values, fit.se):
    print(f"{name:>18} = {v:.6g} +- {se:.2g}")
print(f"identified in {time.perf_counter() - t0:.0f} s (the lab's calibration: K_eff 600 N/m, 2 ms, 6 ms, 3 ms)")"""),
md("""## Tuning

The plant set: the fit at reel 1 empty, mid and full; each also in steady running (tension gain x 0.7 of the
schedule) and at start-up on the stiff tape before the air film builds (K = 2000 N/m, velocity gain x 2), with
the goals of `design/tune.toml`; the velocity crossover stays within 1-2x the paper's, and |L_ten| below 20 rad/s
at least 0.6x the paper's (the tension regulation against the start-up's acceleration torque). The optimiser
(CasADi + IPOPT, exact derivatives) requires |L_ten| >= 1 at every point of a fine grid below the crossover it
maximises, so the crossover it reports is the lowest one, which the independent verification measures."""),
code("""spec = load_spec(ROOT / "design" / "tune.toml")
plants = plant_set_for(spec, fit, "paper-fig4 fit")
res = tune(spec, plants, progress=print)
paper, tuned = res.start, res.tuned
tuned_path = Path(tempfile.mkdtemp()) / "tuned.toml"   # the design file the lab runs
write_design(tuned, tuned_path)
print(f"tuned in {res.elapsed_s:.1f} s, IPOPT {res.solver_status}; least tension crossover "
      f"{res.start_check.crossover('tension_loop'):.1f} (paper) -> {res.tuned_check.crossover('tension_loop'):.1f} rad/s")"""),
md("## Margin table (independent verification, nominal case: the fit at the design's gains)"),
code("""rows = []
for name, chk in (("paper", res.start_check), ("tuned", res.tuned_check)):
    for m in chk.margins:
        rows.append((name, m.case or "nominal", m.loop, m.radius, m.crossover_rad_s, m.pm_deg, m.gm_db, m.ms_db, m.disk_margin))
print(f"{'design':<7}{'case':<23}{'loop':<14}{'radius':<14}{'w_c':>7}{'PM':>7}{'GM':>7}{'Ms':>7}{'disk':>7}")
for r in rows:
    print(f"{r[0]:<7}{r[1][:22]:<23}{r[2]:<14}{r[3]:<14}{r[4]:7.1f}{r[5]:7.1f}{r[6]:7.2f}{r[7]:7.2f}{r[8]:7.3f}")
for name, chk in (("paper", res.start_check), ("tuned", res.tuned_check)):
    f = chk.failures(spec.goals)
    print(f"{name}: {'meets every goal' if not f else str(len(f)) + ' goals missed, e.g. ' + f[0]}")"""),
md("## Bode plots of the tension loop (velocity loop closed) at three radii"),
code("""w = np.geomspace(5.0, np.pi / paper.sample_time * 0.999, 1500)
fig, ax = plt.subplots(2, 3, figsize=(14, 6), sharex=True)
for j, p in enumerate(plants.nominal):
    for name, d, st in (("paper", paper, "C0"), ("tuned", tuned, "C3")):
        L = loop_functions(d, p)(w)[0]
        ax[0, j].semilogx(w, 20 * np.log10(np.abs(L)), st, label=name)
        ax[1, j].semilogx(w, np.degrees(np.unwrap(np.angle(L))), st)
    ax[0, j].axhline(0, color="k", lw=0.5)
    ax[1, j].axhline(-180, color="k", lw=0.5)
    ax[0, j].set_title(f"{p.label}: r1 = {p.r1 * 1e3:.1f} mm, r2 = {p.r2 * 1e3:.1f} mm")
    ax[1, j].set_xlabel("w [rad/s]")
ax[0, 0].set_ylabel("|L_ten| [dB]"); ax[1, 0].set_ylabel("phase [deg]"); ax[0, 0].legend()
ax[0, 0].set_ylim(-40, 60)
fig.tight_layout()
plt.show()"""),
md("## Nyquist plots (tension loop), with the unit circle and the margin disc of PM 45 deg / GM 6 dB"),
code("""from tapeid.tune import margin_disc
sigma, rho = margin_disc(spec.goals["tension_loop"])
th = np.linspace(0, 2 * np.pi, 400)
wn = np.geomspace(1.0, np.pi / paper.sample_time, 4000)
fig, ax = plt.subplots(1, 3, figsize=(14, 4.6))
for j, p in enumerate(plants.nominal):
    for name, d, st in (("paper", paper, "C0"), ("tuned", tuned, "C3")):
        L = loop_functions(d, p)(wn)[0]
        ax[j].plot(L.real, L.imag, st, label=name)
    ax[j].plot(np.cos(th), np.sin(th), "k", lw=0.5)
    ax[j].plot(sigma + rho * np.cos(th), rho * np.sin(th), "k--", lw=0.8, label="PM/GM disc")
    ax[j].plot(-1 + 0.5 * np.cos(th), 0.5 * np.sin(th), "k:", lw=0.8, label="Ms = 6 dB")
    ax[j].plot([-1], [0], "k+")
    ax[j].set_xlim(-3, 1.5); ax[j].set_ylim(-2.5, 2.0); ax[j].set_aspect("equal")
    ax[j].set_title(p.label)
ax[0].legend(loc="lower left", fontsize=8)
fig.tight_layout()
plt.show()"""),
md("""## Start-up in the lab (Table I)

The lab's nonlinear closed loop on the calibrated Fig. 4 plant (air entrainment, delay, lags), the design's gain
schedule: a raised cosine to 5.08 m/s from rest, at three radius pairs. Table I: speed within 5 % and tension
within 15 % in under 150 ms from the start of the reference, peak tension <= 0.56 N, no slack."""),
code("""radii = ((0.013, 0.019), (0.020, 0.0114), (0.0115, 0.01995))
hold = 0.02

def settle(t, ok):
    bad = np.nonzero(~ok)[0]
    return 0.0 if not len(bad) else (np.inf if bad[-1] + 1 >= len(t) else t[bad[-1] + 1] - hold)

fig, ax = plt.subplots(2, 3, figsize=(14, 6), sharex=True)
for name, path, st in (("paper", ROOT / "design" / "paper.toml", "C0"), ("tuned", tuned_path, "C3")):
    lab = Lab.create(load_design(path), PAPER_FIG4_EFFECTS)
    out = startup(lab, radii=radii, duration_s=0.6, hold_s=hold)
    s = steady(lab, duration_s=2.0).runs[0]["T_true"]
    print(f"{name}: {'no slack or over-tension' if out.ok else out.summary()}; steady tension std {s.std() * 1e3:.3f} mN")
    for j, run in enumerate(out.runs):
        t, V, T = run.t, run["V_true"], run["T_true"]
        ts, tt = settle(t, np.abs(V - 5.08) <= 0.05 * 5.08), settle(t, np.abs(T - 0.28) <= 0.15 * 0.28)
        print(f"   r1 = {radii[j][0] * 1e3:4.1f} mm: speed {ts * 1e3:4.0f} ms, tension {tt * 1e3:4.0f} ms, "
              f"peak {T.max():.3f} N, min {T.min():.3f} N")
        ax[0, j].plot(t, V, st, label=name)
        ax[1, j].plot(t, T, st)
        ax[0, j].set_title(f"r1 = {radii[j][0] * 1e3:.1f} mm, r2 = {radii[j][1] * 1e3:.2f} mm")
for j in range(3):
    ax[0, j].axhspan(0.95 * 5.08, 1.05 * 5.08, color="0.9"); ax[1, j].axhspan(0.85 * 0.28, 1.15 * 0.28, color="0.9")
    ax[0, j].axvline(hold + 0.15, color="k", lw=0.5); ax[1, j].axvline(hold + 0.15, color="k", lw=0.5)
    ax[1, j].set_xlabel("t [s]")
ax[0, 0].set_ylabel("V [m/s]"); ax[1, 0].set_ylabel("T [N]"); ax[0, 0].legend()
fig.tight_layout()
plt.show()
print(f"notebook total {time.perf_counter() - t0:.0f} s")"""),
]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, Path(__file__).resolve().parents[1] / "04-tuning.ipynb")
