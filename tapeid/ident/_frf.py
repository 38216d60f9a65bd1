"""Nonparametric MIMO frequency-response estimation (the paper's Appendix B, eq. (31)).

The 2x2 plant ``u = [u1, u2] -> y = [V, T]`` is estimated from N noise-injection runs, frequency
by frequency on the DFT lines k = 1..n/2 (f = k fs / n), fully vectorised over frequency.

Estimators
----------
``direct``
    The paper's estimator, eq. (31): ``G = Phi Psi^H (Psi Psi^H)^-1`` with ``Phi = [Y(1)..Y(N)]``
    and ``Psi = [U(1)..U(N)]`` (the paper writes ``Psi^T``; for complex DFTs it is ``Psi^H``).
    Under feedback the output noise reaches u, so this estimate is biased towards ``-1/C``.
``instrumented``
    Uses the injected excitation d (uncorrelated with the noise) as instrument:
    ``G = (Y D^H)(U D^H)^-1 = G_yd G_ud^-1``. Unbiased under feedback (up to the ratio bias of
    order 1/SNR^2).

Transient suppression
---------------------
Each run is a segment of a running experiment, not a period of a periodic one, so the DFT of a
run holds, besides ``G U``, a leakage/transient term that is a smooth function of frequency.
``transient="lpm"`` (default) uses the Local Polynomial Method (Pintelon & Schoukens): around each
line k, over the 2R+1 neighbouring lines ``k+s``, the data are modelled as
``Z(k+s) = (G_k + g_1 s + g_2 s^2) X(k+s) + (t_0 + t_1 s + t_2 s^2) + V(k+s)``. The transient
polynomial is run-specific and the plant polynomial is common to all runs; the runs are combined
in a single least-squares problem per line (the transient terms are eliminated with the projector
onto the orthogonal complement of the polynomial basis). Why LPM rather than a window: a Hann
window only attenuates the leakage (by the window's sidelobes) and smears the lightly damped
tension resonance over neighbouring lines, whereas LPM removes a polynomial transient exactly
(``tests/test_frf.py``: to rounding), keeps the 0.49 Hz resolution of the paper, and gives the
noise covariance from the residuals, with ``N (2R+1-(order+1)) - (order+1) n_in`` degrees of
freedom (74 for 20 runs, R = 3, order 2). On 20 simulated 2 s runs at 5 m/s the plain DFT's
bounds are 5.7 times wider than LPM's (median, u1->T). ``transient="none"`` is the plain DFT (R = 0, no
polynomial); its covariance is then purely the run-to-run scatter, N - n_in degrees of freedom.

Covariance
----------
``covariance[k]`` is ``Cov(vec G)`` (column-stacked: index ``i*n_out + o`` for input i, output o)
from the regression residuals: ``Cov(vec G_zx) = (A^-1)_00 kron C_z`` with A the local normal
matrix and C_z the residual covariance. For the instrumented estimator it is propagated through
``G = G_yd G_ud^-1`` by ``Cov(vec G) = J Cov(vec [G_yd; G_ud]) J^H``,
``J = kron(G_ud^-T, [I, -G])``.

Bad data raise :class:`tapeid.errors.DatasetError`, bad settings
:class:`tapeid.errors.ParameterError`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tapeid.errors import DatasetError, ParameterError
from tapeid.frozen import readonly

ESTIMATORS = ("direct", "instrumented")
TRANSIENTS = ("lpm", "none")
COND_LIMIT = 1e10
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
        ``f_hz -> array``, an object with a ``frequency_response(f_hz)`` method (a
        ``LinearModel``) or another FrequencyResponse. Returns a matplotlib Figure.
        """
        from tapeid import plotting  # matplotlib is imported only when a figure is asked for

        if model is not None and not isinstance(model, dict):
            model = {"model": model}
        return plotting.bode(self, channels=channels, models=model, ax=ax)

    def plot_coherence(self, ax: Any = None):
        """Multiple coherence of each output; see :func:`tapeid.plotting.coherence_plot`."""
        from tapeid import plotting  # matplotlib only when a figure is asked for

        return plotting.coherence_plot(self, ax=ax)


# ------------------------------------------------------------------------------ estimation


def _check_finite(name: str, a: np.ndarray, labels: Sequence[str]) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        r, k, c = np.argwhere(bad)[0]
        raise DatasetError(f"{name} holds a non-finite value {a[r, k, c]!r} (run {r}, sample {k}, "
                           f"channel {labels[c]!r}); remove or repair the sample first")


def _as3d(name: str, a: Any) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 3:
        raise DatasetError(f"{name} must have shape (n_runs, n_samples, n_channels), got "
                           f"{arr.shape}")
    return arr


