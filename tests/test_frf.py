"""MIMO frequency-response estimation (Appendix B): accuracy, honest bounds, closed-loop bias,
the result object, and bad input.

The reference ("true") response of sampled data is the zero-order-hold discretisation of the
linearised model (scipy ``cont2discrete``), evaluated at z = exp(j 2 pi f / fs): the inputs are
held over each 2 ms sample, which adds about half a sample of lag (36 deg at 100 Hz) to the
continuous ``LinearModel.response``.
"""

import dataclasses
import shutil
import warnings

import numpy as np
import pytest
from conftest import assert_labels_fit

from tapeid.artefacts import frf_csv_text, frf_npz_bytes
from tapeid.data import load_dataset, write_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident import FrequenciesDroppedWarning, FrequencyResponse, estimate_frf, estimate_frf_arrays, local_regression
from tapeid.ident._estimators import run_arrays
from tapeid.ident._lpm import local_regression_runs
from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, linearise

FS = 500.0
DT = 1.0 / FS
N_RUNS, N = 20, 1024


def zoh_response(lin, f_hz):
    """G(z) of the ZOH-sampled linear model at z = exp(j 2 pi f dt), shape (nf, 2, 2).

    `lin` is a LinearModel or a tuple (A, B, C, D)."""
    from scipy.signal import cont2discrete  # here, not at the top: the collection does not pay for it

    abcd = (lin.A, lin.B, lin.C, lin.D) if hasattr(lin, "A") else lin
    ad, bd, cd, dd, _ = cont2discrete(abcd, DT, "zoh")
    z = np.exp(2j * np.pi * np.asarray(f_hz) * DT)
    m = z[:, None, None] * np.eye(ad.shape[0]) - ad
    return cd @ np.linalg.solve(m, np.broadcast_to(bd, (z.size,) + bd.shape)) + dd


def coverage(frf, truth, channel, fmin=2.0, fmax=100.0):
    """Fraction of frequencies in [fmin, fmax] where the truth lies in the 95% circle, and the
    median of |error| / std (sqrt(ln 2) = 0.83 for a circular Gaussian)."""
    o, i = frf.outputs.index(channel.split("->")[1]), frf.inputs.index(channel.split("->")[0])
    band = (frf.freqs_hz >= fmin) & (frf.freqs_hz <= fmax)
    err = np.abs(frf.response[band, o, i] - truth[band, o, i])
    std = frf.std(channel)[band]
    rho = np.sqrt(-2.0 * np.log(0.05) / 2.0) * std
    return float(np.mean(err <= rho)), float(np.median(err / std))


# --------------------------------------------------------------------- open loop, the one model


