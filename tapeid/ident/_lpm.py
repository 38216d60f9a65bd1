"""The Local Polynomial Method (LPM) of the estimators' transient suppression.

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
"""

from __future__ import annotations

__all__ = ["local_regression"]

from collections.abc import Sequence

import numpy as np

COND_LIMIT = 1e10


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
    dsel, nq = local_equations(z, x, half_width, order)
    return _solve(dsel, x.shape[2], z.shape[2], nq, dsel.shape[2])


def local_equations(z: np.ndarray, x: np.ndarray, half_width: int, order: int | None) -> tuple[np.ndarray, int]:
    """The equations of `local_regression` at every line, ``dsel`` (K, nq + nz, n_eq), and nq: the
    rows are the nq regressors and the nz regressands, the equations ordered (offset, run), the
    run fastest (``dsel.reshape(K, nq + nz, n_eq // N, N)[..., r]`` are run r's). A run's
    equations are its own (its transient projector is its own): the normal matrices of a subset of
    the runs are the sums of the runs' own Gram matrices (`leave_one_out_grams`)."""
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
    return dsel, n_poly * nx


def _solve(dsel: np.ndarray, nx: int, nz: int, nq: int, n_eq: int):
    """The least-squares fit of every line from its equations ``dsel`` (K, nq + nz, n_eq): the rows
    are the nq regressors (the G polynomial's coefficients, G first) and the nz regressands."""
    # one Gram matrix per line gives the normal equations, the cross terms and the output power
    return solve_gram(dsel.conj() @ dsel.transpose(0, 2, 1), nx, nz, nq, n_eq - nq)


def leave_one_out_grams(dsel: np.ndarray, n_runs: int):
    """The Gram matrices (K, nq + nz, nq + nz) of `local_equations`' ``dsel`` without each run in
    turn (a generator): the whole Gram matrix less the run's own (rank-``n_eq / N`` downdating; to
    rounding the Gram matrix of the other runs' equations, without forming them again)."""
    gram = dsel.conj() @ dsel.transpose(0, 2, 1)
    per_run = dsel.reshape(dsel.shape[0], dsel.shape[1], -1, n_runs)
    for r in range(n_runs):
        own = np.ascontiguousarray(per_run[..., r])
        yield gram - own.conj() @ own.transpose(0, 2, 1)


def solve_gram(gram: np.ndarray, nx: int, nz: int, nq: int, dof: int):
    """`_solve` from the Gram matrix of the equations (K, nq + nz, nq + nz) and the residual's
    degrees of freedom (equations less nq)."""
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


def window_lines(n_run: int, n_grid: int, half_width: int, order: int | None) -> int:
    """The DFT lines of a run of ``n_run`` samples in its LPM window on the lines of ``n_grid``:
    those in the band of the ``n_grid`` runs' 2R+1 lines, ``(2R+1) n_run / n_grid`` rounded, and at
    least ``order + 2`` (one equation besides the transient's order + 1); 1 for the plain DFT."""
    if order is None:
        return 1
    return max(order + 2, int(round((2 * half_width + 1) * n_run / n_grid)))


def local_regression_runs(z: Sequence[np.ndarray], x: Sequence[np.ndarray], n_samples: Sequence[int],
                          n_grid: int, half_width: int, order: int | None):
    """`local_regression` for runs of unequal lengths (the segments of runs split at a clock's gaps).

    Run r of ``n_samples[r]`` samples has its own DFT lines ``l fs / n_r``; the estimate is made on
    the lines ``k fs / n_grid``, k = 1..n_grid/2. At each line k every run contributes the
    `window_lines` lines of its own grid nearest to ``f_k`` (shifted inwards at the ends): about
    the band ``(2R+1) fs / n_grid`` of the ``n_grid`` runs' window, so that the plant polynomial
    ``G_k + g_1 delta + g_2 delta^2``, common to the runs in the frequency offset
    ``delta = (f - f_k) / (R fs / n_grid)``, spans the same band for every run (a shorter run's
    2R+1 own lines would span a wider one, over which a lightly damped resonance is not
    quadratic). Each run's transient polynomial is removed by its own projector, as in
    `local_regression`, which leaves it ``window_lines - (order + 1)`` equations: a shorter run
    counts less. For runs of ``n_grid`` samples this is exactly `local_regression`. A run's DFT
    lines are divided by ``sqrt(n_r)`` first, so that white noise has the same variance on every
    run's lines (an unnormalised DFT line of n samples holds n times the noise variance): the
    least-squares fit weighs every equation alike, and the residual covariance and ``(A^-1)_00``
    are those of one common noise level.

    Parameters
    ----------
    z, x : sequences of ndarray (K_r, nz) and (K_r, nx), complex
        Regressand and regressor DFT lines 1..n_r/2 of each run.
    n_samples : sequence of int
        n_r, the samples of each run; each needs ``n_r / 2 >= window_lines``.
    n_grid : int
        The length whose DFT lines the estimate is made on.
    half_width, order
        As in `local_regression`.

    Returns
    -------
    The tuple of `local_regression`, on the lines k = 1..n_grid/2.
    """
    nz, nx = z[0].shape[1], x[0].shape[1]
    nlines = n_grid // 2
    k = np.arange(1, nlines + 1)
    n_poly = 1 if order is None else order + 1
    nq = n_poly * nx
    blocks = []
    # runs of one length share their window geometry and projector: one batched product per length
    for n_r in sorted(set(int(m) for m in n_samples), reverse=True):
        idx = [i for i, m in enumerate(n_samples) if int(m) == n_r]
        w = window_lines(n_r, n_grid, half_width, order)
        scale = 1.0 / np.sqrt(float(n_r))
        k_r = z[idx[0]].shape[0]
        start = np.clip(np.rint(k * (n_r / n_grid) - (w - 1) / 2).astype(int), 1, k_r - w + 1)
        lines = start[:, None] + np.arange(w)[None, :]                           # (K, W), 1-based
        xw = np.stack([x[i] for i in idx], axis=-1)[lines - 1] * scale          # (K, W, n_ch, runs)
        zw = np.stack([z[i] for i in idx], axis=-1)[lines - 1] * scale
        g = len(idx)
        if order is None:
            blocks.append(np.concatenate((xw, zw), axis=2)[:, 0])                # (K, nx + nz, runs)
            continue
        delta = (lines * (n_grid / n_r) - k[:, None]) / max(half_width, 1)      # (K, W)
        powers = delta[:, :, None] ** np.arange(n_poly)                           # (K, W, P)
        q, _ = np.linalg.qr(powers, mode="complete")
        qc_t = q[:, :, n_poly:].transpose(0, 2, 1)                               # (K, W-P, W)
        wp = w - n_poly
        # rows p*nx + channel: qc^T diag(delta^p) X, as `local_regression` lays them out; equations (s, run)
        ops = qc_t[:, None, :, :] * powers.transpose(0, 2, 1)[:, :, None, :]     # (K, P, W-P, W)
        rows_x = np.einsum("kpqw,kwcr->kpcqr", ops, xw).reshape(nlines, nq, wp * g)
        rows_z = np.einsum("kqw,kwcr->kcqr", qc_t, zw).reshape(nlines, nz, wp * g)
        blocks.append(np.concatenate((rows_x, rows_z), axis=1))
    dsel = np.concatenate(blocks, axis=2)
    return _solve(dsel, nx, nz, nq, dsel.shape[2])
