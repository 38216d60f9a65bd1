"""Multisine injection (`tapeid excite`), periodic FRF estimation and the lab's multisine experiment
(issue 17, items 1 and 2)."""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np
import pytest
from conftest import PAPER_DESIGN

from tapeid.artefacts import write_dataset_folder
from tapeid.cli import main
from tapeid.control import load_design
from tapeid.data import load_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident import (
    analyze_multisine,
    analyze_periodic,
    design_multisine,
    detect_transient,
    estimate_frf_arrays,
    load_excitation,
)
from tapeid.lab import DATASET_DIGITS, PAPER_FIG4_EFFECTS, Lab, lab_plant_model, multisine, noise_injection
from tapeid.lab._experiments import events_note

BAND = (5.0, 60.0)


def _arrays(res, names):
    return np.stack([np.column_stack([r[n] for n in names]) for r in res.runs])


def _analyze(res, ex, **kw):
    return analyze_periodic(_arrays(res, ["u1", "u2"]), _arrays(res, ["V", "T"]), _arrays(res, ["d1", "d2"]),
                            ex.period, ex.fs, blocks=[r % 2 for r in range(ex.runs)],
                            realisations=[r // 2 for r in range(ex.runs)], **kw)


@pytest.fixture(scope="module")
def setup():
    design = load_design(PAPER_DESIGN)
    lab = Lab.create(design, PAPER_FIG4_EFFECTS)
    pm = lab_plant_model(lab, 0.013, 0.019, 5.0, 0.28)
    return design, lab, pm, pm.operating_point


@pytest.fixture(scope="module")
def peak_run(setup):
    """The default design (the tension stays inside +-20 %), 20 runs x 2 periods x 512 = paper-fig4's length."""
    design, lab, pm, op = setup
    ex = design_multisine(pm, design, op, period=512, periods=2, runs=20)
    return ex, multisine(lab, ex)


def test_a_multisine_that_slackens_the_tape_warns_in_its_notes_as_every_experiment(setup):
    """Eight times the designed amplitude slackens the tape: the dataset's notes carry the one
    warning every experiment writes (events_note: section V-B, ten events described, then ' ...')."""
    design, lab, pm, op = setup
    ex = design_multisine(pm, design, op, period=256, periods=2, runs=2)
    res = multisine(lab, dataclasses.replace(ex, signals=ex.signals * 8))
    assert len(res.events) > 10 and not res.truth["ok"]
    note = events_note(res.events)
    assert note.startswith(" WARNING: this dataset holds slack or over-tension events (section V-B)")
    assert note.endswith(" ...") and note.count("; run ") == 9
    assert note in res.dataset.notes and res.dataset.notes.count("WARNING") == 1
    assert events_note(()) == ""


def test_design_grid_orthogonality_and_speed(setup):
    design, lab, pm, op = setup
    t0 = time.perf_counter()
    ex = design_multisine(pm, design, op, period=512, periods=2, runs=20)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0
    assert ex.runs * ex.periods * ex.period == 20 * 1024       # paper-fig4's 20 x 1024 samples
    assert np.all(ex.lines % 2 == 1)                            # random-odd: odd lines only ...
    odd_in_band = np.arange(ex.lines[0], ex.lines[-1] + 1, 2)
    assert len(ex.lines) < len(odd_in_band)                     # ... some odd lines left out to detect
    f_res = ex.resonance_hz
    assert 10 < f_res < 30 and ex.band_hz[1] == pytest.approx(min(4 * f_res, 200), rel=1e-9)
    assert max(ex.crest_factors) < 3.0
    # Hadamard: the two blocks' input matrices [[S1, S1], [S2, -S2]] are orthogonal up to the amplitudes
    s0, s1 = (np.fft.rfft(ex.block(b, periods=1), axis=0)[ex.lines] for b in (0, 1))
    for k in range(len(ex.lines)):
        m = np.column_stack([s0[k], s1[k]])
        g = m @ m.conj().T
        assert abs(g[0, 1]) < 1e-9 * abs(g[0, 0])
    lo, hi = ex.predicted_tension_range
    assert 0.28 * 0.8 < lo and hi < 0.28 * 1.2


def test_tension_stays_in_the_band_on_the_lab(peak_run):
    ex, res = peak_run
    assert res.ok
    T = np.concatenate([r["T_true"] for r in res.runs])
    assert 0.28 * 0.8 < T.min() and T.max() < 0.28 * 1.2


def test_bad_designs_are_named(setup):
    design, lab, pm, op = setup
    with pytest.raises(ParameterError, match="above Nyquist"):
        design_multisine(pm, design, op, band_hz=(5, 260))
    with pytest.raises(ParameterError, match="below the frequency resolution"):
        design_multisine(pm, design, op, period=512, band_hz=(0.5, 60))
    with pytest.raises(ParameterError, match="do not fit in a period"):
        design_multisine(pm, design, op, period=64, grid="all", band_hz=(8, 240), n_lines=40)
    with pytest.raises(ParameterError, match="holds 9 odd lines"):
        design_multisine(pm, design, op, period=64, grid="odd", band_hz=(8, 160), n_lines=20)
    with pytest.raises(ParameterError, match="slackens"):
        design_multisine(pm, design, op, rms_v=5.0)
    with pytest.raises(ParameterError, match="at least 2 periods"):
        design_multisine(pm, design, op, periods=1, runs=4)
    with pytest.raises(ParameterError, match="even number"):
        design_multisine(pm, design, op, runs=5)


def _noise_frf(lab, tension_variation):
    """The noise injection's FRF at ``tension_variation`` (the std of the tension) and its tension peak [N]."""
    ni = noise_injection(lab, tension_variation=tension_variation)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = estimate_frf_arrays(_arrays(ni, ["u1", "u2"]), _arrays(ni, ["V", "T"]), _arrays(ni, ["d1", "d2"]), 500.0)
    return g, float(np.max(np.abs(np.concatenate([r["T_true"] for r in ni.runs]) - 0.28)))


@pytest.fixture(scope="module")
def noise_20(setup):
    """The lab's noise injection as paper-fig4 logs it: 20 x 1024, tension std 20 % of 0.28 N."""
    return _noise_frf(setup[1], 0.2)


def test_periodic_frf_has_lower_variance_than_noise_injection_at_the_same_tension_std(setup, noise_20):
    """At the lab's noise-injection convention (tension std 20 % of 0.28 N) and the same logged length."""
    design, lab, pm, op = setup
    ex = design_multisine(pm, design, op, period=512, periods=2, runs=20, band_measure="std")
    an = _analyze(multisine(lab, ex), ex)
    g, _ = noise_20
    ms, nz = an.frf.select(*BAND), g.select(*BAND)
    for ch in ms.channels:
        ratio = np.median(nz.variance(ch)) / np.median(ms.variance(ch))
        assert ratio > 2.0, ch
    # the estimate agrees with the model of the lab's plant at the operating point
    G = pm.response(ms.freqs_hz)
    rel = np.abs(ms.G[:, 1, 1] - G[:, 1, 1]) / np.abs(G[:, 1, 1])
    assert np.median(rel) < 0.05


def test_periodic_frf_has_lower_variance_than_noise_injection_at_the_same_tension_peak(setup, peak_run, noise_20):
    """The other reading of the paper's 20 %: both experiments keep the tension inside +-20 % of
    0.28 N. The multisine's low crest factor then carries several times the noise's power."""
    design, lab, pm, op = setup
    ex, res = peak_run
    an = _analyze(res, ex)
    peak = float(np.max(np.abs(np.concatenate([r["T_true"] for r in res.runs]) - 0.28)))
    assert peak < 0.2 * 0.28                            # the design's band holds on the lab
    # the noise's level scaled (the loop is linear in it) so that its tension peak is the multisine's
    _, peak_20 = noise_20
    g, peak_noise = _noise_frf(lab, 0.2 * peak / peak_20)
    assert abs(peak_noise - peak) < 0.1 * peak
    ms, nz = an.frf.select(*BAND), g.select(*BAND)
    for ch in ms.channels:
        assert np.median(nz.variance(ch)) / np.median(ms.variance(ch)) > 2.0, ch


def test_distortion_below_noise_nominal_and_above_with_light_slack(setup, peak_run):
    design, lab, pm, op = setup
    ex, res = peak_run
    an = _analyze(res, ex)
    assert an.transient_periods == (0,) * 20        # the warm-up plays the excitation: no transient left
    for out in ("V", "T"):
        assert an.levels()[out]["distortion"] < 0.5 * an.levels()[out]["noise"]
    scale = 1.15 * 0.28 / (ex.predicted_tension_range[1] - 0.28)  # light slack: the tension touches 0 N
    big = dataclasses.replace(ex, signals=ex.signals * scale)
    res_big = multisine(lab, big)
    assert res_big.events and all(e.kind == "slack" for e in res_big.events)
    hard = _analyze(res_big, big)
    assert hard.levels()["T"]["distortion"] > 1.5 * hard.levels()["T"]["noise"]


def test_transient_is_detected_when_the_log_starts_with_the_excitation(setup):
    design, lab, pm, op = setup
    ex = design_multisine(pm, design, op, period=256, periods=6, runs=2)
    res = multisine(lab, ex, warmup_s=0.0)                # logged from the first sample of the excitation
    an = _analyze(res, ex)
    assert all(k >= 1 for k in an.transient_periods)
    assert all(k <= 3 for k in an.transient_periods)
    z = np.fft.rfft(np.random.default_rng(0).normal(size=(8, 64, 2)), axis=1)
    assert detect_transient(z) == 0                       # stationary noise: nothing dropped


def test_excite_command_files_and_lab_round_trip(tmp_path, capsys):
    import scipy.io  # here, not at the top: the collection does not pay for it

    from tapeid.commands import _excite as excite_cmd
    from tapeid.ident import _excitation as excitation

    assert excite_cmd.GRIDS == excitation.GRIDS and excite_cmd.SHAPES == excitation.SHAPES
    out = tmp_path / "exc"
    assert main(["excite", "--design", str(PAPER_DESIGN), "--runs", "4", "--periods", "2", "--period", "256",
                 "-o", str(out)]) == 0
    csv = np.loadtxt(out / "excitation.csv", delimiter=",", skiprows=1)
    assert csv.shape == (4 * 2 * 256, 3)
    mat = scipy.io.loadmat(out / "excitation.mat")
    assert np.allclose(mat["d1"].ravel(), csv[:, 1], atol=1e-9) and int(mat["period"].item()) == 256
    ex = load_excitation(out)
    assert ex.runs == 4 and ex.period == 256
    ds_dir = tmp_path / "ms"
    assert main(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "multisine", "--excitation", str(out),
                 "-o", str(ds_dir), "-q"]) == 0
    ds = load_dataset(ds_dir)
    assert ds.multisine["period_samples"] == 256 and [r.multisine_block for r in ds.runs] == [0, 1, 0, 1]
    an = analyze_multisine(ds)
    assert an.frf.transient == "periodic" and len(an.frf.freqs_hz) == len(ex.lines)
    capsys.readouterr()
    assert main(["excite", "--design", str(PAPER_DESIGN), "--band", "5", "300", "-o", str(tmp_path / "bad")]) == 2
    assert "Nyquist" in capsys.readouterr().err


def test_a_period_that_does_not_divide_the_runs_is_named(tmp_path):
    assert main(["excite", "--design", str(PAPER_DESIGN), "--runs", "2", "--periods", "2", "--period", "256",
                 "-o", str(tmp_path / "exc")]) == 0
    ds_dir = tmp_path / "ms"
    assert main(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "multisine", "--excitation",
                 str(tmp_path / "exc"), "-o", str(ds_dir), "-q"]) == 0
    toml = (ds_dir / "dataset.toml").read_text()
    (ds_dir / "dataset.toml").write_text(toml.replace("period_samples = 256", "period_samples = 300"))
    with pytest.raises(DatasetError, match="not a whole number of multisine periods of 300"):
        load_dataset(ds_dir)
    with pytest.raises(DatasetError, match="does not divide"):
        analyze_periodic(np.ones((2, 512, 2)), np.ones((2, 512, 2)), np.ones((2, 512, 2)), 300)


