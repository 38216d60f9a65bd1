"""Plots of estimated frequency responses (the only tapeid module that imports matplotlib).

Figures are built as :class:`matplotlib.figure.Figure` objects, never through pyplot's global
state, so this works headless and in threads. Nothing from tapeid is imported here: the functions
take any object with the attributes of ``tapeid.ident.FrequencyResponse`` (``freqs_hz``,
``channels``, ``outputs``, ``inputs``, ``output_units``, ``input_units``, ``coherence`` and the
methods ``magnitude_db``, ``phase_deg``, ``bounds95``, ``channel``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

#: The titles' height in axes units, given so that matplotlib does not place them itself: its
#: placement measures every tick label of the axes at each draw (a quarter of a Bode figure's
#: drawing) to lift a title over ticks or an offset text at the top, which these axes do not have.
TITLE_Y = 1.0


def fixed_layout(fig: Figure, nrows: int, ncols: int, left: float, right: float, bottom: float, top: float,
                 wspace: float, hspace: float) -> None:
    """Place a grid of axes by margins and gaps in inches (``subplots_adjust``), instead of a
    layout engine. Matplotlib's constrained layout measures every tick label of every axes before
    each draw (a third of a 2 x 4 Bode figure's drawing: 0.4 s of a report's); these figures' labels
    are of known kinds (a few digits, one-line titles and axis labels), for which the margins are
    given with room for a tick label one digit longer than paper-fig4's."""
    w, h = fig.get_size_inches()
    aw = (w - left - right - (ncols - 1) * wspace) / ncols
    ah = (h - bottom - top - (nrows - 1) * hspace) / nrows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace / aw, hspace=hspace / ah)


#: The height of a row of a figure legend below the axes (`legend_below`) at 11 pt [in].
LEGEND_ROW_IN = 0.3


