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

The transient term of each run is removed by the Local Polynomial Method (`tapeid.ident._lpm`).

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

__all__ = ["ESTIMATORS", "estimate_frf", "estimate_frf_arrays"]

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from tapeid.errors import DatasetError, ParameterError
from tapeid.ident._frf import FrequenciesDroppedWarning, FrequencyResponse
from tapeid.ident._lpm import COND_LIMIT, _batched_kron, _cond, local_regression

ESTIMATORS = ("direct", "instrumented")
TRANSIENTS = ("lpm", "none")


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
