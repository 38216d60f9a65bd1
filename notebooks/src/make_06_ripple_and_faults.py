"""Writes notebooks/06-ripple-and-faults.ipynb (unexecuted); the test suite executes it."""
from pathlib import Path

import nbformat as nbf

cells = []
def md(s):
    cells.append(nbf.v4.new_markdown_cell(s))


def code(s):
    cells.append(nbf.v4.new_code_cell(s))



md("""# 06 — Adaptive ripple cancellation and fault tolerance (sections IV and V)

The virtual lab runs the paper's controller (`design/paper.toml`) on the calibrated run-time plant of Fig. 4
(`tapeid.lab.PAPER_FIG4_EFFECTS`) with eccentric packs on both reels (20 µm each). This notebook
reproduces

* **Fig. 9**: tension spectra with and without ARC, at the paper's radii (reel 2 full, tape winding onto reel 1);
* **Fig. 10**: a start-up and run with ARC;
* **Fig. 11**: an encoder disconnected in mid-run, detected by the reduced-order observer of eqs. (23)-(27),
  and the transport stopped under tension control (ARC off, as in the paper).

Three ARC settings are compared. The paper's *settings* are its procedure and its gains: "the phase of the plant
was determined by manually setting each φ and searching for the two corresponding instability boundaries. The
actual phase of the plant is close to the average of these two measurements" (section IV), with k₁ = k₂ = 0.06.
That search is run here on the lab (`search_arc_phase`: trial runs at k = 0.06, the growth rate of each reel's
ripple line, bisection of the two sign changes) and gives this plant's φᵢ. The paper's literal *numbers*
(φ₁ = 44°, φ₂ = 180°) came out of that procedure on the paper's hardware; they are run here too. Last, the
automatic setting (φᵢ from the linearised plant, scheduled with the radii) is run over a whole reel.""")
code("""%matplotlib inline
import math
import numpy as np
import matplotlib.pyplot as plt
from scipy.signal import welch

from tapeid.control import PAPER_ARC, ArcSettings, arc_plant, load_design
from tapeid.lab import (PAPER_FIG4_EFFECTS, Lab, automatic, convergent_gains, fault_lab, monitor_events, parse_arc,
                        reduction, ripple, run_time, search_arc_phases, searched_arc, startup_runs, steady_runs)
from tapeid.model import OperatingPoint
from IPython.display import display


def readme_figures(**values):
    # the figures README.md quotes from this notebook, as data (tests/test_notebooks.py compares them with it)
    display({"application/vnd.tapeid.readme+json": {k: float(v) for k, v in values.items()}}, raw=True)


design = load_design("../design/paper.toml")
ECC = "reel_eccentricity:e1=2e-5,e2=2e-5,phase1=0.3,phase2=1.1"
lab = Lab.create(design, PAPER_FIG4_EFFECTS + (ECC,))
R1, R2, SPEED = 0.0114, 0.0200, -5.08   # reel 2 full, tape-up on reel 1 (section IV)
op = OperatingPoint(R1, R2, SPEED, 0.28)
pl = arc_plant(lab.model, lab.plant, design, op, lab.closed_loop.effect_params)
for i, paper_phi in ((0, 44.0), (1, 180.0)):
    off = abs((paper_phi - pl.phase_deg[i] + 180) % 360 - 180)
    print(f"reel {i + 1}: f = {pl.freqs_hz[i]:.1f} Hz, plant phase {pl.phase_deg[i]:7.1f} deg, |P| = "
          f"{pl.gain_n_per_v[i]:.3f} N/V; the paper's phi = {paper_phi:g} deg is {off:.0f} deg away")""")