@pytest.fixture(scope="module")
def open_loop(tmp_path_factory):
    """20 open-loop runs of the nonlinear model at 5 m/s, 0.28 N, written and read back."""
    model, plant = TransportModel(), PlantParameters()
    op = OperatingPoint(13e-3, 19e-3, 5.0, 0.28)
    lin = linearise(model, plant, op)
    rng = np.random.default_rng(20260101)
    d = 0.01 * rng.standard_normal((N_RUNS, N, 2))          # V, injected into both inputs
    u = lin.u0 + d
    sim = Simulator(model, DT, substeps=2, compile=False)
    res = sim.simulate_runs(np.tile(lin.x0, (N_RUNS, 1)), u, model.parameter_vector(plant))
    runs = []
    for r, s in enumerate(res):
        cols = {"t": s.t, "u1": u[r, :, 0], "u2": u[r, :, 1],
                "omega1": s.state("omega1")[:-1] + 0.02 * rng.standard_normal(N),   # rad/s
                "omega2": s.state("omega2")[:-1] + 0.02 * rng.standard_normal(N),
                "T": s.y[:, 1] + 2e-3 * rng.standard_normal(N),                      # N
                "d1": d[r, :, 0], "d2": d[r, :, 1]}
        runs.append(({"file": f"run-{r:02d}.csv", "kind": "noise_injection", "r1": op.r1,
                      "r2": op.r2}, cols))
    folder = write_dataset(tmp_path_factory.mktemp("ol") / "open-loop", "open-loop", FS, runs,
                           plant={"thickness": plant.thickness},
                           operating_point={"speed": 5.0, "tension": 0.28})
    # At 5 m/s the radii move by 1.3 mm over a 2 s run (eqs. (1)-(2)): the data see the plant
    # at the mid-run radii, so that is where the reference is linearised.
    mid = res[0].x[N // 2]
    lin_mid = linearise(model, plant, OperatingPoint(float(mid[1]), float(mid[2]), 5.0, 0.28))
    return load_dataset(folder), lin_mid, lin


def test_open_loop_frf_matches_the_linearised_model_within_its_95_bounds(open_loop):
    ds, lin_mid, _ = open_loop
    frf = estimate_frf(ds)                                   # instrumented, LPM
    assert frf.freqs_hz[0] == pytest.approx(FS / N) and frf.freqs_hz[-1] == pytest.approx(FS / 2)
    assert frf.freqs_hz.size == N // 2                       # every line up to Nyquist
    truth = zoh_response(lin_mid, frf.freqs_hz)
    for ch in ("u1->T", "u2->T"):
        frac, med = coverage(frf, truth, ch)
        assert frac >= 0.90, (ch, frac)
        assert 0.5 < med < 1.1, (ch, med)                    # bounds honest, not inflated
    # the direct estimator is the same in open loop (u - u0 = d exactly)
    direct = estimate_frf(ds, estimator="direct")
    np.testing.assert_allclose(direct.response, frf.response, rtol=1e-9, atol=1e-12)
    # the V channels are 20x smaller and noisier (Appendix B); still within bounds mostly
    assert coverage(frf, truth, "u1->V")[0] >= 0.85
    # the tension resonance of the linear model (~47 Hz here) is where the data put it
    mag = np.abs(frf.channel("u2->T"))
    band = frf.freqs_hz > 5
    f_peak = frf.freqs_hz[band][np.argmax(mag[band])]
    f_model = np.abs(lin_mid.poles.imag).max() / (2 * np.pi)
    assert f_peak == pytest.approx(f_model, abs=1.5)
    # T is well explained by the inputs around the mode, V (tiny, Appendix B) much less
    near_mode = np.abs(frf.freqs_hz - f_model) < 10
    assert np.median(frf.coherence[near_mode, 1]) > 0.9
    assert np.median(frf.coherence[near_mode, 0]) < np.median(frf.coherence[near_mode, 1])


def test_open_loop_frf_without_lpm_has_a_leakage_error(open_loop):
    """The plain DFT of 2 s segments leaks the transient: bounds 5x wider than LPM's."""
    ds, lin_mid, _ = open_loop
    lpm = estimate_frf(ds)
    plain = estimate_frf(ds, transient="none")
    band = (lpm.freqs_hz > 2) & (lpm.freqs_hz < 100)
    ratio = np.median(plain.std("u1->T")[band]) / np.median(lpm.std("u1->T")[band])
    print(f"plain-DFT std / LPM std (median 2-100 Hz, u1->T): {ratio:.1f}")
    assert ratio > 3.0, ratio


# --------------------------------------------------------------------- closed loop, linear


def tension_speed_plant(lin):
    """The linear model on the states S, omega1, omega2 (radii frozen over a run, angles
    dropped: they do not reach V or T)."""
    idx = [lin.state_names.index(n) for n in ("S", "omega1", "omega2")]
    return lin.A[np.ix_(idx, idx)], lin.B[idx], lin.C[:, idx], lin.D


def closed_loop_runs(plant, noise_std, seed=7, burn=256):
    """A discrete LTI closed loop: the ZOH plant, a proportional controller on the measured
    [V, T] deviations, sensor noise fed back. Returns u, y_measured, d (deviations)."""
    from scipy.signal import cont2discrete  # here, not at the top: the collection does not pay for it

    ad, bd, cd, _, _ = cont2discrete(plant, DT, "zoh")
    g_low = zoh_response(plant, [1.0])[0].real
    kc = 0.8 * np.linalg.inv(g_low)             # loop gain 0.8 at 1 Hz in both loops
    acl = ad - bd @ kc @ cd
    assert np.max(np.abs(np.linalg.eigvals(acl))) < 1.0     # the closed loop is stable
    rng = np.random.default_rng(seed)
    n_tot = N + burn
    d = 0.01 * rng.standard_normal((N_RUNS, n_tot, 2))
    noise = noise_std * rng.standard_normal((N_RUNS, n_tot, 2))
    x = np.zeros((N_RUNS, ad.shape[0]))
    u = np.empty_like(d)
    ym = np.empty_like(d)
    for k in range(n_tot):                       # time loop, vectorised over runs
        ym[:, k] = x @ cd.T + noise[:, k]
        u[:, k] = d[:, k] - ym[:, k] @ kc.T
        x = x @ ad.T + u[:, k] @ bd.T
    return u[:, burn:], ym[:, burn:], d[:, burn:]


def test_closed_loop_direct_estimator_is_biased_instrumented_is_not(open_loop):
    """Under feedback the sensor noise reaches u: the direct estimate (eq. 31) is pulled towards
    -1/C, the instrumented one (d as instrument) is not."""
    plant = tension_speed_plant(open_loop[2])
    # sensor noise 1 mm/s on V and 10 mN on T, fed back; d = 10 mV moves T by ~8 mN
    u, y, d = closed_loop_runs(plant, np.array([1e-3, 1e-2]))
    inst = estimate_frf_arrays(u, y, d, FS, "instrumented")
    direct = estimate_frf_arrays(u, y, None, FS, "direct")
    truth = zoh_response(plant, inst.freqs_hz)
    band = (inst.freqs_hz >= 2) & (inst.freqs_hz <= 100)
    for ch in ("u1->T", "u2->T"):
        frac_i, _ = coverage(inst, truth, ch)
        frac_d, _ = coverage(direct, truth, ch)
        o, i = 1, int(ch[1]) - 1

        def db(g):
            return np.median(20 * np.log10(np.abs(g[band, o, i]) / np.abs(truth[band, o, i])))  # noqa: B023 (used in this iteration)

        def deg(g):
            return np.median(np.degrees(np.angle(g[band, o, i] / truth[band, o, i])))  # noqa: B023

        print(f"{ch}: median bias 2-100 Hz: direct {db(direct.response):+.2f} dB "
              f"{deg(direct.response):+.1f} deg (truth inside its 95% bounds at {frac_d:.0%}); "
              f"instrumented {db(inst.response):+.2f} dB {deg(inst.response):+.1f} deg "
              f"({frac_i:.0%})")
        assert frac_i >= 0.90, (ch, frac_i)
        assert frac_d < 0.4, (ch, frac_d)
        assert db(direct.response) < -1.5 and deg(direct.response) < -5.0
        assert abs(db(inst.response)) < 0.6 and abs(deg(inst.response)) < 3.0


# --------------------------------------------------------------------- runs split at a clock's gaps

GAPPED = (3, 9, 15)


def lose_two_samples(runs):
    """Runs (arrays or lists of (n, channels) arrays) with two samples lost in runs 3, 9 and 15, each at its
    own place (200 + 30 i): each split in two, as the reader splits a run at a gap ("Clocks")."""
    out = []
    for i, r in enumerate(runs):
        k = 200 + 30 * i
        out += [r[:k], r[k + 2:]] if i in GAPPED else [r]
    return out


def test_segmented_runs_frf_agrees_with_the_unsegmented_within_its_standard_errors(open_loop, tmp_path):
    """The dataset with gaps in 3 of 20 runs, as read from its files: the segments of at least half a run
    are used on their own DFT lines, and the response is the gap-free one's within its own errors, honest
    against the model, and tighter than from the 17 whole runs alone (what was used before)."""
    ds, lin_mid, _ = open_loop
    folder = shutil.copytree(ds.path, tmp_path / "gaps")
    for i in GAPPED:
        p = folder / f"run-{i:02d}.csv"
        lines = p.read_text().splitlines()
        k = 1 + 200 + 30 * i                     # after the header: data rows k-1 and k lost
        p.write_text("\n".join(lines[:k] + lines[k + 2:]) + "\n")
    gapped = load_dataset(folder)
    used = [(r.source_run, r.n_samples) for r in gapped.runs if r.segment is not None]
    assert used == [(3, 732), (9, 552), (15, 650)]     # the longer piece of each: 200 + 30 i samples, 2 lost, the rest
    assert sorted((f.run, f.count) for f in gapped.findings_of_kind("segment_unused")) == [(3, 290), (9, 470),
                                                                                          (15, 372)]
    whole, seg = estimate_frf(ds), estimate_frf(gapped)
    np.testing.assert_array_equal(seg.freqs_hz, whole.freqs_hz)            # on the whole runs' lines
    assert seg.n_runs == 20 and seg.estimator == "instrumented"
    u, y, d = run_arrays(ds)                                                 # what estimate_frf stacks
    keep = np.array([i not in GAPPED for i in range(20)])
    old = estimate_frf_arrays(u[keep], y[keep], d[keep], FS)                 # the 17 whole runs
    truth = zoh_response(lin_mid, seg.freqs_hz)
    band = (seg.freqs_hz >= 2) & (seg.freqs_hz <= 100)
    for ch in seg.channels:
        z = np.abs(seg.channel(ch) - whole.channel(ch))[band] / seg.std(ch)[band]
        ratio = np.median(seg.std(ch)[band] / whole.std(ch)[band])
        tighter = np.median(seg.std(ch)[band] / old.std(ch)[band])
        print(f"{ch}: |segmented - whole| / se median {np.median(z):.2f}, 95 % {np.quantile(z, 0.95):.2f}, "
              f"max {z.max():.2f}; se / whole's {ratio:.3f}, / 17 runs' {tighter:.3f}")
        assert np.median(z) < 0.4 and np.quantile(z, 0.95) < 1.0, ch
        assert 1.0 < ratio < 1.06 and tighter < 0.98, ch
    for ch in ("u1->T", "u2->T"):
        frac, med = coverage(seg, truth, ch)
        assert frac >= 0.90 and 0.5 < med < 1.1, (ch, frac, med)


def test_segments_in_closed_loop_instrumented_estimate_is_unbiased(open_loop):
    """Closed loop, 6 of 20 runs split at a 2-sample gap into segments of 229 to 793 samples (every one
    used, on its own DFT lines): the instrumented estimate stays unbiased with honest bounds."""
    plant = tension_speed_plant(open_loop[2])
    u, y, d = closed_loop_runs(plant, np.array([1e-3, 1e-2]))
    cut = {1, 4, 7, 10, 13, 16}

    def split(runs):
        out = []
        for i, r in enumerate(runs):
            k = 200 + 30 * i
            out += [r[:k], r[k + 2:]] if i in cut else [r]
        return out

    seg = estimate_frf_arrays(split(u), split(y), split(d), FS, "instrumented")
    assert seg.n_runs == 26 and seg.freqs_hz.size == N // 2
    truth = zoh_response(plant, seg.freqs_hz)
    band = (seg.freqs_hz >= 2) & (seg.freqs_hz <= 100)
    for ch in ("u1->T", "u2->T"):
        frac, med = coverage(seg, truth, ch)
        o, i = 1, int(ch[1]) - 1
        ratio = seg.response[band, o, i] / truth[band, o, i]
        db, deg = np.median(20 * np.log10(np.abs(ratio))), np.median(np.degrees(np.angle(ratio)))
        print(f"{ch}: truth in the 95 % circle at {frac:.0%}, median |err|/se {med:.2f}, bias {db:+.2f} dB "
              f"{deg:+.1f} deg")
        assert frac >= 0.90 and 0.5 < med < 1.1, (ch, frac, med)
        assert abs(db) < 0.6 and abs(deg) < 3.0


def test_runs_of_one_length_given_as_a_list_are_the_stacked_estimate():
    u, y, d = random_data()
    stacked = estimate_frf_arrays(u, y, d, FS)
    listed = estimate_frf_arrays(list(u), list(y), list(d), FS)
    for a in ("freqs_hz", "response", "covariance", "coherence", "condition_number"):
        np.testing.assert_array_equal(getattr(listed, a), getattr(stacked, a))


@pytest.mark.parametrize("order", [2, None])
def test_unequal_length_lpm_is_the_lpm_on_runs_of_one_length(order):
    """`local_regression_runs` on runs of the grid's length is `local_regression` (its DFT lines scaled by
    1/sqrt(n), which cancels in G and in its covariance)."""
    rng = np.random.default_rng(4)
    n = 256
    x = np.fft.rfft(rng.standard_normal((5, n, 2)), axis=1)[:, 1:n // 2 + 1]
    z = np.fft.rfft(rng.standard_normal((5, n, 2)), axis=1)[:, 1:n // 2 + 1] + x @ np.array([[1.0, 0.3], [-0.2, 2.0]])
    g, cov, cond, _, coh = local_regression(z, x, 3, order)
    g2, cov2, cond2, _, coh2 = local_regression_runs(list(z), list(x), [n] * 5, n, 3, order)
    np.testing.assert_allclose(g2, g, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(cov2, cov, rtol=1e-9, atol=1e-14 * np.abs(cov).max())
    np.testing.assert_allclose(cond2, cond, rtol=1e-9)
    np.testing.assert_allclose(coh2, coh, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("estimator", ["instrumented", "direct"])
def test_leave_one_out_by_downdating_is_the_estimate_of_the_other_runs(estimator):
    """`leave_one_out_arrays` (the whole set's normal equations less each run's own) gives, run by
    run, `estimate_frf_arrays` of the other runs, to rounding; a set where leaving a run out leaves
    an injection unexcited is refused as that estimate refuses it."""
    from tapeid.ident._estimators import leave_one_out_arrays  # private: the jackknife's replicates

    u, y, d = random_data(n_runs=6, seed=3)
    d = d + 0.5 * np.random.default_rng(5).standard_normal(d.shape)  # an instrument that is not u itself
    loo = leave_one_out_arrays(u, y, d if estimator == "instrumented" else None, FS, estimator)
    assert len(loo) == 6
    for i, got in enumerate(loo):
        keep = np.arange(6) != i
        want = estimate_frf_arrays(u[keep], y[keep], d[keep] if estimator == "instrumented" else None, FS, estimator)
        np.testing.assert_array_equal(got.freqs_hz, want.freqs_hz)
        assert got.n_runs == want.n_runs == 5 and got.estimator == want.estimator
        np.testing.assert_allclose(got.response, want.response, rtol=1e-9, atol=1e-12 * np.abs(want.response).max())
        np.testing.assert_allclose(got.covariance, want.covariance, rtol=1e-7,
                                   atol=1e-10 * np.abs(want.covariance).max())
        np.testing.assert_allclose(got.coherence, want.coherence, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got.condition_number, want.condition_number, rtol=1e-7)
    d[1:, :, 1] = 0.0  # d2 injected in run 0 only: without it, d2 is never excited
    with pytest.raises(DatasetError, match="excitation d2 .* never excited"):
        leave_one_out_arrays(u, y, d, FS, "instrumented")


def test_a_run_too_short_for_its_lpm_window_is_refused():
    u, y, d = random_data()
    with pytest.raises(DatasetError, match="run 4 has 6 samples, fewer DFT lines than the 4 of its LPM window"):
        estimate_frf_arrays(list(u) + [u[0][:6]], list(y) + [y[0][:6]], list(d) + [d[0][:6]], FS)


# --------------------------------------------------------------------- the LPM itself


def explicit_lpm_line(z, x, k, half_width, order):
    """Reference for one line: least squares with the run transients as explicit unknowns."""
    n_runs, nlines, nz = z.shape
    nx = x.shape[2]
    w = 2 * half_width + 1
    start = min(max(k - half_width, 0), nlines - w)
    s = np.arange(start, start + w) - k
    cols = []
    for p in range(order + 1):
        for i in range(nx):
            cols.append(np.concatenate([s ** p * x[r, start:start + w, i] for r in range(n_runs)]))
    for r in range(n_runs):                     # a transient polynomial per run
        for p in range(order + 1):
            c = np.zeros(n_runs * w, dtype=complex)
            c[r * w:(r + 1) * w] = s ** p
            cols.append(c)
    m = np.column_stack(cols)
    rhs = np.concatenate([z[r, start:start + w] for r in range(n_runs)])   # (N W, nz)
    theta, *_ = np.linalg.lstsq(m, rhs, rcond=None)
    res = rhs - m @ theta
    dof = m.shape[0] - m.shape[1]
    sigma2 = np.sum(np.abs(res) ** 2, axis=0) / dof
    cov_g = np.linalg.inv(m.conj().T @ m)[:nx, :nx]
    return theta[:nx].T, sigma2, cov_g


def test_vectorised_lpm_equals_an_explicit_per_line_least_squares():
    rng = np.random.default_rng(3)
    n_runs, nlines = 4, 40
    x = rng.standard_normal((n_runs, nlines, 2)) + 1j * rng.standard_normal((n_runs, nlines, 2))
    z = rng.standard_normal((n_runs, nlines, 3)) + 1j * rng.standard_normal((n_runs, nlines, 3))
    g, cov, cond, _, _ = local_regression(z, x, 3, 2)
    assert np.all(np.isfinite(cond))
    for k in (0, 2, 3, 20, 36, 39):              # edge windows and interior ones
        g_ref, s2, cov_g = explicit_lpm_line(z, x, k, 3, 2)
        np.testing.assert_allclose(g[k], g_ref, rtol=1e-9, atol=1e-12)
        for o in range(3):                        # Cov(vec G) entry of output o, inputs i, i'
            block = cov[k][np.ix_([o, 3 + o], [o, 3 + o])]
            np.testing.assert_allclose(block, s2[o] * cov_g, rtol=1e-9, atol=1e-14)


def test_lpm_removes_a_transient_exactly():
    """y = G u + a smooth transient: LPM recovers a constant G to rounding."""
    rng = np.random.default_rng(5)
    n_runs, n = 6, 256
    g0 = np.array([[1.0 + 0.5j, -0.3j], [0.2, 2.0 - 1.0j]])
    u = rng.standard_normal((n_runs, n, 2)) + 1j * rng.standard_normal((n_runs, n, 2))
    kk = np.arange(n)[None, :, None]
    trans = rng.standard_normal((n_runs, 1, 2)) * (1 + 0.01 * kk + 1e-4 * kk ** 2)
    y = u @ g0.T + trans
    g, cov, _, _, coh = local_regression(y, u, 3, 2)
    np.testing.assert_allclose(g, np.broadcast_to(g0, g.shape), atol=1e-9)
    assert np.all(coh > 1 - 1e-12)


# --------------------------------------------------------------------- the result object


@pytest.fixture(scope="module")
def frf(open_loop):
    return estimate_frf(open_loop[0])


def test_frequency_response_is_frozen_and_read_only(frf):
    with pytest.raises(dataclasses.FrozenInstanceError):
        frf.estimator = "direct"
    with pytest.raises(ValueError):
        frf.response[0, 0, 0] = 0.0
    assert frf.G is frf.response and frf.frequencies is frf.freqs_hz
    assert frf.channels == ("u1->V", "u1->T", "u2->V", "u2->T")
    assert frf.covariance.shape == (N // 2, 4, 4) and frf.coherence.shape == (N // 2, 2)
    np.testing.assert_allclose(frf.covariance, np.conj(np.swapaxes(frf.covariance, 1, 2)))
    assert np.all(np.linalg.eigvalsh(frf.covariance) > -1e-18)
    for a in (frf.response, frf.covariance, frf.coherence, frf.condition_number):
        assert np.all(np.isfinite(a))
    assert np.all(frf.condition_number >= 1.0)
    with pytest.raises(ParameterError, match="unknown channel 'u3->T'"):
        frf.channel("u3->T")


def test_95_percent_bounds(frf):
    lo, hi, half = frf.bounds95("u1->T")
    # the 95% circle of a circular complex Gaussian: |dG|^2 <= -ln(0.05) E|dG|^2
    mag, rho = np.abs(frf.channel("u1->T")), np.sqrt(-np.log(0.05) * frf.variance("u1->T"))
    np.testing.assert_allclose(hi, 20 * np.log10(mag + rho))
    inside = rho < mag                  # else the circle holds 0: no lower bound, any phase
    assert 0.9 < np.mean(inside) < 1.0
    m, r = mag[inside], rho[inside]
    np.testing.assert_allclose(lo[inside], 20 * np.log10(m - r))
    np.testing.assert_allclose(half[inside], np.degrees(np.arcsin(r / m)))
    assert np.all(lo[~inside] == -np.inf) and np.all(half[~inside] == 180.0)
    assert np.median(half[(frf.freqs_hz > 2) & (frf.freqs_hz < 100)]) < 5.0   # degrees


def test_npz_round_trip_and_csv(frf, tmp_path):
    (tmp_path / "g.npz").write_bytes(frf_npz_bytes(frf))
    back = FrequencyResponse.load_npz(tmp_path / "g.npz")
    for name in ("freqs_hz", "response", "covariance", "coherence", "condition_number"):
        np.testing.assert_array_equal(getattr(back, name), getattr(frf, name))
    assert (back.estimator, back.transient, back.n_runs, back.outputs, back.input_units) == \
        ("instrumented", "lpm", 20, ("V", "T"), ("V", "V"))
    (tmp_path / "g.csv").write_text(frf_csv_text(frf))
    header = (tmp_path / "g.csv").read_text().splitlines()[0].split(",")
    table = np.loadtxt(tmp_path / "g.csv", delimiter=",", skiprows=1)
    assert table.shape == (N // 2, len(header))
    col = {h: table[:, j] for j, h in enumerate(header)}
    np.testing.assert_allclose(col["u2->T_mag_db"], frf.magnitude_db("u2->T"), rtol=1e-9)
    np.testing.assert_allclose(col["u2->T_phase_deg"], frf.phase_deg("u2->T"), rtol=1e-9)
    for key in ("f_hz", "u1->V_mag_lo_db", "u1->V_mag_hi_db", "u1->V_phase_ci_deg",
                "coherence_T", "condition_number"):
        assert key in col
    with pytest.raises(DatasetError, match="not a FrequencyResponse file"):
        np.savez(tmp_path / "x.npz", a=np.zeros(2))
        FrequencyResponse.load_npz(tmp_path / "x.npz")


def test_to_control(frf):
    import control

    sys = frf.to_control()
    assert isinstance(sys, control.FrequencyResponseData)
    assert (sys.ninputs, sys.noutputs) == (2, 2)
    k = 40
    np.testing.assert_allclose(sys.eval(2 * np.pi * frf.freqs_hz[k]), frf.response[k], rtol=1e-9)
    assert sys.output_labels == ["V", "T"] and sys.input_labels == ["u1", "u2"]


def test_plots(frf, open_loop):
    fig = frf.plot(channels=["u1->T", "u2->T"], model=open_loop[1])
    axes = fig.axes
    assert len(axes) == 4
    for ax in axes:
        assert ax.get_xscale() == "log"
    mag_ax, phase_ax = axes[0], axes[2]
    assert "dB" in mag_ax.get_ylabel() and "deg" in phase_ax.get_ylabel()
    assert len(mag_ax.collections) == 1                    # the shaded 95% band
    assert len(mag_ax.lines) == 2                          # the estimate and the model line
    # the phase is unwrapped: the u1->T phase falls smoothly, below -180 deg at Nyquist
    assert np.max(np.abs(np.diff(frf.phase_deg("u1->T")))) < 90
    fig2 = frf.plot_coherence()
    assert len(fig2.axes[0].lines) == 2 and fig2.axes[0].get_ylim()[1] >= 1.0
    assert_labels_fit(frf.plot(model=open_loop[1]))



# --------------------------------------------------------------------- bad input


def random_data(n_runs=4, n=256, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n_runs, n, 2))
    y = u @ np.array([[0.1, 0.2], [0.5, -0.4]]).T + 0.01 * rng.standard_normal((n_runs, n, 2))
    return u, y, u.copy()


def test_fewer_runs_than_inputs():
    u, y, d = random_data(n_runs=1)
    with pytest.raises(DatasetError, match="1 run.* for 2 inputs"):
        estimate_frf_arrays(u, y, d)


def test_an_input_never_excited():
    u, y, d = random_data()
    u[:, :, 1] = 0.3
    with pytest.raises(DatasetError, match="input 'u2' is never excited"):
        estimate_frf_arrays(u, y, d, estimator="direct")


def test_instrumented_needs_a_nonzero_d():
    u, y, d = random_data()
    with pytest.raises(DatasetError, match="zero in every run"):
        estimate_frf_arrays(u, y, np.zeros_like(d))
    with pytest.raises(DatasetError, match="needs the injected excitation d"):
        estimate_frf_arrays(u, y, None)
    d[:, :, 0] = 0.0
    with pytest.raises(DatasetError, match="excitation d1 .* never excited"):
        estimate_frf_arrays(u, y, d)


def test_non_finite_samples_and_bad_settings():
    u, y, d = random_data()
    y[2, 17, 1] = np.nan
    with pytest.raises(DatasetError, match=r"run 2, sample 17, channel 'T'"):
        estimate_frf_arrays(u, y, d)
    u, y, d = random_data()
    with pytest.raises(ParameterError, match="estimator must be one of"):
        estimate_frf_arrays(u, y, d, estimator="h1")
    with pytest.raises(DatasetError, match="y has shape"):
        estimate_frf_arrays(u, y[:, :100], d)


def test_instrumented_on_a_dataset_without_d(tmp_path):
    u, y, _ = random_data(n=64)
    t = np.arange(64) / FS
    runs = [({"file": f"r{i}.csv", "kind": "noise_injection", "r1": 0.013, "r2": 0.019},
             {"t": t, "u1": u[i, :, 0], "u2": u[i, :, 1], "omega1": 380 + y[i, :, 0],
              "omega2": 260 + y[i, :, 0], "T": 0.28 + y[i, :, 1]}) for i in range(4)]
    ds = load_dataset(write_dataset(tmp_path / "nod", "nod", FS, runs))
    with pytest.raises(DatasetError, match=r"r0.csv: run has no excitation column\(s\) d1, d2"):
        estimate_frf(ds)
    assert estimate_frf(ds, estimator="direct").freqs_hz.size == 32


@pytest.mark.parametrize("estimator", ["direct", "instrumented"])
def test_singular_input_matrix_at_some_frequencies_is_dropped_with_a_warning(estimator):
    rng = np.random.default_rng(11)
    n_runs, n = 6, 512
    uf = rng.standard_normal((n_runs, n // 2 + 1, 2)) + 1j * rng.standard_normal((n_runs, n // 2 + 1, 2))
    band = slice(100, 121)                    # lines 100..120: u2 = 0.5 u1 in every run
    uf[:, band, 1] = 0.5 * uf[:, band, 0]
    u = np.fft.irfft(uf, n=n, axis=1)
    y = u @ np.array([[0.1, 0.2], [0.5, -0.4]]).T + 1e-3 * rng.standard_normal((n_runs, n, 2))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frf = estimate_frf_arrays(u, y, u, FS, estimator)
    dropped = [w for w in caught if issubclass(w.category, FrequenciesDroppedWarning)]
    assert len(dropped) == 1
    msg = str(dropped[0].message)
    # With LPM (R = 3, order 2) a line is singular when fewer than order + 1 = 3 lines of its
    # 7-line window lie outside the band (the regressors s^p (u2 - u1/2), p = 0..2, then span
    # only two dimensions): lines 101..119.
    lost = np.setdiff1d(np.arange(1, n // 2 + 1) * FS / n, frf.freqs_hz)
    np.testing.assert_allclose(lost, np.arange(101, 120) * FS / n)
    assert msg.startswith("19 frequencies left out") and "98.63" in msg and "116.2 Hz" in msg
    for a in (frf.response, frf.covariance, frf.coherence, frf.condition_number):
        assert np.all(np.isfinite(a))
    err = np.abs(frf.response[:, :, :] - np.array([[0.1, 0.2], [0.5, -0.4]]))
    std = np.sqrt(np.maximum(frf.covariance.diagonal(axis1=1, axis2=2).real, 0)).reshape(
        -1, 2, 2).transpose(0, 2, 1)                           # vec order: i*n_out + o
    assert np.mean(err < 2.45 * std) > 0.9                     # the 95% circle radius


def test_singular_everywhere_is_an_error():
    u, y, _ = random_data()
    u[:, :, 1] = 2.0 * u[:, :, 0]
    with pytest.raises(DatasetError, match="singular .* at every frequency"):
        estimate_frf_arrays(u, y, None, FS, "direct")
