"""Figures of a diagnosis (matplotlib; no computation beyond evaluating the models).

* `plot_channels`: per channel, the measured response against the nominal model, nominal + the
  best effect and nominal + the whole chain, magnitude and unwrapped phase, gap bands shaded;
* `plot_shrink`: the shrink of every effect tried (bars; significant ones filled);
* `plot_residual_spectrum`: the order spectra of the tension lines with each reel's rotation
  frequency V/(2 pi r) marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from tapeid.atomic import atomic_open
from tapeid.diagnose.compare import ModelSpec, response


def _figure(nrows: int = 1, ncols: int = 1, figsize=(7, 3.5), **kwargs):
    """A Figure not registered with pyplot (no global state, any backend), and its axes."""
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **kwargs)


def plot_channels(diagnosis, fmax: float = 150.0):
    """Bode plots of the four channels: data, nominal, nominal + chain; gap bands shaded."""
    ev = diagnosis.evidence
    fig, axes = _figure(2, 4, figsize=(16, 6), sharex=True)
    if ev.frf is None:
        return fig
    keep = (ev.frf.freqs_hz >= 1.0) & (ev.frf.freqs_hz <= fmax)
    f = ev.frf.freqs_hz[keep]
    Gd = ev.frf.response[keep]
    res = diagnosis.result
    models = [("nominal", ModelSpec(ev.plant))]
    if res is not None:
        models = [("nominal (D refitted)", res.baseline)]
        if res.chain:
            models.append((f"nominal + {res.chain[0].effect} (best)", res.chain[0].spec))
        if len(res.chain) > 1:
            models.append(("nominal + " + " + ".join(diagnosis.chain), res.final))
    curves = [(label, response(spec, ev.operating_point, f, 1.0 / ev.fs)) for label, spec in models]
    for j, (i, o) in enumerate([(0, 0), (1, 0), (0, 1), (1, 1)]):
        name = f"{ev.frf.inputs[i]}->{ev.frf.outputs[o]}"
        am, ap = axes[0, j], axes[1, j]
        am.semilogx(f, 20 * np.log10(np.abs(Gd[:, o, i])), ".", ms=2, color="k", label="data")
        ph_d = np.degrees(np.unwrap(np.angle(Gd[:, o, i])))
        ap.semilogx(f, ph_d, ".", ms=2, color="k")
        for label, G in curves:
            am.semilogx(f, 20 * np.log10(np.abs(G[:, o, i])), label=label)
            ph = np.degrees(np.unwrap(np.angle(G[:, o, i])))
            ap.semilogx(f, ph - 360.0 * np.round((ph[0] - ph_d[0]) / 360.0))  # same branch as the data
        for g in diagnosis.gaps:
            if g.channel == name:
                for ax in (am, ap):
                    ax.axvspan(g.band_hz[0], g.band_hz[1], color="tab:red", alpha=0.08)
        am.set_title(name)
        ap.set_xlabel("frequency [Hz]")
    axes[0, 0].set_ylabel("magnitude [dB]")
    axes[1, 0].set_ylabel("phase [deg]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.get_layout_engine().set(rect=(0, 0.06, 1, 1))  # room for the figure legend below the axes
    return fig


def plot_shrink(diagnosis):
    """Bar chart of the shrink of each effect tried on the nominal model."""
    fig, ax = _figure()
    ranking = diagnosis.result.ranking if diagnosis.result else ()
    names = [c.effect for c in ranking]
    vals = [c.shrink for c in ranking]
    colors = ["tab:blue" if c.significant else "lightgray" for c in ranking]
    ax.bar(range(len(names)), vals, color=colors)
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("shrink = 1 - after/before")
    ax.set_title(f"{diagnosis.dataset}: best = {diagnosis.best}")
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
    ax.set_xlabel("reel rotation frequency V/(2 pi r) [Hz]")
    ax.set_ylabel("tension line power / noise floor")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    else:  # no noise-injection or steady runs at speed: no lines to measure
        ax.text(0.5, 0.5, "no tension lines measured (no runs at speed)", transform=ax.transAxes, ha="center")
    return fig


def save_figures(diagnosis, folder) -> list[Path]:
    """Write the three figures as PNG into ``folder``; returns the paths."""
    folder = Path(folder)
    out = []
    for name, fn in (("channels", plot_channels), ("shrink", plot_shrink), ("residual-spectrum", plot_residual_spectrum)):
        fig = fn(diagnosis)
        path = folder / f"diagnosis-{name}.png"
        with atomic_open(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=110)
        out.append(path)
    return out