md("""## The paper's phase search, on the lab

Each reel's ARC alone, k = 0.06, a 2 s trial run per φ from the paper's radii; the rate is the slope of the log
amplitude of that reel's line in the measured tension (0.2 s windows). A scan every 30° brackets the two sign
changes, each is bisected to 1°, and φᵢ is set at the average of the two boundaries, as the paper did. The
exact region `arc.py` computes on the linearised plant (`ArcPlant.stable_phases`) is drawn for comparison.""")
code("""searches = search_arc_phases(lab, r1=R1, r2=R2, speed=SPEED)
searched = searched_arc(searches)
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
for s, ax in zip(searches, axes):
    print(s.summary())
    tr = sorted(s.trials, key=lambda t: t.phi_deg)
    ax.plot([t.phi_deg for t in tr], [min(t.rate_per_s, 8.0) for t in tr], "o-", ms=3, label="lab trials")
    ax.axhline(0, color="k", lw=0.6)
    for b in s.boundaries_deg:
        ax.axvline(b, color="g", ls="--")
    ax.axvline(s.phi_deg, color="g", label=f"searched phi = {s.phi_deg:.1f} deg")
    for b in s.model_region_deg:
        ax.axvline((b + 180) % 360 - 180, color="r", ls=":")
    ax.axvline(s.model_phase_deg, color="r", lw=0.8, label=f"model phase {s.model_phase_deg:.1f} deg")
    ax.set_xlabel(f"phi_{s.reel} [deg]"); ax.set_ylabel("line growth rate [1/s]"); ax.set_title(f"reel {s.reel}, k = {s.k:g}")
    ax.legend(fontsize=7)
plt.tight_layout(); plt.show()
readme_figures(searched_phi1_deg=searches[0].phi_deg, searched_phi2_deg=searches[1].phi_deg)


def apart(a, b):  # degrees from a to b, wrapped to (-180, 180]
    return (b - a + 180) % 360 - 180


# what the text below says of the search (tests/test_notebooks.py compares it with these)
(lo1, hi1), (lo2, hi2) = searches[0].boundaries_deg, searches[1].boundaries_deg
(mlo1, mhi1), (mlo2, mhi2) = searches[0].model_region_deg, searches[1].model_region_deg
readme_figures(arc_reel2_off_model_deg=max(abs(apart(mlo2, lo2)), abs(apart(mhi2, hi2))),
               arc_reel1_lower_off_model_deg=abs(apart(mlo1, lo1)), arc_reel1_upper_inside_model_deg=apart(hi1, mhi1),
               arc_paper_phi1_off_searched_deg=abs(apart(44.0, searches[0].phi_deg)))""")
md("""On reel 2 the lab's boundaries fall within 5° of the model's region; on reel 1 the lower one within 5° and the
upper one 18° inside it, because the radii drift in a 2 s trial at 5 m/s (with 1 s trials it lands within 1° of
the model's, but the slow reel-1 rate is then measured over half as many windows). The paper's φ₁ = 44° and
φ₂ = 180° both lie inside this lab's regions; φ₁ = 44° is 67° from the searched phase, so at k₁ = 0.06 reel 1
adapts at about a third of the rate. The automatic setting puts φᵢ at the model's phase and picks kᵢ for a 0.2 s
adaptation.""")
code("""auto = ArcSettings(phi_deg=pl.phase_deg, k=convergent_gains(lab, op))
runs = steady_runs(lab, [None, searched, PAPER_ARC, auto], r1=R1, r2=R2, speed=SPEED, duration_s=4.0)
off = runs[0]
names = ("no ARC", "paper's procedure", "paper's numbers", "automatic phase")
r_off = ripple(off, 2.0)
print("window [2, 4) s, after 2 s of adaptation:")
for name, r in zip(names, runs):
    rp, red = ripple(r, 2.0), reduction(r_off, ripple(r, 2.0))
    print(f"{name:18s} std {1e3 * rp.std:5.2f} mN ({100 * red.std_fraction:4.0f} % less), lines "
          f"{1e3 * rp.lines[0]:5.2f} / {1e3 * rp.lines[1]:5.2f} mN ({red.lines_db[0]:4.1f} / {red.lines_db[1]:4.1f} dB less)")
    if r is not off:  # the README quotes each setting's std reduction and line reductions (as falls: negative)
        key = {"paper's procedure": "procedure", "paper's numbers": "numbers", "automatic phase": "automatic"}[name]
        readme_figures(**{f"{key}_std_pct": -100 * red.std_fraction, f"{key}_line1_db": -red.lines_db[0],
                          f"{key}_line2_db": -red.lines_db[1]})""")
