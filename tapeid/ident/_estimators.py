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

Runs of unequal lengths
-----------------------
A run split at a gap of its clock gives segments shorter than the whole runs ("Clocks" of the
dataset format). They are not cut to one length: the estimate is made on the DFT lines of the
longest run, and each run enters each line with its own DFT lines in the band of the LPM window
there (at least ``order + 2``), its own transient polynomial removed, its lines scaled by
``1/sqrt(n_r)`` so that every equation carries the same noise variance
(`tapeid.ident._lpm.local_regression_runs`). A shorter run thus counts less (fewer equations per
line), and the covariance is that of the least-squares fit of all the equations, as for equal runs.
Runs of one length take the stacked path of before, unchanged to the bit.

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
from tapeid.ident._lpm import (
    COND_LIMIT,
    _batched_kron,
    _cond,
    leave_one_out_grams,
    local_equations,
    local_regression,
    local_regression_runs,
    solve_gram,
    window_lines,
)

ESTIMATORS = ("direct", "instrumented")
TRANSIENTS = ("lpm", "none")


def _check_finite(name: str, runs: Sequence[np.ndarray], labels: Sequence[str]) -> None:
    for r, a in enumerate(runs):
        bad = ~np.isfinite(a)
        if bad.any():
            k, c = np.argwhere(bad)[0]
            raise DatasetError(f"{name} holds a non-finite value {a[k, c]!r} (run {r}, sample {k}, "
                               f"channel {labels[c]!r}); remove or repair the sample first")


def _as3d(name: str, a: Any) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 3:
        raise DatasetError(f"{name} must have shape (n_runs, n_samples, n_channels), got "
                           f"{arr.shape}")
    return arr


def _as_runs(name: str, a: Any) -> list[np.ndarray]:
    """The runs of ``a``: an array (n_runs, n_samples, n_channels), or a sequence of arrays
    (n_samples_r, n_channels), one a run, whose lengths may differ (segments of split runs)."""
    if isinstance(a, np.ndarray) and a.dtype != object:
        return list(_as3d(name, a))
    try:
        runs = [np.asarray(r, dtype=float) for r in a]
    except (TypeError, ValueError):
        raise DatasetError(f"{name} must be an array (n_runs, n_samples, n_channels) or a sequence "
                           f"of arrays (n_samples, n_channels), one a run") from None
    if not runs:
        raise DatasetError(f"{name} holds no run")
    for r, arr in enumerate(runs):
        if arr.ndim != 2 or arr.shape[1] != runs[0].shape[1]:
            raise DatasetError(f"{name}: run {r} has shape {arr.shape}; expected (n_samples, "
                               f"{runs[0].shape[1] if runs[0].ndim == 2 else 'n_channels'})")
    return runs


def _shape(runs: list[np.ndarray]) -> Any:
    """The shape of runs for a message: (runs, samples, channels), or each run's when they differ."""
    shapes = [r.shape for r in runs]
    return (len(runs), *shapes[0]) if len(set(shapes)) == 1 else shapes


def grid_length(lengths: Sequence[int]) -> int:
    """The run length whose DFT lines an estimate from runs of ``lengths`` samples is made on: the
    longest, the finest resolution (the whole runs of a dataset whose other runs are segments of
    runs split at their clock's gaps; `tapeid.data`'s ``equal_lengths`` cuts no segment below it)."""
    return int(max(lengths))