def _fit(frf, op, names=("K", "D", "tau", "sensor_lag", "amplifier_lag")):
    """K, D and the lags fitted by the engine of `tapeid identify` on 2-100 Hz (the lab's structure given)."""
    from tapeid.ident import Selector, engine_problem, slots_of
    from tapeid.model import PlantParameters

    band = frf.select(2.0, 100.0)
    slots, effects = slots_of(list(names))
    problem = engine_problem(band.freqs_hz, 0.002, PlantParameters(), op)
    data = problem.data(band.response, band.covariance, PlantParameters(), op)
    sol = Selector(problem, data, [s for s in slots if "." not in s], replicates=()).fit_start(effects)
    return {s: float(sol.value(s)) for s in slots}


def test_fitted_k_and_lags_from_the_multisine(setup, tmp_path):
    """Both experiments of paper-fig4's length through their datasets; the truth is the lab's
    K_eff 600 N/m, delay 2 ms, sensor lag 6 ms, amplifier lag 3 ms."""
    from tapeid.ident import estimate_frf

    design, lab, pm, op = setup
    write_dataset_folder(noise_injection(lab).dataset, tmp_path / "n", digits=DATASET_DIGITS)
    ex = design_multisine(pm, design, op, period=512, periods=2, runs=20)
    write_dataset_folder(multisine(lab, ex).dataset, tmp_path / "m", digits=DATASET_DIGITS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = _fit(estimate_frf(load_dataset(tmp_path / "n")), op)
    fm = _fit(analyze_multisine(load_dataset(tmp_path / "m")).frf, op)
    truth = {"K": 600.0, "transport_delay.tau": 2e-3, "sensor_lag.tau": 6e-3, "amplifier_lag.tau": 3e-3}
    err_n = {k: abs(fn[k] - v) for k, v in truth.items()}
    err_m = {k: abs(fm[k] - v) for k, v in truth.items()}
    assert err_m["K"] <= err_n["K"] and err_m["transport_delay.tau"] <= err_n["transport_delay.tau"]
    # the lags: within 0.2 ms of the truth (the noise injection's are within 0.15 ms here)
    assert err_m["sensor_lag.tau"] < 2e-4 and err_m["amplifier_lag.tau"] < 2e-4


def test_nominal_model_design_carries_its_loop_gains_to_the_lab(tmp_path):
    out = tmp_path / "exc"
    assert main(["excite", "--design", str(PAPER_DESIGN), "--nominal", "--runs", "2", "--period", "256", "-o", str(out),
                 "-q"]) == 0
    ex = load_excitation(out)
    assert ex.gain_scale == (0.5, 0.03)           # the lab's loop gains for the nominal model (tapeid lab --nominal)
    assert main(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "multisine", "--nominal", "--excitation",
                 str(out), "-o", str(tmp_path / "ms"), "-q"]) == 0   # exit 0: no slack, no over-tension
    ds = load_dataset(tmp_path / "ms")
    T = np.concatenate([r.signals["T"] for r in ds.runs])
    assert 0.28 * 0.75 < T.min() and T.max() < 0.28 * 1.25  # measured (with sensor noise): inside the band