code("""fig, ax = plt.subplots(figsize=(8, 4))
fs = design.sample_rate_hz
labels = ("(a) no ARC", "(b) ARC, paper's procedure (searched phi, k = 0.06)", "paper's numbers (44, 180 deg)",
          "automatic phase")
for r, label in zip(runs, labels):
    T = r["T"][r.t >= 2.0]
    f, P = welch(T - T.mean(), fs=fs, nperseg=500)
    ax.semilogy(f, np.sqrt(P), label=label)
late = off.t >= 2.0  # the radii have moved since the start: the rotation frequencies in this window
for w_true, n in (("omega1_true", "f1"), ("omega2_true", "f2")):
    fr = np.mean(np.abs(off[w_true][late])) / (2 * math.pi)
    ax.axvline(fr, color="k", ls=":", lw=0.8)
    ax.text(fr, ax.get_ylim()[1] * 0.5, n)
ax.set_xlabel("frequency [Hz]"); ax.set_ylabel("tension spectrum [N/sqrt(Hz)]"); ax.set_xlim(0, 150)
ax.set_title("Fig. 9: steady tension ripple, reel 2 full, 5.08 m/s onto reel 1"); ax.legend(fontsize=7); plt.show()""")
md("""## The paper's procedure and the paper's numbers over a longer run

16 s from the paper's radii (reel 2 empties from 20.0 to 11.9 mm), ripple and line reductions in 1 s windows.
With k = 0.06 the reel-1 ARC is slow (about 1.5 s) and follows the drifting radii with a residual of a few mN
that turns from one window to the next, so in 1 s windows reel 1's line hovers around 20 dB (over 2 s windows
the turning residual averages down and it reads above). With the paper's numbers reel 1's line takes about 7 s
to come down 20 dB; both fixed settings lose reel 2's line as r2 moves away from the radii they were set at
("around a chosen set of operating radii", section IV).""")
code("""long = steady_runs(lab, [None, searched, PAPER_ARC], r1=R1, r2=R2, speed=SPEED, duration_s=16.0)
print("window     r2 [mm]   procedure: std, line 1, line 2   |   numbers: std, line 1, line 2")
for a in range(16):
    w = [ripple(r, a, a + 1) for r in long]
    rs, rl = reduction(w[0], w[1]), reduction(w[0], w[2])
    print(f"[{a:2d}, {a + 1:2d}) s  {1e3 * long[0]['r2_true'][int(a / 0.002)]:5.2f}   {100 * rs.std_fraction:5.1f} % "
          f"{rs.lines_db[0]:5.1f} {rs.lines_db[1]:5.1f} dB   |   {100 * rl.std_fraction:5.1f} % {rl.lines_db[0]:5.1f} "
          f"{rl.lines_db[1]:5.1f} dB")""")
md("""## Fig. 10 — a run with ARC

From rest, the raised cosine to 5.08 m/s; ARC is suspended during the start (the schedule's start-up phase) and
adapts once the run has settled. The phases are the automatic schedule over the whole reel.""")
code("""plant = lab.plant
area = R1**2 + R2**2
sched = parse_arc("auto", lab, R1, R2, SPEED)  # the automatic phase over every radius these packs reach
su_off, su_on = startup_runs(lab, [None, sched], r1=R1, r2=R2, direction=-1, duration_s=2.0)
fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
axes[0].plot(su_on.t, -su_on["V_true"]); axes[0].set_ylabel("speed [m/s]")
axes[1].plot(su_off.t, su_off["T_true"], lw=0.6, label="no ARC")
axes[1].plot(su_on.t, su_on["T_true"], lw=0.6, label="ARC")
axes[1].set_ylabel("tension [N]"); axes[1].legend()
axes[2].plot(su_on.t, su_on["arc1"], label="u_ARC,1"); axes[2].plot(su_on.t, su_on["arc2"], label="u_ARC,2")
axes[2].set_ylabel("feedforward [V]"); axes[2].set_xlabel("t [s]"); axes[2].legend()
axes[0].set_title("Fig. 10: start-up and run with ARC"); plt.show()""")
md("""## The automatic phase over a whole reel

Reel 2 full to nearly empty at 5.08 m/s (20.7 s): φᵢ and kᵢ scheduled on the controller's reel-1 radius (eq. (34)).""")
code("""r2a, r2b = 0.0210, 0.0103
A = plant.r_outer**2 + plant.r_inner**2
r1a = math.sqrt(A - r2a**2)
dur = math.pi * (r2a**2 - r2b**2) / plant.thickness / abs(SPEED)
whole = automatic(lab, (r1a, math.sqrt(A - r2b**2)), A, SPEED)
w_off, w_on = steady_runs(lab, [None, whole], r1=r1a, r2=r2a, speed=SPEED, duration_s=dur)
starts = np.arange(1.0, dur - 1.0, 1.0)
red = [1 - ripple(w_on, a, a + 1).std / ripple(w_off, a, a + 1).std for a in starts]
r2s = [w_on["r2_true"][int(a / 0.002)] * 1e3 for a in starts]
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].plot(r2s, 100 * np.array(red), "o-"); ax[0].axhline(80, color="r", ls="--")
ax[0].set_xlabel("reel-2 radius [mm]"); ax[0].set_ylabel("ripple std reduction [%]"); ax[0].invert_xaxis()
rows = np.array(whole.schedule)
ax[1].plot(rows[:, 0] * 1e3, rows[:, 1], "o-", label="phi_1"); ax[1].plot(rows[:, 0] * 1e3, rows[:, 2], "s-", label="phi_2")
ax[1].set_xlabel("reel-1 radius [mm]"); ax[1].set_ylabel("regressor phase [deg]"); ax[1].legend()
plt.tight_layout(); plt.show()
print(f"least reduction over the reel: {100 * min(red):.0f} %")
readme_figures(automatic_least_over_reel_pct=100 * min(red))""")
md("""## Fig. 11 — an encoder disconnected in mid-run

Reel 1's encoder count freezes at t = 0.6 s. The observer's estimate and the (now zero) encoder velocity part by
more than 10 %; the controller names the fault and runs the two-step stop: v_i decays by 0.95 per sample while the
tension loop stays on (ARC off, as in the paper).""")
code("""flab = fault_lab(design, PAPER_FIG4_EFFECTS + (ECC,))
res = run_time(flab, [("encoder_disconnect", 0.6)], duration_s=2.5, seed=3)[0]
ev = monitor_events(res)
for e in ev:
    print(f"t = {e.t:.3f} s: {e.test} -> {e.fault}; {e.action}")
fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
axes[0].plot(res.t, res["V_true"], label="tape speed (true)"); axes[0].plot(res.t, res["V"], lw=0.6, label="controller's V")
axes[0].set_ylabel("speed [m/s]"); axes[0].legend()
axes[1].plot(res.t, res["omega1"], lw=0.6, label="encoder omega1"); axes[1].plot(res.t, res["obs1"], label="observer omega1")
axes[1].set_ylabel("[rad/s]"); axes[1].legend()
axes[2].plot(res.t, res["T_true"]); axes[2].axhline(0.6, color="r", ls="--"); axes[2].axhline(0.0, color="r", ls="--")
axes[2].set_ylabel("tension [N]"); axes[2].set_xlabel("t [s]")
for a in axes:
    a.axvline(ev[0].t, color="k", ls=":")
axes[0].set_title("Fig. 11: encoder 1 disconnected at 0.6 s, detected, stopped under tension control"); plt.show()
k = int(0.6 / 0.002)
print(f"tension during the stop: [{res['T_true'][k:].min():.3f}, {res['T_true'][k:].max():.3f}] N")
readme_figures(encoder_detected_after_ms=1e3 * (ev[0].t - 0.6), encoder_stop_least_n=res["T_true"][k:].min(),
               encoder_stop_most_n=res["T_true"][k:].max())""")

