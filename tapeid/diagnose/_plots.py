"""Figures of a diagnosis (matplotlib; no computation beyond evaluating the models).

* `plot_channels`: per channel, the measured response against the nominal model, nominal + the
  best effect and nominal + the whole chain, magnitude and unwrapped phase, gap bands shaded;
* `plot_shrink`: the shrink of every effect tried (bars; significant ones filled);
* `plot_residual_spectrum`: the order spectra of the tension lines with each reel's rotation
  frequency V/(2 pi r) marked.

Each returns a matplotlib Figure; the edge saves them (`tapeid.artefacts.write_diagnosis_figures`).
"""

from __future__ import annotations

__all__ = ["plot_channels", "plot_residual_spectrum", "plot_shrink"]

from types import MappingProxyType

import numpy as np
from matplotlib.figure import Figure

from tapeid.diagnose._compare import ModelSpec, response
from tapeid.plotting import LEGEND_ROW_IN, fixed_layout, legend_below

#: The titles' height in axes units, given so that matplotlib does not place them itself: its
#: placement measures every tick label of the axes at each draw (a quarter of a Bode figure's
#: drawing) to lift a title over ticks or an offset text at the top, which these axes do not have.
TITLE_Y = 1.0


def _figure(nrows: int = 1, ncols: int = 1, figsize=(7, 3.5), **kwargs):
    """A Figure not registered with pyplot (no global state, any backend), and its axes."""
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **kwargs)


#: The lowest shrink the shrink chart's axis shows: an effect that made the fit worse than that is cut
#: there (its value is written), so that the positive shrinks keep most of the height.
SHRINK_AXIS_FLOOR = -0.5

#: Below this multiple coherence an FRF point is mostly noise: drawn faded, and left out of the axis limits.
COHERENCE_MIN = 0.5


def coherent_limits(values, mask, pad: float = 0.08):
    """Axis limits of ``values`` over ``mask`` (the coherent points), padded; None when too few points."""
    v = np.asarray(values)[np.asarray(mask) & np.isfinite(values)]
    if v.size < 3:
        return None
    lo, hi = float(np.min(v)), float(np.max(v))
    span = max(hi - lo, 1e-9)
    return lo - pad * span, hi + pad * span


#: The channels figure's margins and gaps [in] (`tapeid.plotting.fixed_layout`): constrained layout
#: placed paper-fig4's axes 0.69 in from the left, 0.53 in apart, 0.04 in from the right, 0.98 in
#: from the bottom (a one-row figure legend below), 0.33 in apart, 0.24 in from the top.
CHANNELS_MARGINS_IN = MappingProxyType({"left": 0.78, "right": 0.06, "bottom": 0.98, "top": 0.25,
                                        "wspace": 0.62, "hspace": 0.34})


def plot_channels(diagnosis, fmax: float = 150.0):
    """Bode plots of the four channels: data, nominal, nominal + best effect, nominal + chain; gap
    bands shaded. Every panel is titled with its channel and quantity; the axis limits follow the
    coherent points (multiple coherence >= `COHERENCE_MIN`), the other points are drawn faded."""
    ev = diagnosis.evidence
    fig = Figure(figsize=(16, 7))
    axes = fig.subplots(2, 4, sharex=True)
    fixed_layout(fig, 2, 4, **CHANNELS_MARGINS_IN)
    if ev.frf is None:
        for ax in axes.ravel():
            ax.text(0.5, 0.5, "no frequency response (no noise-injection runs)", transform=ax.transAxes,
                    ha="center", fontsize=9)
        return fig
    keep = (ev.frf.freqs_hz >= 1.0) & (ev.frf.freqs_hz <= fmax)
    f = ev.frf.freqs_hz[keep]
    Gd = ev.frf.response[keep]
    coh = np.asarray(ev.frf.coherence)[keep]
    res = diagnosis.result
    models = [("nominal", ModelSpec(ev.plant))]
    if res is not None:
        models = [("nominal (D refitted)", res.baseline)]
        if res.chain:
            models.append((f"nominal + {res.chain[0].effect} (best)", res.chain[0].spec))
        if len(res.chain) > 1:
            models.append(("nominal + " + " + ".join(diagnosis.chain), res.final))
    curves = [(label, response(spec, ev.operating_point, f, 1.0 / ev.fs)) for label, spec in models]
    # the panels in the FRF's channel order (u1->V, u1->T, u2->V, u2->T), as in every 2 x 4 figure (`tapeid.plotting.bode`)
    order = [(i, o) for i in range(len(ev.frf.inputs)) for o in range(len(ev.frf.outputs))]  # vec(G), column-stacked
    for j, (i, o) in enumerate(order):
        name = f"{ev.frf.inputs[i]}->{ev.frf.outputs[o]}"
        good = coh[:, o] >= COHERENCE_MIN
        am, ap = axes[0, j], axes[1, j]
        mag_d = 20 * np.log10(np.abs(Gd[:, o, i]))
        ph_d = np.degrees(np.unwrap(np.angle(Gd[:, o, i])))
        am.semilogx(f[good], mag_d[good], ".", ms=3, color="k", label="data (coherent)")
        am.semilogx(f[~good], mag_d[~good], ".", ms=3, color="k", alpha=0.15, label="data, coherence < 0.5")
        ap.semilogx(f[good], ph_d[good], ".", ms=3, color="k")
        ap.semilogx(f[~good], ph_d[~good], ".", ms=3, color="k", alpha=0.15)
        mags, phs = [mag_d], [ph_d]
        for label, G in curves:
            m = 20 * np.log10(np.abs(G[:, o, i]))
            ph = np.degrees(np.unwrap(np.angle(G[:, o, i])))
            ph = ph - 360.0 * np.round((ph[0] - ph_d[0]) / 360.0)  # same branch as the data
            am.semilogx(f, m, label=label, lw=1.4)
            ap.semilogx(f, ph, lw=1.4)
            mags.append(m)
            phs.append(ph)
        for ax, vals in ((am, mags), (ap, phs)):
            lims = coherent_limits(np.concatenate([v[good] for v in vals]), np.ones(sum(good) * len(vals), bool))
            if lims is not None:
                ax.set_ylim(*lims)
            ax.grid(True, which="both", alpha=0.3)
            ax.tick_params(labelsize=9)
        for g in diagnosis.gaps:
            if g.channel == name:
                for ax in (am, ap):
                    ax.axvspan(g.band_hz[0], g.band_hz[1], color="tab:red", alpha=0.08)
        am.set_title(f"{name}: magnitude", fontsize=11, y=TITLE_Y)
        ap.set_title(f"{name}: phase", fontsize=11, y=TITLE_Y)
        ap.set_xlabel("frequency [Hz]")
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    rows = legend_below(fig, handles, labels, fontsize=11)
    if rows > 1:  # the legend's further rows below the axes' tick and axis labels
        bottom = CHANNELS_MARGINS_IN["bottom"] + (rows - 1) * LEGEND_ROW_IN
        fixed_layout(fig, 2, 4, **{**CHANNELS_MARGINS_IN, "bottom": bottom})
    return fig