def _batched_kron(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    k, a1, a2 = a.shape
    _, b1, b2 = b.shape
    return (a[:, :, None, :, None] * b[:, None, :, None, :]).reshape(k, a1 * b1, a2 * b2)


def _cond(m: np.ndarray) -> np.ndarray:
    """Batched 2-norm condition number; closed form for 2x2 (the common case), else SVD."""
    if m.shape[-2:] != (2, 2):
        return np.linalg.cond(m)
    fro2 = np.sum(np.abs(m) ** 2, axis=(-2, -1))
    det = np.abs(m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0])
    # singular values: s^2 = (fro2 +- sqrt(fro2^2 - 4 det^2)) / 2, and s_max s_min = det
    disc = np.sqrt(np.maximum(fro2 ** 2 - 4.0 * det ** 2, 0.0))
    smax2 = 0.5 * (fro2 + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = smax2 / det
    return np.where(det > 0, out, np.inf)


def _inverse_and_condition(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and condition numbers of a stack of Hermitian PSD normal matrices ``a``.

    The condition number is that of the Jacobi-scaled matrix ``S a S`` (S = diag(a)^-1/2, unit
    diagonal), so it does not depend on the units of the regressors; it is measured in the
    Frobenius norm, ``||S a S||_F ||(S a S)^-1||_F``, which bounds the 2-norm one from above
    (and from below times n). Singular matrices (a zero diagonal, or a condition number above
    ``COND_LIMIT``) get ``inf`` and an identity inverse, so no NaN can leak out.
    """
    nq = a.shape[-1]
    diag = a.diagonal(axis1=1, axis2=2).real
    scale_ok = np.all(diag > 1e-300, axis=1) & np.all(np.isfinite(a), axis=(1, 2))
    sc = 1.0 / np.sqrt(np.where(scale_ok[:, None], diag, 1.0))
    a_s = a * sc[:, :, None] * sc[:, None, :]
    a_s = np.where(scale_ok[:, None, None], a_s, np.eye(nq))
    try:
        ainv_s = np.linalg.inv(a_s)
    except np.linalg.LinAlgError:       # an exactly singular matrix somewhere: slow path
        eig = np.linalg.eigvalsh(a_s)
        ok = eig[:, 0] > eig[:, -1] / COND_LIMIT
        a_s = np.where(ok[:, None, None], a_s, np.eye(nq))
        scale_ok = scale_ok & ok
        ainv_s = np.linalg.inv(a_s)
    cond = (np.sqrt(np.sum(np.abs(a_s) ** 2, axis=(1, 2)))
            * np.sqrt(np.sum(np.abs(ainv_s) ** 2, axis=(1, 2))))
    bad = ~scale_ok | ~np.isfinite(cond) | (cond > COND_LIMIT)
    ainv = np.where(bad[:, None, None], np.eye(nq), ainv_s * sc[:, :, None] * sc[:, None, :])
    return ainv, np.where(bad, np.inf, cond)


def local_regression(z: np.ndarray, x: np.ndarray, half_width: int, order: int | None):
    """Regress the DFT lines of z on those of x, combining runs, with optional LPM.

    Parameters
    ----------
    z : ndarray (N, K, nz) complex
        Regressand DFT lines.
    x : ndarray (N, K, nx) complex
        Regressor DFT lines.
    half_width : int
        R; the LPM window is 2R+1 lines.
    order : int or None
        Polynomial order of G and of the transient; None for the plain DFT (no transient term).

    Returns
    -------
    g : (K, nz, nx) estimate of G_zx at each line.
    cov : (K, nz*nx, nz*nx) Cov(vec G_zx) = (A^-1)_00 kron C_z.
    cond_full : (K,) condition number of the normal matrix A (inf where singular).
    a00 : (K, nx, nx) block of A belonging to G at the centre line (conj(X X^H) for R = 0).
    coh : (K, nz) multiple coherence 1 - SS_res/SS_tot of each regressand.
    """
    n_runs, nlines, nz = z.shape
    nx = x.shape[2]
    # columns ordered (channel, run): x channels first, then z
    xz = np.ascontiguousarray(np.concatenate((x, z), axis=2).transpose(1, 2, 0))  # (K, nc, N)
    if order is None:
        # plain DFT: one equation per run and line
        dsel = xz                                                          # (K, nc, N)
        n_poly, n_eq = 1, n_runs
    else:
        w = 2 * half_width + 1
        n_poly = order + 1
        wp = w - n_poly
        n_eq = wp * n_runs
        # Window geometries: every interior line sees the offsets s = -R..R; the first and last
        # R lines use the edge window shifted inwards. ops[g] stacks, for p = 0..P-1, the rows
        # qc^T diag(s^p), where qc is an orthonormal basis of the complement of the transient
        # polynomials: qc^T removes a run's transient t_0 + t_1 s + t_2 s^2 exactly and keeps
        # white noise white, leaving W - P equations per run.
        centre = np.concatenate((np.arange(half_width), [half_width],
                                 np.arange(w - half_width, w)))            # centre pos. in window
        s = (np.arange(w)[None, :] - centre[:, None]) / max(half_width, 1)  # (2R+1, W)
        powers = s[:, :, None] ** np.arange(n_poly)                        # (2R+1, W, P)
        q, _ = np.linalg.qr(powers, mode="complete")
        qc_t = q[:, :, n_poly:].transpose(0, 2, 1)                         # (2R+1, W-P, W)
        ops = (qc_t[:, None, :, :] * powers.transpose(0, 2, 1)[:, :, None, :]).reshape(
            w, n_poly * wp, w)
        # Sliding windows hank[m] = xz[m:m+W], laid out (W, lines, channels x runs) so that the
        # projection of every interior window is one GEMM (no loop over frequency).
        m_int = nlines - w + 1
        dsel = np.empty((nlines, n_poly * nx + nz, wp, n_runs), dtype=complex)
        # The regressors need every power s^p (all rows of ops), the regressand only p = 0
        # (the first wp rows): two products, on the x and the z columns of the data.
        for cols, rows, n_ch, p_max, row0 in ((slice(0, nx), slice(None), nx, n_poly, 0),
                                              (slice(nx, None), slice(0, wp), nz, 1, n_poly * nx)):
            part = np.ascontiguousarray(xz[:, cols]).reshape(nlines, n_ch * n_runs)
            # Sliding windows part[m:m+W] as a strided view of the real/imaginary parts
            # (no copy): the real operator multiplies them in one batched real matmul, one
            # small GEMM per line inside numpy (single-threaded BLAS calls, no Python loop).
            pf = part.view(float)
            st = pf.strides
            hank = np.lib.stride_tricks.as_strided(pf, (m_int, w, pf.shape[1]), (st[0], st[0], st[1]),
                                                   writeable=False)
            mid = np.matmul(ops[half_width, rows], hank).view(complex)   # (m, rows, ch x run)
            head = np.einsum("gqw,wc->gqc", ops[:half_width, rows], part[:w])
            tail = np.einsum("gqw,wc->gqc", ops[half_width + 1:, rows], part[nlines - w:])
            for lines, prod, n_l in ((slice(half_width, nlines - half_width), mid, m_int),
                                     (slice(0, half_width), head, half_width),
                                     (slice(nlines - half_width, nlines), tail, half_width)):
                # (line, p, s, channel, run) -> row p*n_ch + channel, equations (s, run)
                dsel[lines, row0:row0 + p_max * n_ch] = prod.reshape(
                    n_l, p_max, wp, n_ch, n_runs).transpose(0, 1, 3, 2, 4).reshape(
                    n_l, p_max * n_ch, wp, n_runs)
        dsel = dsel.reshape(nlines, n_poly * nx + nz, n_eq)
    nq = n_poly * nx
    dof = n_eq - nq
    # one Gram matrix per line gives the normal equations, the cross terms and the output power
    gram = dsel.conj() @ dsel.transpose(0, 2, 1)                           # (K, nq+nz, nq+nz)
    a, b, zz = gram[:, :nq, :nq], gram[:, :nq, nq:], gram[:, nq:, nq:]
    ainv, cond_full = _inverse_and_condition(a)
    bad = ~np.isfinite(cond_full) | (cond_full > COND_LIMIT)
    theta = ainv @ b                                                       # (K, nq, nz)
    # residual Gram E^H E = Z^H Z - b^H A^-1 b (Schur complement of the least-squares fit)
    ee = zz - b.conj().transpose(0, 2, 1) @ theta
    ee = 0.5 * (ee + ee.conj().transpose(0, 2, 1))
    ss_tot = zz.diagonal(axis1=1, axis2=2).real
    ss_res = np.maximum(ee.diagonal(axis1=1, axis2=2).real, 0.0)
    cz = ee.conj() / dof                      # C_z[z, z'] = E[e_z conj(e_z')]
    g = theta[:, :nx, :].transpose(0, 2, 1)                                # (K, nz, nx)
    cov = _batched_kron(ainv[:, :nx, :nx], cz)
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.clip(1.0 - ss_res / ss_tot, 0.0, 1.0)
    coh = np.where(np.isfinite(coh), coh, 0.0)
    cond_full = np.where(bad, np.inf, cond_full)
    return g, cov, cond_full, a[:, :nx, :nx], coh


def estimate_frf_arrays(u: Any, y: Any, d: Any = None, fs: float = 500.0,
                        estimator: str = "instrumented", transient: str = "lpm", *,
                        half_width: int = 3, order: int = 2,
                        outputs: Sequence[str] = ("V", "T"), inputs: Sequence[str] = ("u1", "u2"),
                        output_units: Sequence[str] = ("m/s", "N"),
                        input_units: Sequence[str] = ("V", "V")) -> FrequencyResponse:
    """Estimate the MIMO frequency response from N equally long runs.

    Parameters
    ----------
    u : array_like, shape (N, n, n_in)
        Plant inputs (V) of each run.
    y : array_like, shape (N, n, n_out)
        Plant outputs of each run (V in m/s, T in N).
    d : array_like, shape (N, n, n_in), optional
        Injected excitation (V); required by ``estimator="instrumented"``.
    fs : float
        Sample rate, Hz.
    estimator : {"instrumented", "direct"}
        See the module docstring.
    transient : {"lpm", "none"}
        Local Polynomial Method or plain DFT.
    half_width : int, default 3
        LPM half-width R (window of 2R+1 DFT lines).
    order : int, default 2
        LPM polynomial order of G and of the transient.
    outputs, inputs, output_units, input_units : sequence of str
        Names and units (defaults: the tape transport's V, T and u1, u2).

    Returns
    -------
    FrequencyResponse
        On the DFT lines k = 1..n/2 (f = k fs/n) except the ones dropped because the input
        matrix is singular there (cond > 1e10), which are announced with a
        :class:`FrequenciesDroppedWarning`.

    Raises
    ------
    ParameterError
        Unknown estimator/transient, bad fs, half_width or order.
    DatasetError
        Bad data: shapes, non-finite samples, fewer runs than inputs, an input or excitation
        that is never excited, missing or all-zero d for the instrumented estimator.
    """
    if estimator not in ESTIMATORS:
        raise ParameterError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    if transient not in TRANSIENTS:
        raise ParameterError(f"transient must be one of {TRANSIENTS}, got {transient!r}")
    if not (isinstance(fs, (int, float, np.floating)) and math.isfinite(fs) and fs > 0):
        raise ParameterError(f"fs must be a positive sample rate in Hz, got {fs!r}")
    u, y = _as3d("u", u), _as3d("y", y)
    n_runs, n, n_in = u.shape
    inputs, outputs = tuple(inputs), tuple(outputs)
    if y.shape[:2] != (n_runs, n):
        raise DatasetError(f"y has shape {y.shape} but u has {u.shape}: need the same runs and "
                           f"samples")
    if len(inputs) != n_in or len(outputs) != y.shape[2]:
        raise ParameterError(f"{n_in} inputs and {y.shape[2]} outputs in the data but names "
                             f"{inputs} and {outputs}")
    _check_finite("u", u, inputs)
    _check_finite("y", y, outputs)
    if n_runs < n_in:
        raise DatasetError(f"{n_runs} run(s) for {n_in} inputs: at least {n_in} runs are needed "
                           f"to separate the inputs (Appendix B)")
    for i, name in enumerate(inputs):
        if np.ptp(u[:, :, i]) == 0.0:
            raise DatasetError(f"input {name!r} is never excited (constant {u[0, 0, i]!r} in every "
                               f"run); inject noise into it")
    if estimator == "instrumented":
        if d is None:
            raise DatasetError("estimator='instrumented' needs the injected excitation d; pass d "
                               "or use estimator=\"direct\"")
        d = _as3d("d", d)
        if d.shape != u.shape:
            raise DatasetError(f"d has shape {d.shape}, expected the shape of u {u.shape}")
        _check_finite("d", d, [f"d{i + 1}" for i in range(n_in)])
        if not np.any(d):
            raise DatasetError("the excitation d is zero in every run and channel, so it cannot "
                               "serve as instrument; use estimator=\"direct\" (biased under "
                               "feedback) or log the injected noise")
        for i, name in enumerate(inputs):
            if np.ptp(d[:, :, i]) == 0.0:
                raise DatasetError(f"excitation d{i + 1} (of input {name!r}) is never excited "
                                   f"(constant in every run); the instrumented estimator needs "
                                   f"noise injected into every input")
    nlines = n // 2
    if transient == "lpm":
        if not isinstance(half_width, (int, np.integer)) or half_width < 1:
            raise ParameterError(f"half_width must be a positive integer, got {half_width!r}")
        if not isinstance(order, (int, np.integer)) or order < 0:
            raise ParameterError(f"order must be a non-negative integer, got {order!r}")
        nx = n_in
        dof = n_runs * (2 * half_width + 1 - (order + 1)) - (order + 1) * nx
        if 2 * half_width + 1 > nlines or dof < 1:
            raise ParameterError(f"LPM with half_width={half_width}, order={order} leaves {dof} "
                                 f"degrees of freedom on {nlines} lines for {n_runs} runs; "
                                 f"increase half_width or the number of runs")
        reg_order: int | None = int(order)
    else:
        if n_runs <= n_in:
            raise DatasetError(f"transient='none' needs more than {n_in} runs to estimate the "
                               f"covariance, got {n_runs}; use transient='lpm'")
        reg_order = None
    freqs = np.arange(1, nlines + 1) * fs / n
    # DFT lines k = 1..n/2 (DC is the operating point, not a small-signal response)
    uf = np.fft.rfft(u, axis=1)[:, 1:nlines + 1]
    yf = np.fft.rfft(y, axis=1)[:, 1:nlines + 1]
    n_out = yf.shape[2]
    if estimator == "direct":
        # eq. (31): G = Phi Psi^H (Psi Psi^H)^-1, as a (local-polynomial) least-squares fit
        g, cov, cond_full, a00, coh = local_regression(yf, uf, half_width, reg_order)
        cond = _cond(a00)
    else:
        df = np.fft.rfft(d, axis=1)[:, 1:nlines + 1]
        zf = np.concatenate((yf, uf), axis=2)                    # joint [y; u] against d
        gzd, covzd, cond_full, a00, coh_z = local_regression(zf, df, half_width, reg_order)
        gyd, gud = gzd[:, :n_out], gzd[:, n_out:]
        # U D^H in the local sense = G_ud (D D^H); D D^H = conj(A_00)
        cond = _cond(gud @ a00.conj())
        cond_ud = _cond(gud)
        bad_ud = ~np.isfinite(cond_ud) | (cond_ud > COND_LIMIT)
        gud_inv = np.linalg.inv(np.where(bad_ud[:, None, None], np.eye(n_in), gud))
        g = gyd @ gud_inv                                         # G = G_yd G_ud^-1
        # Cov(vec G) = J Cov(vec[G_yd; G_ud]) J^H, J = kron(G_ud^-T, [I, -G])
        jac = _batched_kron(gud_inv.transpose(0, 2, 1),
                            np.concatenate((np.broadcast_to(np.eye(n_out), g.shape[:1] +
                                                            (n_out, n_out)), -g), axis=2))
        cov = jac @ covzd @ jac.conj().transpose(0, 2, 1)
        coh = coh_z[:, :n_out]
        cond = np.where(bad_ud, np.inf, cond)
    cov = 0.5 * (cov + cov.conj().transpose(0, 2, 1))             # exact Hermitian symmetry
    keep = (np.isfinite(cond_full) & (cond_full <= COND_LIMIT) & np.isfinite(cond)
            & (cond <= COND_LIMIT) & np.all(np.isfinite(g), axis=(1, 2))
            & np.all(np.isfinite(cov), axis=(1, 2)))
    if not keep.any():
        raise DatasetError("the input matrix is singular (cond > 1e10) at every frequency: the "
                           "inputs are not independently excited")
    if not keep.all():
        left = ", ".join(f"{f:.4g}" for f in freqs[~keep])
        warnings.warn(f"{np.count_nonzero(~keep)} frequencies left out because the input matrix "
                      f"is singular there (condition number > {COND_LIMIT:g}): {left} Hz",
                      FrequenciesDroppedWarning, stacklevel=2)
    return FrequencyResponse(freqs[keep], g[keep], cov[keep], coh[keep], cond[keep], estimator,
                             n_runs, transient, outputs, inputs, tuple(output_units),
                             tuple(input_units))


def run_arrays(dataset: Any, estimator: str = "instrumented", thickness: float | None = None):
    """``(u, y, d)`` of a dataset's ``noise_injection`` runs, stacked (runs, samples, channels):
    the inputs, the outputs ``[V, T]`` (V from eq. (10) with each run's reel radii) and, for the
    instrumented estimator, the injected signal (None otherwise)."""
    runs = dataset.runs_of_kind("noise_injection")
    if not runs:
        raise DatasetError(f"{dataset.path}: no noise_injection runs to estimate a frequency "
                           f"response from (kinds present: "
                           f"{', '.join(sorted({r.kind for r in dataset.runs}))})")
    if thickness is None:
        thickness = float(dataset.plant.thickness)
    u = np.stack([r.u for r in runs])
    y = np.stack([np.column_stack((r.tape_speed(thickness), r.signals["T"])) for r in runs])
    d = np.stack([r.d for r in runs]) if estimator == "instrumented" else None
    return u, y, d


def estimate_frf(dataset: Any, estimator: str = "instrumented", transient: str = "lpm",
                 thickness: float | None = None, **kwargs: Any) -> FrequencyResponse:
    """Estimate the plant ``[u1, u2] -> [V, T]`` from a dataset's ``noise_injection`` runs.

    Only the measured signals and ``dataset.plant.thickness`` are read; the ``truth`` table is
    never looked at.

    Parameters
    ----------
    dataset : tapeid.data.Dataset
        A loaded dataset with at least two ``noise_injection`` runs of equal length.
    estimator, transient : str
        See :func:`estimate_frf_arrays`.
    thickness : float, optional
        Tape thickness, m, for the radius integration of :meth:`Run.tape_speed`; default
        ``dataset.plant.thickness`` (the [plant] table, else Table II).
    **kwargs
        Passed on to :func:`estimate_frf_arrays` (``half_width``, ``order``).

    Returns
    -------
    FrequencyResponse
        The 2x2 response on the DFT lines of the runs up to Nyquist, with its covariance,
        coherence and condition number.

    Raises
    ------
    DatasetError
        No ``noise_injection`` runs, fewer runs than inputs, an input or (instrumented) an
        injection that is never excited, or runs without ``d1``/``d2``.
    ParameterError
        An unknown estimator or transient method, or LPM settings that leave no degrees of freedom.

    Examples
    --------
    >>> import numpy as np
    >>> from tapeid.data import load_dataset
    >>> from tapeid.ident import estimate_frf
    >>> frf = estimate_frf(load_dataset("datasets/nominal-noise"))
    >>> frf.channels, frf.estimator, frf.n_runs, len(frf.freqs_hz)
    (('u1->V', 'u1->T', 'u2->V', 'u2->T'), 'instrumented', 20, 512)

    The tension resonance of the bare model (Table II: 46 Hz at 13 mm / 19 mm) on the lines of
    1024-sample runs at 500 Hz:

    >>> band = frf.select(20.0, 80.0)
    >>> round(float(band.freqs_hz[np.argmax(band.magnitude_db("u2->T"))]), 1)
    45.4
    """
    u, y, d = run_arrays(dataset, estimator, thickness)
    return estimate_frf_arrays(u, y, d, dataset.sample_rate_hz, estimator, transient, **kwargs)


# ------------------------------------------------------------------------------ periodic data


@dataclass(frozen=True, eq=False)
class PeriodicAnalysis:
    """What `analyze_periodic` found in periodic (multisine) runs.

    Attributes
    ----------
    frf : FrequencyResponse
        The best linear approximation on the excited lines, ``transient="periodic"``; its
        covariance is the noise covariance from the scatter between periods (no window, no
        leakage: whole periods of a periodic excitation).
    transient_periods : tuple of int
        Leading periods of each run dropped as transient (`detect_transient`).
    periods_used : tuple of int
        Periods averaged in each run.
    detection_freqs_hz : ndarray (nd,)
        The non-excited lines (DC and Nyquist left out) inside the excited band.
    output_power : ndarray (nd, n_out)
        ``|Y_bar|^2`` at the detection lines, averaged over the runs: noise of the mean plus the
        nonlinear distortion the excitation makes there.
    noise_power : ndarray (nd, n_out)
        The noise part: the between-period variance of Y divided by the periods averaged.
    """

    frf: FrequencyResponse
    transient_periods: tuple[int, ...]
    periods_used: tuple[int, ...]
    detection_freqs_hz: np.ndarray
    output_power: np.ndarray
    noise_power: np.ndarray
    outputs: tuple[str, ...] = ("V", "T")
    #: Cov(vec G) of the noise alone (the periods' scatter); ``frf.covariance`` is the total (noise
    #: plus stochastic distortion, from the scatter over realisations) when there are two or more.
    noise_covariance: np.ndarray | None = None
    realisations: int = 1

    def distortion_variance(self, name: str) -> np.ndarray:
        """The stochastic nonlinear distortion's part of the variance of channel ``name`` of the BLA:
        total minus noise, at least 0 (zero with a single realisation)."""
        o, i = self.frf.channel_index(name)
        j = i * len(self.frf.outputs) + o
        return np.maximum(self.frf.covariance[:, j, j].real - self.noise_covariance[:, j, j].real, 0.0)

    def noise_variance(self, name: str) -> np.ndarray:
        """The noise part of the variance of channel ``name`` of the BLA."""
        o, i = self.frf.channel_index(name)
        j = i * len(self.frf.outputs) + o
        return np.maximum(self.noise_covariance[:, j, j].real, 0.0)

    @property
    def distortion_power(self) -> np.ndarray:
        """Nonlinear distortion ``max(|Y_bar|^2 - noise, 0)`` at the detection lines."""
        return np.maximum(self.output_power - self.noise_power, 0.0)

    def levels(self) -> dict[str, dict[str, float]]:
        """Per output: mean noise and distortion power at the detection lines, and their ratio
        ``|Y_bar|^2 / noise`` (about 1 for a linear plant; well above 1 with distortion)."""
        out = {}
        for o, name in enumerate(self.outputs):
            noise = float(np.mean(self.noise_power[:, o]))
            total = float(np.mean(self.output_power[:, o]))
            out[name] = {"noise": noise, "distortion": max(total - noise, 0.0), "ratio": total / noise if noise > 0 else math.inf}
        return out


def detect_transient(z: np.ndarray, threshold: float = 1.5) -> int:
    """Leading periods of one run that are not yet periodic.

    ``z``: DFT lines of every period, shape (P, K, nc). The reference is the mean of the last
    half of the periods and the noise power per channel their scatter (summed over the lines);
    period p is transient while ``sum_k |Z_p - Z_ref|^2 / var`` of any channel exceeds ``threshold`` times the value a
    steady period has, ``1 + 1/m`` (m periods in the reference). At most P - 2 are dropped.
    """
    n_p = z.shape[0]
    if n_p < 4:
        return 0
    ref = z[n_p // 2:]
    m = len(ref)
    mean = ref.mean(axis=0)
    var = np.sum(np.abs(ref - mean) ** 2, axis=(0, 1)) / (m - 1)         # per channel, summed over lines
    ok = var > 1e-300
    drop = 0
    for p in range(n_p // 2):
        e = float(np.max(np.sum(np.abs(z[p] - mean) ** 2, axis=0)[ok] / var[ok]))
        if e > threshold * (1 + 1 / m):
            drop = p + 1
        else:
            break
    return min(drop, n_p - 2)


def analyze_periodic(u: Any, y: Any, d: Any, period: int, fs: float = 500.0, *,
                     transient: int | str = "auto", lines: Sequence[int] | None = None,
                     blocks: Sequence[int] | None = None, realisations: Sequence[int] | None = None,
                     detrend: bool = True, outputs: Sequence[str] = ("V", "T"), inputs: Sequence[str] = ("u1", "u2"),
                     output_units: Sequence[str] = ("m/s", "N"),
                     input_units: Sequence[str] = ("V", "V")) -> PeriodicAnalysis:
    """FRF, noise and nonlinear distortion of periodic runs (Pintelon & Schoukens, ch. 2-4).

    Parameters
    ----------
    u, y, d : array_like, shape (R, n, n_in / n_out / n_in)
        Plant inputs, outputs and the injected periodic excitation of R runs.
    blocks : sequence of int, optional
        The excitation block of each run (default: every run its own block). The periods of the
        runs of a block are pooled; the blocks' excitations must make the input matrix
        ``[D_1 .. D_B]`` invertible at each excited line (B >= n_in), e.g. the Hadamard blocks
        of `tapeid.ident._excitation`.
    period : int
        Samples per period; it must divide every run.
    fs : float
        Sample rate [Hz].
    transient : "auto" or int
        Leading periods dropped per run: detected (`detect_transient`) or given.
    realisations : sequence of int, optional
        The realisation (a set of random phases) of each run (default: one). With two or more,
        G is the mean of the realisations' estimates (the best linear approximation), and its
        covariance their scatter: noise plus the stochastic nonlinear distortion, whose part is
        the total minus the noise covariance of the periods (`PeriodicAnalysis.distortion_variance`).
    detrend : bool
        Remove from each run's u and y the straight line whose slope is that of the per-period
        means (a run with two or more periods): a slow drift across the run (the reel radii wind
        on during a run, so the speeds ramp) would otherwise leak into every line and read as
        distortion, and being the same in every run, not as noise. Only the DC line of each
        period sets the slope, so the excited lines are not biased.
    lines : sequence of int, optional
        Excited DFT lines of a period; default where d has power.

    The periods of a block are averaged after each run's transient: ``Z_bar = mean_p Z_p`` for
    ``Z = [Y; U]``; its covariance is the sample covariance of the periods over their number.
    The instrumented estimate ``G = G_yd G_ud^-1`` with ``G_zd = Z_bar D^-1`` over the runs has
    ``Cov(vec G_zd) = (M^T kron I) blkdiag(C_b) (M^T kron I)^H`` (M = D^H (D D^H)^-1) and is
    propagated to G as in `estimate_frf_arrays`.
    """
    if not (isinstance(fs, (int, float, np.floating)) and math.isfinite(fs) and fs > 0):
        raise ParameterError(f"fs must be a positive sample rate in Hz, got {fs!r}")
    u, y, d = _as3d("u", u), _as3d("y", y), _as3d("d", d)
    n_runs, n, n_in = u.shape
    if y.shape[:2] != (n_runs, n) or d.shape != u.shape:
        raise DatasetError(f"u {u.shape}, y {y.shape} and d {d.shape} must hold the same runs and samples")
    inputs, outputs = tuple(inputs), tuple(outputs)
    if len(inputs) != n_in or len(outputs) != y.shape[2]:
        raise ParameterError(f"{n_in} inputs and {y.shape[2]} outputs in the data but names {inputs} and {outputs}")
    _check_finite("u", u, inputs)
    _check_finite("y", y, outputs)
    _check_finite("d", d, [f"d{i + 1}" for i in range(n_in)])
    if isinstance(period, bool) or not isinstance(period, (int, np.integer)) or period < 4:
        raise ParameterError(f"period = {period!r} samples; expected an integer >= 4")
    if n % period:
        raise DatasetError(f"the period of {period} samples does not divide the runs of {n} samples "
                           f"({n / period:.4g} periods); log whole periods")
    n_p = n // period
    blocks = list(range(n_runs)) if blocks is None else [int(b) for b in blocks]
    if len(blocks) != n_runs:
        raise ParameterError(f"{len(blocks)} block labels for {n_runs} runs")
    names = sorted(set(blocks))
    n_blocks = len(names)
    if n_blocks < n_in:
        raise DatasetError(f"{n_blocks} excitation block(s) for {n_in} inputs: at least {n_in} (e.g. the Hadamard "
                           f"blocks of tapeid excite) are needed to separate the inputs")
    n_out = y.shape[2]
    nz = n_out + n_in
    z = np.concatenate((y, u), axis=2).reshape(n_runs, n_p, period, nz)
    if detrend and n_p >= 2:
        means = z.mean(axis=2)                                    # (R, P, nz)
        pc = np.arange(n_p) - (n_p - 1) / 2
        slope = np.einsum("p,rpc->rc", pc, means) / np.sum(pc ** 2) / period   # per sample
        ramp = (np.arange(n) - (n - 1) / 2).reshape(n_p, period)
        z = z - slope[:, None, None, :] * ramp[None, :, :, None]
    zf = np.fft.rfft(z, axis=2)                                   # (B, P, K, nz)
    dfr = np.fft.rfft(d.reshape(n_runs, n_p, period, n_in), axis=2).mean(axis=1)  # (R, K, n_in)
    k_max = (period - 1) // 2                                     # lines below Nyquist
    if lines is None:
        power = np.sum(np.abs(dfr) ** 2, axis=(0, 2))
        power[0] = 0.0
        power[k_max + 1:] = 0.0
        lines = np.flatnonzero(power > 1e-12 * max(float(power.max()), 1e-300))
    lines = np.asarray(sorted(set(int(k) for k in lines)), dtype=int)
    if len(lines) == 0:
        raise DatasetError("the excitation d has no power at any line of the period: not a multisine run")
    if lines[0] < 1 or lines[-1] > k_max:
        raise ParameterError(f"excited lines must lie in 1..{k_max} for a period of {period} samples")
    drops = []
    for b in range(n_runs):
        if transient == "auto":
            drops.append(detect_transient(zf[b, :, 1:k_max + 1]))
        elif isinstance(transient, (int, np.integer)) and not isinstance(transient, bool) and 0 <= transient <= n_p - 2:
            drops.append(int(transient))
        else:
            raise ParameterError(f"transient = {transient!r}; expected 'auto' or an integer in [0, {n_p - 2}] "
                                 f"(periods dropped per run of {n_p})")
    used = [n_p - k0 for k0 in drops]
    def one(runs: list[int], where: str = ""):
        """G, Cov_noise(vec G), the block means and their covariances, cond, of the runs of one realisation."""
        df_ = np.stack([dfr[[r for r in runs if blocks[r] == b]].mean(axis=0) for b in names])
        zbar = np.empty((n_blocks, zf.shape[2], nz), complex)
        cz = np.empty((n_blocks, zf.shape[2], nz, nz), complex)
        for b, name in enumerate(names):
            mine = [r for r in runs if blocks[r] == name]
            zp = np.concatenate([zf[r, drops[r]:] for r in mine])
            pos = np.concatenate([np.arange(drops[r], n_p) for r in mine])
            m = zp.shape[0]
            if m < 2:
                raise DatasetError(f"excitation block {name}{where} has {m} steady period(s) after the transient; at least 2 "
                                   f"are needed for the noise estimate")
            zbar[b] = zp.mean(axis=0)
            # The noise from the scatter about the mean of the periods at the same place in their run
            # (runs restarted at the operating point repeat any slow drift of the plant, e.g. the reel
            # radii: that is part of the response, not noise); m - (number of places) degrees of
            # freedom. One run per block: the scatter about the block's mean, m - 1.
            groups = np.unique(pos)
            dof = m - len(groups)
            if dof >= 1:
                e = zp.copy()
                for g_ in groups:
                    e[pos == g_] -= zp[pos == g_].mean(axis=0)
            else:
                e, dof = zp - zbar[b], m - 1
            # Cov of the mean: E[e conj(e')] / m
            cz[b] = np.einsum("pki,pkj->kij", e, e.conj()) / dof / m
        ze, dm = zbar[:, lines].transpose(1, 2, 0), df_[:, lines].transpose(1, 2, 0)   # (K, nz, B), (K, n_in, B)
        dd = dm @ dm.conj().transpose(0, 2, 1)
        dd_inv, cond_full = _inverse_and_condition(dd)
        mm = dm.conj().transpose(0, 2, 1) @ dd_inv                    # (K, B, n_in)
        gzd = ze @ mm
        nk = len(lines)
        blk = np.zeros((nk, n_blocks * nz, n_blocks * nz), complex)
        for b in range(n_blocks):
            blk[:, b * nz:(b + 1) * nz, b * nz:(b + 1) * nz] = cz[b, lines]
        t = _batched_kron(mm.transpose(0, 2, 1), np.broadcast_to(np.eye(nz), (nk, nz, nz)))
        covzd = t @ blk @ t.conj().transpose(0, 2, 1)
        gyd, gud = gzd[:, :n_out], gzd[:, n_out:]
        cond_ud = _cond(gud)
        bad_ud = ~np.isfinite(cond_ud) | (cond_ud > COND_LIMIT)
        gud_inv = np.linalg.inv(np.where(bad_ud[:, None, None], np.eye(n_in), gud))
        g = gyd @ gud_inv
        jac = _batched_kron(gud_inv.transpose(0, 2, 1),
                            np.concatenate((np.broadcast_to(np.eye(n_out), (nk, n_out, n_out)), -g), axis=2))
        cov = jac @ covzd @ jac.conj().transpose(0, 2, 1)
        cov = 0.5 * (cov + cov.conj().transpose(0, 2, 1))
        cond = np.where(bad_ud | ~np.isfinite(cond_full), np.inf, _cond(gud @ dm))
        return g, cov, zbar, cz, cond

    reals = [0] * n_runs if realisations is None else [int(m) for m in realisations]
    if len(reals) != n_runs:
        raise ParameterError(f"{len(reals)} realisation labels for {n_runs} runs")
    groups_m = sorted(set(reals))
    for m in groups_m:
        missing = [b for b in names if not any(reals[r] == m and blocks[r] == b for r in range(n_runs))]
        if missing:
            raise DatasetError(f"realisation {m} has no run of excitation block(s) {missing}; every realisation "
                               f"needs a run of each block")
    parts = [one([r for r in range(n_runs) if reals[r] == m], f" of realisation {m}" if len(groups_m) > 1 else "")
             for m in groups_m]
    n_m = len(parts)
    gs = np.stack([pt[0] for pt in parts])                       # (M, K, n_out, n_in)
    g = gs.mean(axis=0)
    noise_cov = np.mean([pt[1] for pt in parts], axis=0) / n_m   # Cov of the mean over the realisations
    if n_m >= 2:
        # Robust method (Pintelon & Schoukens): the scatter of G over the realisations (independent
        # random phases) holds the noise and the stochastic nonlinear distortion; the periods' the noise.
        dev = (gs - g).transpose(0, 1, 3, 2).reshape(n_m, len(lines), -1)   # vec: column-stacked
        cov = np.einsum("mki,mkj->kij", dev, dev.conj()) / (n_m - 1) / n_m
    else:
        cov = noise_cov
    cov = 0.5 * (cov + cov.conj().transpose(0, 2, 1))
    zbar = np.concatenate([pt[2] for pt in parts])
    cz = np.concatenate([pt[3] for pt in parts])
    cond = np.max([pt[4] for pt in parts], axis=0)
    ypow = np.mean(np.abs(zbar[:, lines, :n_out]) ** 2, axis=0)
    ynoise = np.mean(np.real(np.diagonal(cz[:, lines, :n_out, :n_out], axis1=2, axis2=3)), axis=0)
    coh = ypow / (ypow + ynoise)
    keep = np.isfinite(cond) & (cond <= COND_LIMIT) & np.all(np.isfinite(cov), axis=(1, 2))
    if not keep.any():
        raise DatasetError("the periodic input matrix is singular at every excited line: the runs' "
                           "excitations do not separate the inputs (use tapeid excite's Hadamard blocks)")
    freqs = lines * fs / period
    frf = FrequencyResponse(freqs[keep], g[keep], cov[keep], coh[keep], cond[keep], "instrumented", n_runs,
                            "periodic", outputs, inputs, tuple(output_units), tuple(input_units))
    nc = noise_cov[keep]
    nc.setflags(write=False)
    det = np.setdiff1d(np.arange(lines[0], lines[-1] + 1), lines)
    opow = np.mean(np.abs(zbar[:, det, :n_out]) ** 2, axis=0)
    npow = np.mean(np.real(np.diagonal(cz[:, det, :n_out, :n_out], axis1=2, axis2=3)), axis=0)
    det_f = det * fs / period
    for a in (det_f, opow, npow):
        a.setflags(write=False)
    return PeriodicAnalysis(frf, tuple(drops), tuple(used), det_f, opow, npow, outputs, nc, n_m)


def estimate_frf_periodic(u: Any, y: Any, d: Any, period: int, fs: float = 500.0, **kwargs: Any) -> FrequencyResponse:
    """The FRF of periodic runs (`analyze_periodic(...).frf`), for the fitting engine."""
    return analyze_periodic(u, y, d, period, fs, **kwargs).frf


def multisine_arrays(dataset: Any, thickness: float | None = None):
    """``(u, y, d, period, blocks, realisations)`` of a dataset's multisine runs (its ``[multisine]`` table)."""
    table = getattr(dataset, "multisine", None)
    if not table:
        raise DatasetError(f"{dataset.path}: no [multisine] table: not a multisine dataset (tapeid lab run "
                           f"--experiment multisine, or a rig log into tapeid excite's dataset.toml)")
    runs = [r for r in dataset.runs if r.multisine_block is not None]
    if not runs:
        raise DatasetError(f"{dataset.path}: no run carries 'multisine_block'")
    if thickness is None:
        thickness = float(dataset.plant.thickness)
    n = min(r.n_samples for r in runs)
    period = int(table["period_samples"])
    n -= n % period
    u = np.stack([r.u[:n] for r in runs])
    y = np.stack([np.column_stack((r.tape_speed(thickness), r.signals["T"]))[:n] for r in runs])
    d = np.stack([r.d[:n] for r in runs])
    return u, y, d, period, [r.multisine_block for r in runs], [r.multisine_realisation or 0 for r in runs]


def analyze_multisine(dataset: Any, thickness: float | None = None, **kwargs: Any) -> PeriodicAnalysis:
    """`analyze_periodic` of a multisine dataset (``[multisine]`` table, runs with ``multisine_block``)."""
    u, y, d, period, blocks, reals = multisine_arrays(dataset, thickness)
    lines = dataset.multisine.get("lines")
    return analyze_periodic(u, y, d, period, dataset.sample_rate_hz, lines=lines, blocks=blocks, realisations=reals,
                            **kwargs)