def estimate_frf_arrays(u: Any, y: Any, d: Any = None, fs: float = 500.0,
                        estimator: str = "instrumented", transient: str = "lpm", *,
                        half_width: int = 3, order: int = 2,
                        outputs: Sequence[str] = ("V", "T"), inputs: Sequence[str] = ("u1", "u2"),
                        output_units: Sequence[str] = ("m/s", "N"),
                        input_units: Sequence[str] = ("V", "V")) -> FrequencyResponse:
    """Estimate the MIMO frequency response from N runs.

    Parameters
    ----------
    u : array_like, shape (N, n, n_in), or a sequence of N arrays (n_r, n_in)
        Plant inputs (V) of each run. Runs of unequal lengths (the segments of runs split at the
        gaps of their clock) are given as a sequence; see Returns for the lines they are
        estimated on.
    y : array_like, shape (N, n, n_out), or a sequence of N arrays (n_r, n_out)
        Plant outputs of each run (V in m/s, T in N).
    d : array_like, shape (N, n, n_in), or a sequence of N arrays (n_r, n_in), optional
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
        :class:`FrequenciesDroppedWarning`. For runs of unequal lengths n is the longest
        run's length, and every run enters each line with the
        lines of its own DFT in the band of the LPM window there, at least ``order + 2``
        (`tapeid.ident._lpm.local_regression_runs`): a shorter run counts less.

    Raises
    ------
    ParameterError
        Unknown estimator/transient, bad fs, half_width or order.
    DatasetError
        Bad data: shapes, non-finite samples, fewer runs than inputs, an input or excitation
        that is never excited, missing or all-zero d for the instrumented estimator, a run too
        short for the LPM window.
    """
    if estimator not in ESTIMATORS:
        raise ParameterError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    if transient not in TRANSIENTS:
        raise ParameterError(f"transient must be one of {TRANSIENTS}, got {transient!r}")
    if not (isinstance(fs, (int, float, np.floating)) and math.isfinite(fs) and fs > 0):
        raise ParameterError(f"fs must be a positive sample rate in Hz, got {fs!r}")
    u_runs, y_runs = _as_runs("u", u), _as_runs("y", y)
    n_runs, n_in = len(u_runs), u_runs[0].shape[1]
    lengths = [r.shape[0] for r in u_runs]
    inputs, outputs = tuple(inputs), tuple(outputs)
    if len(y_runs) != n_runs or [r.shape[0] for r in y_runs] != lengths:
        raise DatasetError(f"y has shape {_shape(y_runs)} but u has {_shape(u_runs)}: need the same "
                           f"runs and samples")
    n_out = y_runs[0].shape[1]
    if len(inputs) != n_in or len(outputs) != n_out:
        raise ParameterError(f"{n_in} inputs and {n_out} outputs in the data but names "
                             f"{inputs} and {outputs}")
    _check_finite("u", u_runs, inputs)
    _check_finite("y", y_runs, outputs)
    if n_runs < n_in:
        raise DatasetError(f"{n_runs} run(s) for {n_in} inputs: at least {n_in} runs are needed "
                           f"to separate the inputs (Appendix B)")
    for i, name in enumerate(inputs):
        if all(np.ptp(r[:, i]) == 0.0 for r in u_runs) and len({float(r[0, i]) for r in u_runs}) == 1:
            raise DatasetError(f"input {name!r} is never excited (constant {u_runs[0][0, i]!r} in "
                               f"every run); inject noise into it")
    d_runs: list[np.ndarray] = []
    if estimator == "instrumented":
        if d is None:
            raise DatasetError("estimator='instrumented' needs the injected excitation d; pass d "
                               "or use estimator=\"direct\"")
        d_runs = _as_runs("d", d)
        if [r.shape for r in d_runs] != [r.shape for r in u_runs]:
            raise DatasetError(f"d has runs of shapes {[r.shape for r in d_runs]}, expected the "
                               f"shapes of u {[r.shape for r in u_runs]}")
        _check_finite("d", d_runs, [f"d{i + 1}" for i in range(n_in)])
        if not any(np.any(r) for r in d_runs):
            raise DatasetError("the excitation d is zero in every run and channel, so it cannot "
                               "serve as instrument; use estimator=\"direct\" (biased under "
                               "feedback) or log the injected noise")
        for i, name in enumerate(inputs):
            if all(np.ptp(r[:, i]) == 0.0 for r in d_runs) and len({float(r[0, i]) for r in d_runs}) == 1:
                raise DatasetError(f"excitation d{i + 1} (of input {name!r}) is never excited "
                                   f"(constant in every run); the instrumented estimator needs "
                                   f"noise injected into every input")
    equal = len(set(lengths)) == 1
    n = grid_length(lengths)
    nlines = n // 2
    if transient == "lpm":
        if not isinstance(half_width, (int, np.integer)) or half_width < 1:
            raise ParameterError(f"half_width must be a positive integer, got {half_width!r}")
        if not isinstance(order, (int, np.integer)) or order < 0:
            raise ParameterError(f"order must be a non-negative integer, got {order!r}")
        nx = n_in
        widths = [window_lines(m, n, half_width, order) for m in lengths]
        dof = sum(w - (order + 1) for w in widths) - (order + 1) * nx
        if 2 * half_width + 1 > nlines or dof < 1:
            raise ParameterError(f"LPM with half_width={half_width}, order={order} leaves {dof} "
                                 f"degrees of freedom on {nlines} lines for {n_runs} runs; "
                                 f"increase half_width or the number of runs")
        short = [r for r, (m, w) in enumerate(zip(lengths, widths)) if m // 2 < w]
        if short:
            raise DatasetError(f"run {short[0]} has {lengths[short[0]]} samples, fewer DFT lines "
                               f"than the {widths[short[0]]} of its LPM window (half_width="
                               f"{half_width}, order={order}); leave it out or lengthen it")
        reg_order: int | None = int(order)
    else:
        if n_runs <= n_in:
            raise DatasetError(f"transient='none' needs more than {n_in} runs to estimate the "
                               f"covariance, got {n_runs}; use transient='lpm'")
        short = [r for r, m in enumerate(lengths) if m < 2]
        if short:
            raise DatasetError(f"run {short[0]} has {lengths[short[0]]} sample(s): no DFT line")
        reg_order = None
    freqs = np.arange(1, nlines + 1) * fs / n
    if equal:
        # DFT lines k = 1..n/2 (DC is the operating point, not a small-signal response)
        def dft(runs: list[np.ndarray]) -> np.ndarray:
            return np.fft.rfft(np.stack(runs), axis=1)[:, 1:nlines + 1]

        def regress(z: np.ndarray, x: np.ndarray):
            return local_regression(z, x, half_width, reg_order)
    else:
        # each run on its own DFT lines, the estimate on those of the longest
        def dft(runs: list[np.ndarray]) -> list[np.ndarray]:
            return [np.fft.rfft(r, axis=0)[1:r.shape[0] // 2 + 1] for r in runs]

        def regress(z: Any, x: Any):
            return local_regression_runs(z, x, lengths, n, half_width, reg_order)
    uf, yf = dft(u_runs), dft(y_runs)
    if estimator == "direct":
        # eq. (31): G = Phi Psi^H (Psi Psi^H)^-1, as a (local-polynomial) least-squares fit
        zf, xf = yf, uf
    else:
        # joint [y; u] against d
        xf = dft(d_runs)
        zf = (np.concatenate((yf, uf), axis=2) if equal else
              [np.concatenate((yr, ur), axis=1) for yr, ur in zip(yf, uf)])
    return _response(regress(zf, xf), estimator, freqs, n_runs, transient, outputs, inputs, output_units,
                     input_units)


def _response(regression: tuple, estimator: str, freqs: np.ndarray, n_runs: int, transient: str,
              outputs: Sequence[str], inputs: Sequence[str], output_units: Sequence[str],
              input_units: Sequence[str]) -> FrequencyResponse:
    """The `FrequencyResponse` of a regression (`local_regression`'s tuple): of y on u (direct), or
    of [y; u] on d (instrumented: G = G_yd G_ud^-1 and its covariance)."""
    n_out, n_in = len(outputs), len(inputs)
    if estimator == "direct":
        g, cov, cond_full, a00, coh = regression
        cond = _cond(a00)
    else:
        gzd, covzd, cond_full, a00, coh_z = regression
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
                      FrequenciesDroppedWarning, stacklevel=3)  # the caller of estimate_frf_arrays
    return FrequencyResponse(freqs[keep], g[keep], cov[keep], coh[keep], cond[keep], estimator,
                             n_runs, transient, outputs, inputs, tuple(output_units),
                             tuple(input_units))


def _excited(runs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per run and channel: whether the channel is constant in the run, and its first sample."""
    return (np.array([np.ptp(r, axis=0) == 0.0 for r in runs]), np.array([r[0] for r in runs]))


def _never_excited(flags: tuple[np.ndarray, np.ndarray], keep: np.ndarray) -> bool:
    """A channel constant in every kept run, at one value in all of them: `estimate_frf_arrays`
    refuses such runs (an input or an injection never excited; an injection zero everywhere too)."""
    const, first = flags[0][keep], flags[1][keep]
    return bool(np.any(np.all(const, axis=0) & np.all(first == first[:1], axis=0)))


def leave_one_out_arrays(u: Any, y: Any, d: Any = None, fs: float = 500.0,
                         estimator: str = "instrumented") -> list[FrequencyResponse]:
    """`estimate_frf_arrays` (its default settings) from the runs without each run in turn.

    Runs of one length: each run's LPM equations are its own, so the normal equations of the
    other runs are the whole set's less the run's own Gram matrix (`tapeid.ident._lpm.leave_one_out_grams`):
    the DFTs and equations are formed once, not once per left-out run (paper-fig4's 20 estimates
    of 19 runs: 0.35 s -> 0.12 s), and each estimate is that of the other runs to rounding. Runs of
    unequal lengths, and a set where leaving a run out leaves an input or an injection unexcited
    (refused with `estimate_frf_arrays`' error), are estimated run set by run set.
    """
    u_runs, y_runs = _as_runs("u", u), _as_runs("y", y)
    d_runs = _as_runs("d", d) if estimator == "instrumented" and d is not None else None
    n_runs = len(u_runs)
    keeps = [np.arange(n_runs) != i for i in range(n_runs)]

    def subset(a: Any, keep: np.ndarray) -> Any:
        return None if a is None else (a[keep] if isinstance(a, np.ndarray) else [r for r, k in zip(a, keep) if k])

    def one_by_one() -> list[FrequencyResponse]:
        return [estimate_frf_arrays(subset(u, k), subset(y, k), subset(d, k), fs, estimator) for k in keeps]

    if estimator not in ESTIMATORS or len({r.shape for r in u_runs}) != 1 or n_runs < 4 \
            or (estimator == "instrumented" and d_runs is None):
        return one_by_one()
    flags = [_excited(u_runs)] + ([_excited(d_runs)] if d_runs is not None else [])
    if any(_never_excited(f, k) for f in flags for k in keeps):
        return one_by_one()
    full = estimate_frf_arrays(u, y, d, fs, estimator)  # the whole set's checks, as each subset's
    n = u_runs[0].shape[0]
    nlines = n // 2

    def dft(runs: list[np.ndarray]) -> np.ndarray:
        return np.fft.rfft(np.stack(runs), axis=1)[:, 1:nlines + 1]

    uf, yf = dft(u_runs), dft(y_runs)
    if estimator == "direct":
        zf, xf = yf, uf
    else:
        xf, zf = dft(d_runs), np.concatenate((yf, uf), axis=2)
    half_width, order = 3, 2  # estimate_frf_arrays' defaults
    dsel, nq = local_equations(zf, xf, half_width, order)
    per_run = dsel.shape[2] // n_runs
    freqs = np.arange(1, nlines + 1) * fs / n
    out = []
    for gram in leave_one_out_grams(dsel, n_runs):
        reg = solve_gram(gram, xf.shape[2], zf.shape[2], nq, dsel.shape[2] - per_run - nq)
        out.append(_response(reg, estimator, freqs, n_runs - 1, "lpm", full.outputs, full.inputs,
                             full.output_units, full.input_units))
    return out


def run_arrays(dataset: Any, estimator: str = "instrumented", thickness: float | None = None):
    """``(u, y, d)`` of a dataset's ``noise_injection`` runs, stacked (runs, samples, channels), or
    as object arrays of runs when their lengths differ (segments of runs split at a gap):
    the inputs, the outputs ``[V, T]`` (V from eq. (10) with each run's reel radii) and, for the
    instrumented estimator, the injected signal (None otherwise)."""
    runs = dataset.runs_of_kind("noise_injection")
    if not runs:
        raise DatasetError(f"{dataset.path}: no noise_injection runs to estimate a frequency "
                           f"response from (kinds present: "
                           f"{', '.join(sorted({r.kind for r in dataset.runs}))})")
    if thickness is None:
        thickness = float(dataset.plant.thickness)
    u = _stack([r.u for r in runs])
    y = _stack([np.column_stack((r.tape_speed(thickness), r.signals["T"])) for r in runs])
    d = _stack([r.d for r in runs]) if estimator == "instrumented" else None
    return u, y, d


def _stack(runs: list[np.ndarray]) -> np.ndarray:
    """Runs of one length as one array (runs, samples, channels); of unequal lengths (segments of
    runs split at their clock's gaps) as a 1-D object array of them, which indexes by run alike
    (``u[keep]``, ``len(u)``) and `estimate_frf_arrays` takes as a sequence of runs."""
    if len({r.shape for r in runs}) == 1:
        return np.stack(runs)
    out = np.empty(len(runs), dtype=object)
    for i, r in enumerate(runs):
        out[i] = r
    return out


def estimate_frf(dataset: Any, estimator: str = "instrumented", transient: str = "lpm",
                 thickness: float | None = None, **kwargs: Any) -> FrequencyResponse:
    """Estimate the plant ``[u1, u2] -> [V, T]`` from a dataset's ``noise_injection`` runs.

    Only the measured signals and ``dataset.plant.thickness`` are read; the ``truth`` table is
    never looked at.

    Parameters
    ----------
    dataset : tapeid.data.Dataset
        A loaded dataset with at least two ``noise_injection`` runs (whole runs of one length, and
        any segments of runs split at their clock's gaps, each on its own DFT lines).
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