md("""## Every fault, at power-up and at run time

The initialisation tests (section V-A) on a good transport and on each faulty one, then the run-time checks
(section V-B) with each run-time fault switched on at 0.6 s (the stiction is there from power-up).""")
code("""from tapeid.lab import FAULTS, init_tests
for name in (None,) + FAULTS:
    rep, _ = init_tests(flab, name)
    last = rep.tests[-1]
    print(f"{str(name):20s} -> {rep.fault or 'passed':20s} ({last.name}: {last.detail})")""")
code("""runs = [(None, 0.0), ("encoder_disconnect", 0.6), ("tape_break", 0.6), ("amplifier_failure", 0.6), ("guide_stiction", 0.0)]
out = run_time(flab, runs, duration_s=1.2, seed=3)
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
for (name, at), r in zip(runs, out):
    ev = monitor_events(r)
    print(f"{str(name):20s}: " + ("; ".join(f"t = {e.t:.3f} s {e.test} -> {e.fault or '?'}" for e in ev) or "no check fired"))
    if name in ("tape_break", "amplifier_failure"):
        ax[0].plot(r.t, r["omega1_true"], label=f"{name}: reel 1"); ax[0].plot(r.t, r["omega2_true"], "--", label=f"{name}: reel 2")
        ax[0].axvline(ev[0].t, color="k", ls=":"); ax[0].axvline(ev[0].t + 0.06, color="r", ls=":")
ax[0].set_xlim(0.55, 0.8); ax[0].set_xlabel("t [s]"); ax[0].set_ylabel("reel speed [rad/s]"); ax[0].legend(fontsize=7)
ax[0].set_title("proportional stop: detection (black) and +60 ms (red)")
r = out[-1]
ax[1].plot(r.t, r["T"], label="measured (reel-2 side)"); ax[1].plot(r.t, r["T_true"], label="span tension")
ax[1].set_xlim(0, 0.4); ax[1].set_xlabel("t [s]"); ax[1].set_ylabel("tension [N]"); ax[1].legend()
ax[1].set_title("guide stiction: the start-up transient trips the checks")
plt.tight_layout(); plt.show()""")

nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
nbf.write(nb, Path(__file__).resolve().parents[1] / "06-ripple-and-faults.ipynb")
