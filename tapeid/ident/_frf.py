"""The estimated MIMO frequency response u = [u1, u2] -> y = [V, T] with its uncertainty (Appendix B).

`FrequencyResponse` is what the estimators return (`_estimators`: noise-injection runs, eq. (31), with the
Local Polynomial Method of `_lpm`; `_periodic`: multisine runs) and what the fits and the diagnosis read.
"""

from __future__ import annotations

__all__ = ["CHI2_2_95", "FrequenciesDroppedWarning", "FrequencyResponse"]

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tapeid.errors import DatasetError, ParameterError
from tapeid.frozen import readonly

#: chi-square quantile with 2 degrees of freedom, P(chi2_2 <= x) = 1 - exp(-x/2): the 95 % circle of a
#: complex estimate has the radius sqrt(CHI2_2_95 var / 2).
CHI2_2_95 = -2.0 * math.log(0.05)


class FrequenciesDroppedWarning(RuntimeWarning):
    """Some frequencies were left out of an estimate because the input matrix was singular."""


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """An immutable estimated MIMO frequency response with its uncertainty.

    This is the interface the fitting engine (`engine_problem`, through `identify`) builds on; the attributes
    below are stable. All arrays are read-only.

    Attributes
    ----------
    freqs_hz : ndarray, shape (nf,)
        Frequencies, Hz (also available as :attr:`frequencies`). DFT lines k fs/n of the runs,
        k >= 1, up to Nyquist, minus any line dropped as singular.
    response : ndarray, shape (nf, n_out, n_in), complex
        G(j 2 pi f) in output units per input unit (m/s/V, N/V) (also :attr:`G`):
        ``response[k, o, i]`` is channel ``inputs[i]->outputs[o]``. It is the response of the
        sampled plant as the data see it: with inputs held over each sample (zero-order hold)
        that is the ZOH discretisation G_zoh(exp(j 2 pi f / fs)), which lags the continuous
        G(j 2 pi f) by about half a sample (36 deg at 100 Hz for fs = 500 Hz).
    covariance : ndarray, shape (nf, n_out*n_in, n_out*n_in), complex Hermitian
        ``Cov(vec G) = E[vec(dG) vec(dG)^H]`` at each frequency (column-stacked: channel
        ``inputs[i]->outputs[o]`` is entry ``i*n_out + o``), from the run-to-run (and, under
        LPM, line-to-line) scatter of the regression residuals.
    coherence : ndarray, shape (nf, n_out)
        Multiple coherence of each output with the regressors (u for ``direct``, d for
        ``instrumented``), after transient removal.
    condition_number : ndarray, shape (nf,)
        Condition number of the input matrix that is inverted: ``Psi Psi^H`` (direct) or
        ``U D^H`` (instrumented), in the local-polynomial sense under LPM.
    estimator, transient : str
        How it was estimated.
    n_runs : int
        Number of runs combined.
    outputs, inputs, output_units, input_units : tuple of str
        Signal names and units.
    """

    freqs_hz: np.ndarray
    response: np.ndarray
    covariance: np.ndarray
    coherence: np.ndarray
    condition_number: np.ndarray
    estimator: str
    n_runs: int
    transient: str = "lpm"
    outputs: tuple[str, ...] = ("V", "T")
    inputs: tuple[str, ...] = ("u1", "u2")
    output_units: tuple[str, ...] = ("m/s", "N")
    input_units: tuple[str, ...] = ("V", "V")
    _index: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        f = readonly(self.freqs_hz, float)
        g = readonly(self.response, complex)
        nf, no, ni = g.shape if g.ndim == 3 else (None, None, None)
        if nf is None or f.shape != (nf,):
            raise ParameterError(f"response must have shape (nf, n_out, n_in) matching freqs_hz "
                                 f"{f.shape}, got {np.shape(self.response)}")
        c = readonly(self.covariance, complex)
        coh = readonly(self.coherence, float)
        cn = readonly(self.condition_number, float)
        if c.shape != (nf, no * ni, no * ni) or coh.shape != (nf, no) or cn.shape != (nf,):
            raise ParameterError(f"covariance/coherence/condition_number shapes {c.shape}, "
                                 f"{coh.shape}, {cn.shape} do not match response {g.shape}")
        names = [tuple(str(x) for x in getattr(self, a)) for a in
                 ("outputs", "inputs", "output_units", "input_units")]
        if len(names[0]) != no or len(names[2]) != no or len(names[1]) != ni or len(names[3]) != ni:
            raise ParameterError(f"need {no} output and {ni} input names/units, got {names}")
        for attr, val in zip(("freqs_hz", "response", "covariance", "coherence",
                              "condition_number"), (f, g, c, coh, cn)):
            object.__setattr__(self, attr, val)
        for attr, val in zip(("outputs", "inputs", "output_units", "input_units"), names):
            object.__setattr__(self, attr, val)
        object.__setattr__(self, "n_runs", int(self.n_runs))
        index = {f"{i}->{o}": (oi, ii) for ii, i in enumerate(names[1])
                 for oi, o in enumerate(names[0])}
        object.__setattr__(self, "_index", index)

    def __repr__(self) -> str:  # the estimate by channel, not its arrays
        from tapeid.ident._summary import frf_summary  # no cycle: _summary imports no ident module

        return frf_summary(self)

    # ------------------------------------------------------------------ channel access
    @property
    def frequencies(self) -> np.ndarray:
        """Frequencies, Hz (the same array as :attr:`freqs_hz`)."""
        return self.freqs_hz

    @property
    def G(self) -> np.ndarray:
        """G(j 2 pi f), shape (nf, n_out, n_in), complex (the same array as :attr:`response`)."""
        return self.response

    @property
    def n_outputs(self) -> int:
        """Number of outputs (2: V, T)."""
        return len(self.outputs)

    @property
    def n_inputs(self) -> int:
        """Number of inputs (2: u1, u2)."""
        return len(self.inputs)

    @property
    def channels(self) -> tuple[str, ...]:
        """Channel names ``"input->output"`` in vec(G) order (column-stacked)."""
        return tuple(self._index)

    def channel_index(self, name: str) -> tuple[int, int]:
        """``(output, input)`` indices of channel ``name`` (e.g. ``"u1->T"``) in the response arrays."""
        try:
            return self._index[name]
        except KeyError:
            raise ParameterError(f"unknown channel {name!r}; expected one of "
                                 f"{', '.join(self._index)}") from None

    def channel(self, name: str) -> np.ndarray:
        """Complex response of channel `name` (e.g. ``"u1->T"``), shape (nf,)."""
        o, i = self.channel_index(name)
        return self.response[:, o, i]

    def variance(self, name: str) -> np.ndarray:
        """E|dG|^2 of channel `name`, (output unit / input unit)^2, shape (nf,)."""
        o, i = self.channel_index(name)
        j = i * len(self.outputs) + o
        return np.maximum(self.covariance[:, j, j].real, 0.0)

    def std(self, name: str) -> np.ndarray:
        """Standard deviation sqrt(E|dG|^2) of channel `name`, shape (nf,)."""
        return np.sqrt(self.variance(name))

    def magnitude_db(self, name: str) -> np.ndarray:
        """Magnitude of channel `name`, dB (``20 log10 |G|``)."""
        return 20.0 * np.log10(np.abs(self.channel(name)))

    def phase_deg(self, name: str, unwrap: bool = True) -> np.ndarray:
        """Phase of channel `name`, degrees (unwrapped along frequency by default)."""
        ph = np.angle(self.channel(name))
        return np.degrees(np.unwrap(ph) if unwrap else ph)

    def bounds95(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """95% bounds of channel `name`.

        The estimate is taken as circular complex Gaussian with variance ``var``: the 95% region
        is a circle of radius ``rho = sqrt(chi2_2(0.95) var / 2)`` around G.

        Returns
        -------
        mag_lo_db, mag_hi_db : ndarray
            ``20 log10(|G| -+ rho)`` (``-inf`` where the circle contains the origin).
        phase_halfwidth_deg : ndarray
            ``asin(rho/|G|)`` in degrees, or 180 where ``rho >= |G|``.
        """
        mag = np.abs(self.channel(name))
        rho = np.sqrt(CHI2_2_95 * self.variance(name) / 2.0)
        inside = rho < mag
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(inside, 20.0 * np.log10(np.where(inside, mag - rho, 1.0)), -np.inf)
            half = np.where(inside, np.degrees(np.arcsin(np.where(inside, rho / mag, 0.0))), 180.0)
        return lo, 20.0 * np.log10(mag + rho), half

    # ------------------------------------------------------------------ transforms
    def _replace(self, keep: np.ndarray) -> FrequencyResponse:
        return FrequencyResponse(self.freqs_hz[keep], self.response[keep], self.covariance[keep],
                                 self.coherence[keep], self.condition_number[keep],
                                 self.estimator, self.n_runs, self.transient, self.outputs,
                                 self.inputs, self.output_units, self.input_units)

    def select(self, fmin: float = 0.0, fmax: float = np.inf) -> FrequencyResponse:
        """The part of the response with ``fmin <= f <= fmax`` (Hz)."""
        if not fmin <= fmax:
            raise ParameterError(f"select needs fmin <= fmax, got {fmin!r} > {fmax!r}")
        return self._replace((self.freqs_hz >= fmin) & (self.freqs_hz <= fmax))

    def without(self, bands_hz: Sequence[tuple[float, float]]) -> FrequencyResponse:
        """The response without its lines inside any of ``bands_hz`` ((low, high) Hz, inclusive): the
        lines a mains-hum line corrupts (`tapeid.ident.DataAssessment.excluded_hz`)."""
        keep = np.ones(len(self.freqs_hz), bool)
        for lo, hi in bands_hz:
            keep &= ~((self.freqs_hz >= lo) & (self.freqs_hz <= hi))
        return self if keep.all() else self._replace(keep)

    def to_control(self):
        """The response as a MIMO :class:`control.FrequencyResponseData` (omega in rad/s)."""
        import control  # imported lazily: python-control is slow to import

        return control.FrequencyResponseData(
            np.moveaxis(self.response, 0, -1), 2.0 * np.pi * self.freqs_hz,
            inputs=list(self.inputs), outputs=list(self.outputs))

    # ------------------------------------------------------------------ files
    @classmethod
    def load_npz(cls, path: str | Path) -> FrequencyResponse:
        """Read a ``frf.npz`` (written by `tapeid.artefacts.frf_npz_bytes`)."""
        with np.load(path, allow_pickle=False) as z:
            try:
                return cls(z["freqs_hz"], z["response"], z["covariance"], z["coherence"],
                           z["condition_number"], str(z["estimator"]), int(z["n_runs"]),
                           str(z["transient"]), tuple(z["outputs"].tolist()),
                           tuple(z["inputs"].tolist()), tuple(z["output_units"].tolist()),
                           tuple(z["input_units"].tolist()))
            except KeyError as exc:
                raise DatasetError(f"{path}: not a FrequencyResponse file (missing {exc})") from None

    def plot(self, channels: Sequence[str] | None = None, model: Any = None, ax: Any = None):
        """Bode plot with shaded 95% bands; see :func:`tapeid.plotting.bode`.

        `model` is a dict label -> model, or a single model (labelled "model"). A model is a
        complex array (nf, n_out, n_in) on this grid, a dict channel -> array, a callable
        ``f_hz -> array``, an object with a ``response(f_hz)`` method (a ``LinearModel``) or a
        ``frequency_response(f_hz)`` one (a ``FitResult``), or another FrequencyResponse. Returns a
        matplotlib Figure.
        """
        from tapeid import plotting  # matplotlib is imported only when a figure is asked for

        if model is not None and not isinstance(model, dict):
            model = {"model": model}
        return plotting.bode(self, channels=channels, models=model, ax=ax)

    def plot_coherence(self, ax: Any = None):
        """Multiple coherence of each output; see :func:`tapeid.plotting.coherence_plot`."""
        from tapeid import plotting  # matplotlib only when a figure is asked for

        return plotting.coherence_plot(self, ax=ax)

