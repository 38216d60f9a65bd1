"""Frequency response, noise and nonlinear distortion of periodic (multisine) runs (Pintelon & Schoukens).

`analyze_periodic` averages whole periods after each run's transient (`detect_transient`), so there is
no leakage, and returns a `PeriodicAnalysis`: the best linear approximation on the excited lines (a
`FrequencyResponse`, ``transient="periodic"``) and the noise and distortion at the lines between them.
"""

from __future__ import annotations

__all__ = ["analyze_multisine", "analyze_periodic", "detect_transient"]

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tapeid.errors import DatasetError, ParameterError
from tapeid.ident._estimators import _as3d, _check_finite
from tapeid.ident._frf import FrequencyResponse
from tapeid.ident._lpm import COND_LIMIT, _batched_kron, _cond, _inverse_and_condition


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
