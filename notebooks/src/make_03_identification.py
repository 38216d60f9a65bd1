"""Writes notebooks/03-identification.ipynb (unexecuted); the test suite executes it."""
from pathlib import Path

import nbformat as nbf

nb = nbf.v4.new_notebook()
md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
nb.cells = [
    md("""# 03 — Identification: the paper's Fig. 4 with error bars, and a fitted plant

Appendix B of the paper: 20 noise-injection runs of 1024 samples at 500 Hz, the loops closed with lowered gains.
From the shipped `datasets/paper-fig4`:

* the MIMO frequency response by the **instrumented** estimator G = (Y D^H)(U D^H)^-1 (the logged injection d as
  instrument, transient suppressed by the Local Polynomial Method), with 95 % bands from the run-to-run scatter;
* the paper's **direct** estimator G = Phi Psi^H (Psi Psi^H)^-1 next to it, and its bias;
* the one CasADi model's sampled-data response **fitted** to it (frequency-domain maximum likelihood, IPOPT, exact
  derivatives): K, D, the delay tau, and the two lags of the tension path, with standard errors and the Cramer-Rao bound."""),
    code("""%matplotlib inline
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import display

from tapeid.data import load_dataset
from tapeid.ident import estimate_frf, frf_resonance, identify

ROOT = Path.cwd().parent


def readme_figures(**values):
    # the figures README.md quotes from this notebook, as data (tests/test_notebooks.py compares them with it)
    display({"application/vnd.tapeid.readme+json": {k: float(v) for k, v in values.items()}}, raw=True)

ds = load_dataset(ROOT / "datasets" / "paper-fig4")
res = identify(ds, parameters=["K", "D", "tau", "sensor_lag", "amplifier_lag"])
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    direct = estimate_frf(ds, estimator="direct")
fit = res.fit
print(f"{ds.name}: {res.frf.n_runs} runs; IPOPT {fit.status}; 2 cost/dof = {2 * fit.cost / fit.dof:.2f}")"""),
    md("## Fig. 4, measured with 95 % bands, and the fitted model over it"),
    code("""shown = res.frf.select(0.0, 150.0)
fig = shown.plot(channels=["u1->T", "u2->T"],
                 model={"fitted model": lambda f: fit.frequency_response(f),
                        "direct estimator": direct.select(0.0, 150.0)})
fig.suptitle("Fig. 4 (paper-fig4): instrumented estimate with 95 % bands, direct estimate, fitted model")
display(fig)
for ch in ("u1->T", "u2->T"):
    r = frf_resonance(res.frf, ch)
    print(f"measured {ch}: resonance {r.peak_hz:.2f} Hz, lag {r.lag_deg:.0f} deg   (paper: 22 Hz, 128 deg)")
f_mode, lag = fit.tension_mode()
print(f"fitted model: tension mode {f_mode:.2f} Hz, u1->T lag {lag:.0f} deg")"""),
    md("## The fitted parameters against the lab's truth\n\nThe identification never reads the dataset's `[truth]` table; here we read it to score the fit."),
    code("""truth = {"K": ds.truth["reported"]["air_entrainment"]["K_eff"], "D": 2.0,
         "tau": ds.truth["reported"]["transport_delay"]["tau"],
         "sensor_lag.tau": ds.truth["reported"]["sensor_lag"]["tau"],
         "amplifier_lag.tau": ds.truth["reported"]["amplifier_lag"]["tau"]}
print(f"{'parameter':<20}{'estimate':>12}{'std. error':>12}{'CRLB':>12}{'truth':>12}{'error':>9}")
for name, value, se, unit in zip(fit.names, fit.values, fit.se, fit.units):
    print(f"{name:<20}{value:>12.5g}{se:>12.3g}{res.crlb[name]:>12.3g}{truth[name]:>12.5g}{100 * (value / truth[name] - 1):>8.1f}%  {unit}")"""),
    md("""The standard errors are those of a model that is exactly right; the errors of up to 1.6 % (K) are
larger than them: they are the structural error of fitting one operating point to runs over which the radii drift
by about 1 mm, and of a film compliance that also responds to the tension. The issue asks for 5 %.

## Direct against instrumented: the bias of the paper's estimator under feedback"""),
    code("""b = res.direct_bias
for ch in ("u1->T", "u2->T", "u1->V", "u2->V"):
    print(f"{ch}: direct - instrumented, median {b.band_hz[0]:g}-{b.band_hz[1]:g} Hz: {b.gain_db[ch]:+.3f} dB, {b.phase_deg[ch]:+.2f} deg")
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5), sharex=True)
f = res.frf.freqs_hz
for ch in ("u1->T", "u2->T"):
    ratio = direct.channel(ch) / res.frf.channel(ch)
    ax[0].semilogx(f, 20 * np.log10(np.abs(ratio)), ".", ms=2, label=ch)
    ax[1].semilogx(f, np.angle(ratio, deg=True), ".", ms=2, label=ch)
ax[0].set_ylabel("direct / instrumented [dB]"); ax[1].set_ylabel("phase difference [deg]")
for a in ax: a.set_xlabel("frequency [Hz]"); a.grid(alpha=0.3); a.legend()
plt.tight_layout(); plt.show()"""),
    md("""With the lab's 2 mN tension-sensor noise and an injection sized for 20 % tension variation, the feedback of
sensor noise into u is small against the injection, so the direct estimator's bias is small here; the unit test
`tests/test_frf.py` shows it at -3 dB and -10 deg with a noisier sensor, where the instrumented estimator stays
unbiased.

## Coherence"""),
    code("""display(res.frf.plot_coherence())"""),
    md("""## The spring against the injection's level

The air film's compliance grows as T^-2/3 (`tapeid.model.air_spring_constant`), so under the 20 % tension std of
the Fig. 4 recipe the best linear spring is softer than the small-signal 600 N/m. The same recipe (`datasets/make.py`:
seed 2, loop gains halved) at 10 % and 5 % tension std, each through `identify` with the structure chosen from the
data, shows the spring stiffening towards it."""),
    code("""import tempfile

from tapeid.artefacts import write_dataset_folder
from tapeid.control import load_design
from tapeid.lab import DATASET_DIGITS, PAPER_FIG4_EFFECTS, Lab, noise_injection

lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), PAPER_FIG4_EFFECTS)
springs = {}
with tempfile.TemporaryDirectory() as tmp:
    for level in (0.1, 0.05):
        run = noise_injection(lab, gain_scale=(0.5, 0.5), seed=2, tension_variation=level, name=f"fig4-{level:g}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = identify(write_dataset_folder(run.dataset, Path(tmp) / f"fig4-{level:g}", digits=DATASET_DIGITS))
        springs[level] = r.fit.params["K"]
        print(f"tension std {level:.0%}: {', '.join(r.structure)}; K {r.fit.params['K']:.1f} "
              f"± {r.fit.standard_errors['K']:.1f} N/m")
readme_figures(K_at_10pct_std=springs[0.1], K_at_5pct_std=springs[0.05])"""),
]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, Path(__file__).resolve().parents[1] / "03-identification.ipynb")