def plot_shrink(diagnosis):
    """Bar chart of the shrink of each effect tried alone on the nominal model, in the ranking's
    order (by score): the first bar, the best effect, is highlighted; the whole chain's shrink is a
    dashed line. An effect that made the fit worse (a negative shrink) is a bar below zero, cut at
    `SHRINK_AXIS_FLOOR`, its value written above the zero line."""
    fig, ax = _figure(figsize=(7, 3.8))
    ranking = diagnosis.result.ranking if diagnosis.result else ()
    names = [c.effect for c in ranking]
    vals = [c.shrink for c in ranking]
    best = diagnosis.best
    colors = ["tab:blue" if c.effect == best else "tab:cyan" if c.significant else "lightgray" for c in ranking]
    ax.bar(range(len(names)), vals, color=colors)
    # a value written at its bar's end: a negative one at zero instead, inside the axes (written at
    # a shrink of -1.8 it lay far below them, and constrained layout, fitting it into the figure,
    # collapsed the axes to nothing: a nominal 40-run lab dataset's sensor_lag)
    for k, v in enumerate(vals):
        ax.text(k, max(v, 0.0), f"{v:.3g}", ha="center", va="bottom", fontsize=9)
    lowest = min(vals, default=0.0)
    if lowest < 0:
        ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(range(len(names)), [f"{k + 1}. {n}" for k, n in enumerate(names)], rotation=25, ha="right",
                  fontsize=9)
    ax.set_ylabel("shrink = 1 - after/before")
    if diagnosis.result is not None and diagnosis.chain:
        r = diagnosis.result
        m0, m1 = r.baseline_assessment.misfit, r.final_assessment.misfit
        shrink = 1.0 - m1 / m0 if m0 > 0 else 0.0
        ax.axhline(shrink, color="k", ls="--", lw=1.0, label=f"whole chain ({' + '.join(diagnosis.chain)}): "
                                                             f"{shrink:.4g}")
        ax.legend(fontsize=9, loc="upper right")
    ax.set_ylim(max(lowest, SHRINK_AXIS_FLOOR) * 1.1 if lowest < 0 else 0.0, 1.12)
    ax.set_title(f"{diagnosis.dataset}: effects ranked by score; best = {best}", fontsize=11, y=TITLE_Y)
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def plot_residual_spectrum(diagnosis):
    """Tension line power over noise floor per run, against each reel's rotation frequency."""
    fig, ax = _figure()
    for reel, color in ((1, "tab:blue"), (2, "tab:orange")):
        lines = [ln for ln in diagnosis.evidence.lines if ln.reel == reel]
        if not lines:
            continue
        ax.semilogy([ln.freq_hz for ln in lines], [ln.ratio for ln in lines], "o", color=color,
                    label=f"reel {reel}: order-1 line / floor")
        for ln in lines:
            ax.axvline(ln.freq_hz, color=color, alpha=0.15)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_title("once-per-revolution tension lines, one point per run and reel", fontsize=11, y=TITLE_Y)
    ax.set_xlabel("reel rotation frequency V/(2 pi r) [Hz]")
    ax.set_ylabel("tension line power / noise floor")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=9)
    else:  # no noise-injection or steady runs at speed: no lines to measure
        ax.text(0.5, 0.5, "no tension lines measured (no runs at speed)", transform=ax.transAxes, ha="center")
    return fig