def legend_below(fig: Figure, handles: Sequence[Any], labels: Sequence[str], fontsize: float = 11) -> int:
    """A figure legend centred at the bottom of ``fig``, in as many columns as fit its width (one row
    when the labels are short; a chain of four effects is one long label); returns its rows, for
    the margin below the axes (`LEGEND_ROW_IN` a row beyond the first)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # measured as the PNG draws the text

    renderer = FigureCanvasAgg(fig).get_renderer()
    for ncol in range(len(labels), 0, -1):
        legend = fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=fontsize, frameon=False)
        if ncol == 1 or legend.get_window_extent(renderer).width <= 0.98 * fig.bbox.width:
            return -(-len(labels) // ncol)
        legend.remove()
    return 0  # no labels


def _model_channel(model: Any, channel: str, frf: Any, f_hz: np.ndarray) -> np.ndarray:
    """Complex response of one channel of a model on the grid `f_hz` (Hz)."""
    if callable(getattr(model, "response", None)):
        model = model.response                                # a LinearModel or PlantModel: f_hz -> (nf, out, in)
    elif hasattr(model, "frequency_response") and callable(model.frequency_response):
        model = model.frequency_response                      # a FitResult
    value = model(f_hz) if callable(model) else model
    if hasattr(value, "response") and hasattr(value, "freqs_hz"):   # another FrequencyResponse
        return value.channel(channel)
    if isinstance(value, Mapping):
        return np.asarray(value[channel], dtype=complex)
    arr = np.asarray(value, dtype=complex)
    inp, out = channel.split("->")
    if arr.ndim == 3:
        return arr[:, list(frf.outputs).index(out), list(frf.inputs).index(inp)]
    if arr.ndim == 1 and len(frf.channels) == 1:
        return arr
    raise ValueError(f"model for channel {channel!r} must be an array (nf, n_out, n_in), a dict "
                     f"channel -> array or a callable f_hz -> such an array; got shape {arr.shape}")


def _model_grid(model: Any, frf: Any) -> np.ndarray:
    if hasattr(model, "freqs_hz") and hasattr(model, "response"):
        return np.asarray(model.freqs_hz)
    if callable(model) or hasattr(model, "frequency_response") or callable(getattr(model, "response", None)):  # dense grid
        f = np.asarray(frf.freqs_hz)
        return np.geomspace(f.min(), f.max(), max(400, f.size))
    return np.asarray(frf.freqs_hz)


def _shade(ax: Any, f: np.ndarray, lo: np.ndarray, hi: np.ndarray, good: np.ndarray, points: np.ndarray,
           label: str | None = None) -> None:
    """The 95% band between ``lo`` and ``hi`` (full where ``good``, faded elsewhere) and the points
    that are not ``good`` as faded dots, all in one PolyCollection."""
    from matplotlib.collections import PolyCollection  # with the figure: see the module doc
    from matplotlib.colors import to_rgba  # with the figure

    polys, colors = [], []
    start = 0
    for k in range(1, f.size + 1):
        if k == f.size or good[k] != good[start]:
            idx = np.arange(start, min(k + 1, f.size))  # overlap one point: the band stays continuous
            polys.append(np.column_stack([np.concatenate([f[idx], f[idx][::-1]]),
                                          np.concatenate([lo[idx], hi[idx][::-1]])]))
            colors.append(to_rgba("C0", 0.25 if good[start] else 0.07))
            start = k
    sel = good & np.isfinite(points)
    span = float(np.ptp(points[sel])) if sel.sum() > 1 else 1.0
    dy = 0.02 * max(span, 1e-9)
    for x, y in zip(f[~good], points[~good]):
        if np.isfinite(y):
            polys.append(np.array([[x / 1.02, y], [x, y + dy], [x * 1.02, y], [x, y - dy]]))
            colors.append(to_rgba("C0", 0.35))
    pc = PolyCollection(polys, facecolors=colors, edgecolors="none", label=label)
    ax.add_collection(pc)
    ax.set_xscale("log")
    ax.autoscale_view()


def bode(frf: Any, channels: Sequence[str] | None = None,
         models: Mapping[str, Any] | None = None, ax: Any = None, coherence_min: float = 0.5) -> Figure:
    """Bode plot of an estimated frequency response with shaded 95% bands.

    Parameters
    ----------
    frf : FrequencyResponse
        The estimate (data points with shaded 95% magnitude and phase bands).
    channels : sequence of str, optional
        Channels such as ``"u1->T"``; default all, laid out as one column per channel.
    models : dict label -> model, optional
        Curves drawn over the data. A model is a complex array (nf, n_out, n_in) on the
        estimate's grid, a dict channel -> complex array (nf,), a callable ``f_hz -> `` either of
        these (evaluated on a dense grid), or another FrequencyResponse.
    ax : sequence of matplotlib Axes, optional
        ``2 * len(channels)`` axes: magnitude then phase axis of each channel, in order. Default:
        a new figure.
    coherence_min : float
        Points whose multiple coherence is below this are drawn faded and do not set the axis
        limits (the limits follow the coherent band).

    Returns
    -------
    matplotlib.figure.Figure
        Log frequency axis (Hz), magnitude in dB, unwrapped phase in degrees.
    """
    channels = list(frf.channels if channels is None else channels)
    if ax is None:
        fig = Figure(figsize=(3.2 * len(channels) + 1.0, 5.5))
        axes = fig.subplots(2, len(channels), sharex=True, squeeze=False)
        # constrained layout placed paper-fig4's axes 0.73 in from the left, 0.77 in apart, 0.04 in
        # from the right, 0.50 in from the bottom, 0.33 in apart and 0.24 in from the top
        fixed_layout(fig, 2, len(channels), left=0.82, right=0.06, bottom=0.5, top=0.24, wspace=0.86, hspace=0.34)
        pairs = [(axes[0, j], axes[1, j]) for j in range(len(channels))]
    else:
        flat = list(np.ravel(ax))
        if len(flat) != 2 * len(channels):
            raise ValueError(f"ax must hold {2 * len(channels)} axes (magnitude and phase per "
                             f"channel), got {len(flat)}")
        pairs = [(flat[2 * j], flat[2 * j + 1]) for j in range(len(channels))]
        fig = flat[0].figure
    f = np.asarray(frf.freqs_hz)
    coh_all = np.asarray(getattr(frf, "coherence", np.ones((f.size, len(frf.outputs)))))
    for ch, (ax_m, ax_p) in zip(channels, pairs):
        inp, out = ch.split("->")
        o_unit = frf.output_units[list(frf.outputs).index(out)]
        i_unit = frf.input_units[list(frf.inputs).index(inp)]
        mag, ph = frf.magnitude_db(ch), frf.phase_deg(ch)
        lo, hi, half = frf.bounds95(ch)
        good = coh_all[:, list(frf.outputs).index(out)] >= coherence_min
        floor = np.nanmin(mag) - 40.0   # draw a band reaching 0 (|G| inside the circle) finite
        lo_c = np.maximum(lo, floor)
        # one collection per axis: the 95% band (faded where incoherent) and the incoherent points as faded dots
        _shade(ax_m, f, lo_c, hi, good, mag, label=f"95% band (faded: coherence < {coherence_min:g})")
        ax_m.semilogx(f[good], mag[good], ".", color="C0", ms=2.5, label="estimate")
        _shade(ax_p, f, ph - half, ph + half, good, ph)
        ax_p.semilogx(f[good], ph[good], ".", color="C0", ms=2.5)
        lim_m, lim_p = [mag[good]], [ph[good]]
        for j, (label, model) in enumerate((models or {}).items()):
            fm = _model_grid(model, frf)
            gm = _model_channel(model, ch, frf, fm)
            ph_m = np.degrees(np.unwrap(np.angle(gm)))
            # shift the model phase by whole turns to lie next to the data's unwrapped phase
            ph_m += 360.0 * np.round((np.interp(fm[0], f, ph) - ph_m[0]) / 360.0)
            color = f"C{j + 1}"
            mag_m = 20.0 * np.log10(np.abs(gm))
            ax_m.semilogx(fm, mag_m, "-", color=color, lw=1.2, label=label)
            ax_p.semilogx(fm, ph_m, "-", color=color, lw=1.2)
            if good.any():
                inside = (fm >= f[good].min()) & (fm <= f[good].max())
                lim_m.append(mag_m[inside])
                lim_p.append(ph_m[inside])
        for a, vals in ((ax_m, lim_m), (ax_p, lim_p)):
            v = np.concatenate(vals) if vals else np.array([])
            v = v[np.isfinite(v)]
            if v.size >= 3:  # limits from the coherent band: noisy points beyond it do not set them
                span = max(float(v.max() - v.min()), 1e-9)
                a.set_ylim(float(v.min()) - 0.08 * span, float(v.max()) + 0.08 * span)
        ax_m.set_title(f"{ch}: magnitude", fontsize=10, y=TITLE_Y)
        ax_p.set_title(f"{ch}: phase", fontsize=10, y=TITLE_Y)
        ax_m.set_ylabel(f"|G| [dB re 1 {o_unit}/{i_unit}]")
        ax_p.set_ylabel("phase [deg]")
        ax_p.set_xlabel("frequency [Hz]")
        for a in (ax_m, ax_p):
            a.grid(True, which="both", alpha=0.3)
    pairs[0][0].legend(fontsize=9, loc="best")
    return fig


def coherence_plot(frf: Any, ax: Any = None) -> Figure:
    """Multiple coherence of each output against frequency (log axis, 0..1).

    Parameters
    ----------
    frf : FrequencyResponse
    ax : matplotlib Axes, optional
        Axis to draw on; default a new figure.
    """
    if ax is None:
        fig = Figure(figsize=(6.0, 3.0), layout="constrained")
        ax = fig.subplots()
    else:
        fig = ax.figure
    f = np.asarray(frf.freqs_hz)
    for o, name in enumerate(frf.outputs):
        ax.semilogx(f, np.asarray(frf.coherence)[:, o], "-", lw=1.0, label=name)
    ax.axhspan(0.0, 0.5, color="0.5", alpha=0.08, lw=0, label="below 0.5: mostly noise")
    ax.set_ylim(0.0, 1.05)
    ax.set_title("multiple coherence per output", fontsize=10, y=TITLE_Y)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("multiple coherence")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return fig


__all__ = ["bode", "coherence_plot"]
