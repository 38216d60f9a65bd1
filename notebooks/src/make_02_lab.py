"""Writes notebooks/02-lab.ipynb (unexecuted); the test suite executes it."""
from pathlib import Path

import nbformat as nbf

nb = nbf.v4.new_notebook()
md = nbf.v4.new_markdown_cell
code = nbf.v4.new_code_cell
nb.cells = [
md("""# 02 — The virtual lab: the paper's Figs. 4, 6, 7 and Table I

Mathur & Messner (1998), section III. The lab (`tapeid.lab`) closes the paper's controller (`design/paper.toml`:
decoupling eq. (19), C_ten eq. (20), C_vel eq. (22), gain schedule, friction bias eq. (30), radius computation eq. (34))
around the one CasADi model with the unmodelled effects of the calibrated run-time plant (`tapeid/lab/_calibration.py`):
air entrainment (K_eff = 600 N/m), a 2 ms transport delay, a 6 ms tension-sensor lag and a 3 ms amplifier lag.

* **Fig. 4**: the measured u->T frequency response of the shipped `paper-fig4` noise-injection dataset
  (instrumented estimator, 95 % bands) against the paper's nominal model;
* **Figs. 6 and 7**: the tension loop closed (eq. 21) and both loops closed (velocity gain doubled, start-up);
* **Table I**: the start-up transient at three reel radii."""),
code("""%matplotlib inline
import warnings
from pathlib import Path

from IPython.display import display

import matplotlib.pyplot as plt
import numpy as np

from tapeid.control import load_design, loop_responses
from tapeid.data import load_dataset
from tapeid.ident import estimate_frf, frf_resonance
from tapeid.lab import PAPER_FIG4_EFFECTS, PAPER_FIG4_OPERATING_POINT, Lab, startup
from tapeid.model import PlantParameters, TransportModel, build_effects, decoupling_matrix, linearise

ROOT = Path.cwd().parent
design = load_design(ROOT / "design" / "paper.toml")
plant = PlantParameters()
op = PAPER_FIG4_OPERATING_POINT
print(f"tension-sensor gain {design.tension_sensor_gain} V/N; calibrated plant: {', '.join(PAPER_FIG4_EFFECTS)}")

def readme_figures(**values):
    # the figures README.md quotes from this notebook, as data (tests/test_notebooks.py compares them with it)
    display({"application/vnd.tapeid.readme+json": {k: float(v) for k, v in values.items()}}, raw=True)
readme_figures(tension_sensor_gain_v_per_n=design.tension_sensor_gain)"""),
md("## Fig. 4 — the run-time plant, measured"),
code("""with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    fig4 = estimate_frf(load_dataset(ROOT / "datasets" / "paper-fig4"))
nominal = linearise(TransportModel(), plant, op)          # the paper's model: ~47 Hz
fig = fig4.select(fmax=150.0).plot(channels=["u1->T", "u2->T"], model={"nominal model (Table II)": nominal})
fig.suptitle("Fig. 4: measured u->T (paper-fig4, 95 % bands) and the nominal model")
display(fig)  # the figure belongs to tapeid's plotting module, not to pyplot's state
resonance = {ch: frf_resonance(fig4, ch) for ch in ("u1->T", "u2->T")}
for ch, r in resonance.items():
    print(f"{ch}: resonance {r.peak_hz:.2f} Hz, phase lag at it {r.lag_deg:.0f} deg   (paper: 22 Hz, 128 deg)")
readme_figures(fig4_peak_u1T_hz=resonance["u1->T"].peak_hz, fig4_peak_u2T_hz=resonance["u2->T"].peak_hz,
               fig4_lag_u1T_deg=resonance["u1->T"].lag_deg, fig4_lag_u2T_deg=resonance["u2->T"].lag_deg)"""),
md("""## Figs. 6 and 7 — closed-loop responses of the design on the calibrated plant

Discrete controller (prewarped biquads at 500 Hz) on the exactly sampled plant. Fig. 6: the tension loop closed,
from t_i and T_ref to T (eq. 21). Fig. 7: both loops closed with the start-up schedule (velocity gain doubled)."""),
code("""effects, values = build_effects(PAPER_FIG4_EFFECTS)
calibrated = linearise(TransportModel(effects), plant, op, values)
De = decoupling_matrix(TransportModel(), plant, op.r1, op.r2)
w = np.geomspace(2 * np.pi * 0.5, np.pi / design.sample_time, 600)
steady = loop_responses(calibrated, De, design, discrete=True, w_rad_s=w, gains=(1.0, 1.0))
start = loop_responses(calibrated, De, design, discrete=True, w_rad_s=w, gains=(2.0, 1.0))
fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
for col, (title, H, pairs) in enumerate([
        ("Fig. 6: tension loop closed", steady.tension_closed(), [((1, 1), "T_ref -> T"), ((1, 0), "v_i -> T")]),
        ("Fig. 7: both loops closed, start-up gains", start.closed_loop(), [((0, 0), "V_ref -> V"), ((1, 1), "T_ref -> T"), ((1, 0), "V_ref -> T")])]):
    for (o, i), label in pairs:
        h = H[:, o, i]
        ax[0, col].semilogx(steady.w_rad_s / (2 * np.pi), 20 * np.log10(np.abs(h)), label=label)
        ax[1, col].semilogx(steady.w_rad_s / (2 * np.pi), np.unwrap(np.angle(h)) * 180 / np.pi, label=label)
    ax[0, col].set_title(title); ax[0, col].legend(); ax[0, col].grid(True, which="both", alpha=0.3)
    ax[1, col].set_xlabel("frequency [Hz]"); ax[1, col].grid(True, which="both", alpha=0.3)
ax[0, 0].set_ylabel("magnitude [dB]"); ax[1, 0].set_ylabel("phase [deg]")
plt.tight_layout(); plt.show()
for m in steady.margins()[:2]:
    print(f"{m.loop:>13} ({m.condition}): crossover {m.crossover_rad_s:.1f} rad/s, PM {m.pm_deg:.1f} deg, "
          f"GM {m.gm_db:.1f} dB, peak sensitivity {m.ms_db:.1f} dB, disk margin {m.disk_margin:.2f}")
    readme_figures(**{f"{m.loop}_crossover_rad_s": m.crossover_rad_s, f"{m.loop}_pm_deg": m.pm_deg,
                      f"{m.loop}_gm_db": m.gm_db, f"{m.loop}_ms_db": m.ms_db})"""),
md("## Table I — the start-up transient at three reel radii"),
code("""lab = Lab.create(design, PAPER_FIG4_EFFECTS)
radii = ((0.013, 0.019), (0.020, 0.0114), (0.0115, 0.01995))
hold = 0.02
res = startup(lab, radii=radii, duration_s=0.6, hold_s=hold, seed=3)
fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
settles, peaks, least = [], [], []
for (r1, r2), run in zip(radii, res.runs):
    t = (run.t - hold) * 1e3
    ax[0].plot(t, run["V_true"], label=f"r1 = {r1*1e3:.1f} mm, r2 = {r2*1e3:.1f} mm")
    ax[1].plot(t, run["T_true"])
    V, T = run["V_true"], run["T_true"]
    out = np.nonzero((np.abs(V - 5.08) > 0.05 * 5.08) | (np.abs(T - 0.28) > 0.15 * 0.28))[0]
    settle = (run.t[out[-1] + 1] - hold) * 1e3
    settles.append(settle); peaks.append(T.max()); least.append(T.min())
    print(f"r1 = {r1*1e3:4.1f} mm: within Table I's bands after {settle:.0f} ms (< 150), "
          f"peak tension {T.max():.3f} N (<= 0.56), least {T.min():.3f} N (> 0: never slack)")
ax[0].axhspan(0.95 * 5.08, 1.05 * 5.08, color="g", alpha=0.15); ax[0].set_ylabel("speed V [m/s]"); ax[0].legend()
ax[1].axhspan(0.85 * 0.28, 1.15 * 0.28, color="g", alpha=0.15); ax[1].axhline(0.56, color="r", ls="--")
ax[1].set_ylabel("tension T [N]"); ax[1].set_xlabel("time from the start of the reference [ms]")
for a in ax: a.axvline(150, color="k", ls=":"); a.grid(alpha=0.3)
ax[0].set_title("Start-up under design/paper.toml on the calibrated plant (Table I bands shaded)")
plt.tight_layout(); plt.show()
readme_figures(startup_settle_min_ms=min(settles), startup_settle_max_ms=max(settles), startup_peak_n=max(peaks),
               startup_least_n=min(least))"""),
]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, Path(__file__).resolve().parents[1] / "02-lab.ipynb")
