"""The diagnosis's parts on small hand-made evidence whose answer is known by construction: where
(frequency bands, tension lines, steady inputs), compare (chi-square per block, the misfit), and the
residual tests of a replay (a record of the model itself leaves no residual)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tapeid.data import Dataset, Run
from tapeid.diagnose import Assessment, Evidence, ModelSpec, ResidualTests, assess, residual_tests
from tapeid.diagnose._compare import STEADY_REL_FLOOR, response, start_state, steady_prediction
from tapeid.diagnose._evidence import LINE_BINS, OrderLine, SteadyInput, order_line
from tapeid.diagnose._residual import SKIP_S, ChannelTest, replay_residuals
from tapeid.diagnose._verdict import hinted
from tapeid.diagnose._where import LINE_THRESHOLD, MIN_LINES, frequency_gaps, line_gaps, steady_gaps
from tapeid.errors import SolverError
from tapeid.ident import FrequencyResponse, ResidualTest, independence
from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, trim

FS = 500.0
OP = OperatingPoint(0.013, 0.019, 5.0, 0.28)
PLANT = PlantParameters()
SPEC = ModelSpec(PLANT)
#: Relative standard error of every hand-made response line.
REL_SE = 1e-3


def _frf(G: np.ndarray, freqs: np.ndarray, rel_se: float = REL_SE, scale: np.ndarray | None = None) -> FrequencyResponse:
    """A response G (nf, 2, 2) whose lines have independent errors of ``rel_se`` of |scale| (|G|)."""
    var = (rel_se * np.abs(G if scale is None else scale)) ** 2  # (nf, o, i)
    cov = np.zeros((len(freqs), 4, 4), complex)
    for i in range(2):
        for o in range(2):
            cov[:, i * 2 + o, i * 2 + o] = var[:, o, i]
    return FrequencyResponse(freqs, G, cov, np.ones((len(freqs), 2)), np.ones(len(freqs)), "instrumented", 20)


def _evidence(frf=None, lines=(), steady=()) -> Evidence:
    return Evidence("hand-made", FS, PLANT, OP, frf, frf, tuple(lines), tuple(steady), ())


@pytest.fixture(scope="module")
def model_response():
    """The nominal model's sampled-data response at OP on 1..100 Hz, 1 Hz apart."""
    freqs = np.arange(1.0, 101.0)
    return freqs, response(SPEC, OP, freqs, 1.0 / FS)


# --------------------------------------------------------------------------------------- where


def test_a_response_equal_to_the_model_has_no_gap(model_response):
    freqs, G = model_response
    assert frequency_gaps(SPEC, _evidence(_frf(G, freqs))) == []


def test_a_doubled_band_of_one_channel_is_one_magnitude_gap_of_6_dB(model_response):
    freqs, G = model_response
    data = G.copy()
    band = (freqs >= 30.0) & (freqs <= 40.0)
    data[band, 1, 1] *= 2.0  # u2->T twice the model's on 30..40 Hz, nothing else
    gaps = frequency_gaps(SPEC, _evidence(_frf(data, freqs)))
    assert [(g.channel, g.quantity, g.unit) for g in gaps] == [("u2->T", "magnitude", "dB")]
    assert gaps[0].band_hz == (30.0, 40.0)
    assert gaps[0].size == pytest.approx(20 * math.log10(2.0), rel=1e-9)


def test_a_rotated_band_is_a_phase_gap_of_its_angle(model_response):
    freqs, G = model_response
    data = G.copy()
    band = (freqs >= 50.0) & (freqs <= 60.0)
    data[band, 0, 0] *= np.exp(-1j * np.radians(25.0))  # u1->V lags 25 deg more on 50..60 Hz
    gaps = frequency_gaps(SPEC, _evidence(_frf(data, freqs)))
    assert [(g.channel, g.quantity, g.band_hz) for g in gaps] == [("u1->V", "phase", (50.0, 60.0))]
    assert gaps[0].size == pytest.approx(-25.0, abs=1e-9)


def test_a_band_shorter_than_min_lines_and_a_gap_within_the_noise_are_no_gap(model_response):
    freqs, G = model_response
    short = G.copy()
    short[20:20 + MIN_LINES - 1, 1, 0] *= 2.0  # four lines: an outlier cluster, not a band
    assert frequency_gaps(SPEC, _evidence(_frf(short, freqs))) == []
    # 1 % off with 1 % errors: |r|^2/var = 1 on every line, far below the threshold 9.2
    assert LINE_THRESHOLD == pytest.approx(-math.log(1e-4))
    assert frequency_gaps(SPEC, _evidence(_frf(G * 1.01, freqs, rel_se=0.01))) == []


def test_a_channel_whose_residual_passes_independence_is_not_searched(model_response):
    freqs, G = model_response
    data = G.copy()
    data[30:41, 1, 1] *= 2.0
    passed = ResidualTest("independence", 10.0, 51, 0.99, 0.01, 1000, (0,), (0.0,))
    failed = ResidualTest("independence", 900.0, 51, 1e-40, 0.01, 1000, (0,), (0.5,))
    quiet = ResidualTests("M0", (ChannelTest("u2->T", None, passed),), 25, 0.01)
    loud = ResidualTests("M0", (ChannelTest("u2->T", None, failed),), 25, 0.01)
    assert frequency_gaps(SPEC, _evidence(_frf(data, freqs)), quiet) == []
    assert [g.channel for g in frequency_gaps(SPEC, _evidence(_frf(data, freqs)), loud)] == ["u2->T"]


def _line(reel: int, chi2: float, amplitude: float = 1e-3, run: int = 0) -> OrderLine:
    """An order line whose 2 P/floor is ``chi2`` (floor 1e-6 N^2 per bin)."""
    floor = 1e-6
    power = 0.5 * chi2 * floor
    return OrderLine(run, reel, 60.0 if reel == 1 else 42.0, power, floor, power / (LINE_BINS * floor), amplitude, 1024)


def test_a_line_is_a_ripple_gap_exactly_when_its_chi_square_passes_the_1e_6_tail():
    from scipy import stats  # here, not at the top: the collection does not pay for it

    dof = 2 * LINE_BINS
    critical = float(stats.chi2.isf(1e-6, dof))  # 35.9 for 6 dof
    assert line_gaps(_evidence(lines=[_line(1, 0.99 * critical), _line(2, dof)])) == []
    gaps = line_gaps(_evidence(lines=[_line(1, 1.01 * critical, amplitude=2e-3), _line(2, dof)]))
    assert [(g.channel, g.quantity, g.size, g.unit) for g in gaps] == [
        ("T", "ripple (reel 1 once per revolution)", 2e-3, "N")]
    assert gaps[0].band_hz == (60.0, 60.0)


def test_a_tension_line_twice_per_revolution_is_found_at_order_2_and_reported_with_its_reel():
    rng = np.random.default_rng(4)
    t = np.arange(2000) / FS  # 4 s at 5 m/s on a 19 mm reel: 168 revolutions
    omega = np.full_like(t, 5.0 / 0.019)
    theta = omega * t
    T = 0.28 + 2e-3 * np.cos(2 * theta + 0.3) + 1e-4 * rng.standard_normal(len(t))
    once, twice = (order_line(t, T, omega, 0, 2, order) for order in (1, 2))
    assert once.ratio < 5.0 and twice.ratio > 1e3
    assert twice.freq_hz == pytest.approx(2 * 5.0 / (2 * math.pi * 0.019))
    # within the linear resampling's attenuation of a line six samples a period (0.91 here)
    assert twice.amplitude == pytest.approx(2e-3, rel=0.15)
    ev = Evidence("hand-made", FS, PLANT, OP, None, None, (once,), (), (), (twice,))
    gaps = line_gaps(ev)
    assert [g.quantity for g in gaps] == ["ripple (reel 2 twice per revolution)"]
    assert line_gaps(ev, once=False) == gaps  # a model's own once-per-revolution lines do not hide it
    (hint,) = [g.hint for g in hinted(SPEC, ev, gaps, "final")]
    assert hint.startswith("a line twice per revolution of reel 2")


def _steady_at(z: tuple[float, float], u_se: float = 1e-3) -> SteadyInput:
    """A steady record whose mean inputs are ``z`` standard errors off the model's trim."""
    u0 = steady_prediction(SPEC, OP)
    se = np.sqrt(u_se**2 + (STEADY_REL_FLOOR * u0) ** 2)
    return SteadyInput("run-07.csv", tuple(u0 + np.asarray(z) * se), (u_se, u_se), OP), se


def test_steady_inputs_off_the_trim_give_an_offset_gap_beyond_four_standard_errors():
    within, _ = _steady_at((2.0, -3.0))
    assert steady_gaps(SPEC, _evidence(steady=[within])) == []
    beyond, se = _steady_at((1.0, -5.0))
    gaps = steady_gaps(SPEC, _evidence(steady=[beyond]))
    assert [(g.channel, g.quantity, g.run) for g in gaps] == [("steady-input u2", "offset", "run-07.csv")]
    assert gaps[0].size == pytest.approx(-5.0 * se[1], rel=1e-9)


# ------------------------------------------------------------------------------------- compare


def test_misfit_is_the_rms_of_the_blocks_reduced_chi_squares():
    a = Assessment({"frf": 400.0, "steady": 2.0, "lines": 5.0}, {"frf": 100, "steady": 2, "lines": 0}, 0.0)
    assert a.misfit == pytest.approx(math.sqrt((4.0 + 1.0) / 2))  # a block without dof does not count
    assert Assessment({}, {}, 0.0).misfit == 0.0


def test_frf_block_chi_square_is_2_rHCr_with_4_dof_per_line(model_response):
    freqs, G = model_response
    data = G.copy()
    # u1->T off by exactly 2 of its standard errors on every line, u2->T right: 2 |r|^2/var = 8 per line
    data[:, 1, 0] += 2.0 * REL_SE * np.abs(G[:, 1, 0])
    a = assess(SPEC, _evidence(_frf(data, freqs, scale=G)))
    assert a.dof["frf"] == 4 * len(freqs)
    assert a.chi2["frf"] == pytest.approx(8.0 * len(freqs), rel=1e-6)
    assert a.chi2["frf_V"] == pytest.approx(0.0, abs=1e-6)
    # RMS over both u->T channels of |r|/|G_data|: 2e-3 on one, 0 on the other
    assert a.rel_rms_uT == pytest.approx(2 * REL_SE / math.sqrt(2), rel=2e-3)


def test_line_block_of_a_predicted_line_leaves_its_noise_and_of_an_unpredicted_one_all_its_power():
    n_points, floor = 1024, 1e-6
    peak = 40.0 * math.sqrt(floor)  # the line's DFT amplitude above the floor
    power = LINE_BINS * floor + peak**2
    line = OrderLine(0, 1, 60.0, power, floor, power / (LINE_BINS * floor), 2 * peak / n_points, n_points)
    unpredicted = assess(SPEC, _evidence(lines=[line]))
    assert unpredicted.chi2["lines"] == pytest.approx(2 * power / floor)
    assert unpredicted.dof["lines"] == 2 * LINE_BINS
    predicted = assess(ModelSpec(PLANT, line_amplitudes={(0, 1): 2 * peak / n_points}), _evidence(lines=[line]))
    assert predicted.chi2["lines"] == pytest.approx(2 * LINE_BINS)  # the noise floor's expectation: chi2 = dof


def test_steady_block_chi_square_is_the_sum_of_squared_standard_offsets():
    item, _ = _steady_at((2.0, -3.0))
    a = assess(SPEC, _evidence(steady=[item, item]))
    assert a.chi2["steady"] == pytest.approx(2 * (4.0 + 9.0), rel=1e-9)
    assert a.dof["steady"] == 4


# ------------------------------------------------------------------------------------ residual


@pytest.fixture(scope="module")
def model_records():
    """Two noise-injection records of the nominal model itself, 0.8 s each, speeds as an encoder
    measures them (the angle differenced over the previous sample)."""
    model = TransportModel()
    p = model.parameter_vector(PLANT)
    x0, u0 = trim(model, PLANT, OP, p)
    n = int(0.8 * FS)
    rng = np.random.default_rng(5)
    d = 0.02 * rng.standard_normal((2, n, 2))
    sims = Simulator(model, sample_time=1.0 / FS, compile=False).simulate_runs(np.array([x0, x0]), u0 + d, p)
    i1, i2 = model.state_names.index("theta1"), model.state_names.index("theta2")
    runs = []
    for k, s in enumerate(sims):
        th = s.x[:, [i1, i2]]
        omega = np.vstack([[OP.speed / OP.r1, OP.speed / OP.r2], np.diff(th[:n], axis=0) * FS])
        signals = {"u1": s.u[:, 0], "u2": s.u[:, 1], "omega1": omega[:, 0], "omega2": omega[:, 1],
                   "T": s.y[:, 1], "d1": d[k, :, 0], "d2": d[k, :, 1], "theta1": th[:n, 0], "theta2": th[:n, 1]}
        runs.append(Run(Path(f"run-{k:02d}.csv"), "noise_injection", OP.r1, OP.r2, s.t, signals))
    return runs


def test_a_record_of_the_model_itself_replays_to_a_zero_residual(model_records):
    res_T, res_V = replay_residuals(SPEC, model_records, FS)
    n_kept = len(model_records[0].t) - int(round(SKIP_S * FS))
    assert [len(e) for e in res_T] == [n_kept, n_kept]
    assert max(np.max(np.abs(e)) for e in res_T) < 1e-9 * OP.tension
    assert max(np.max(np.abs(e)) for e in res_V) < 1e-9 * OP.speed


def test_a_tension_sensor_reading_10_percent_high_puts_the_injection_into_the_residual(model_records):
    # the replayed tension misses 10 % of the response to the injection: the T residual follows
    # the injection (V is untouched)
    runs = [Run(r.file, r.kind, r.r1, r.r2, r.t, {**r.signals, "T": 1.1 * np.asarray(r.signals["T"])})
            for r in model_records]
    plant_like = Dataset(Path("hand-made"), "hand-made", FS, "", {}, {}, None, tuple(runs), PLANT)
    tests = residual_tests(SPEC, plant_like, FS, "M0")
    assert {c.channel: c.flagged for c in tests.channels} == {"u1->V": False, "u2->V": False,
                                                              "u1->T": True, "u2->T": True}
    assert tests.channel("u1->T").independence.p_value < 1e-3
    assert tests.channel("u1->T").whiteness.p_value < 1e-10  # 0.1 x the tension's response: coloured


def test_residual_tests_of_a_dataset_without_injection_say_why_they_are_empty(model_records):
    steady = [Run(r.file, "steady", r.r1, r.r2, r.t, r.signals) for r in model_records]
    tests = residual_tests(SPEC, Dataset(Path("x"), "x", FS, "", {}, {}, None, tuple(steady), PLANT), FS, "M0")
    assert tests.channels == () and tests.note == "no noise-injection run with the injected signals d1, d2"
    assert tests.channel("u1->T") is None


def test_independence_of_a_residual_equal_to_its_input_has_correlation_one_at_lag_zero():
    u = np.random.default_rng(2).standard_normal(2000)
    res = independence(u, u, lags=5)
    corr = dict(zip(res.lags, res.correlation))
    assert corr[0] == pytest.approx(1.0, abs=1e-12)
    assert max(abs(corr[t]) for t in corr if t != 0) < 0.1
    assert not res.passed


def test_a_chain_with_a_lag_far_below_the_sample_time_replays_with_the_substeps_it_needs(model_records):
    # a blind check's case (lab, --points, seed 1, case 15): the chain held an amplifier lag of 40 us,
    # and its replay at 500 Hz with the default 4 RK4 substeps diverged to a non-finite state
    spec = ModelSpec(PLANT, ("amplifier_lag",), {"amplifier_lag.tau": 40e-6})
    model, sim, vals, p = spec.replayer(FS)
    assert sim.substeps == 50  # a step of 2 ms / 50 = 40 us, the lag's time constant
    run = model_records[0]
    x0 = model.initial_state(PLANT, run.r1, run.r2, run.signals["omega1"][0], run.signals["omega2"][0],
                             run.signals["T"][0] / PLANT.K, vals)
    with pytest.raises(SolverError, match="diverged"):
        Simulator(model, sample_time=1.0 / FS, compile=False).simulate(x0, run.u, p)
    res_T, res_V = replay_residuals(spec, model_records, FS)
    # a 40 us lag on the torque the nominal records were made without: a residual of a few % of the
    # tension's swing, finite
    swing = np.std(run.signals["T"])
    assert all(np.all(np.isfinite(e)) for e in res_T + res_V)
    assert 0.005 * swing < max(np.max(np.abs(e)) for e in res_T) < 0.05 * swing


def test_a_replay_with_an_air_film_starts_at_the_measured_tension():
    """A blind check's case (lab, --combos, seed 1, case 8: an air film of K_eff 576 N/m and an
    eccentric reel 2): the replays started from the stretch T0/K, at a tension T0 K_eff/K (0.08 N of
    0.28 N), and the eccentricity came out 33 % low. The start's spring force is the measured
    tension now; the plain spring's start is T0/K as before, to the bit."""
    V, T0, K_eff = 5.0, 0.28, 575.7
    w1, w2 = V / OP.r1, V / OP.r2  # no stretch rate: the tension is the spring's force alone
    spec = ModelSpec(PLANT, ("air_entrainment",), {"air_entrainment.K_eff": K_eff})
    model, _, vals, p = spec.replayer(FS)
    x0 = model.initial_state(PLANT, OP.r1, OP.r2, w1, w2, T0 / PLANT.K, vals)
    assert float(model.tension(x0, np.zeros(2), p)) == pytest.approx(T0 * K_eff / PLANT.K, rel=1e-9)  # the old start
    x = start_state(model, PLANT, OP.r1, OP.r2, w1, w2, T0, vals, p)
    assert float(model.tension(x, np.zeros(2), p)) == pytest.approx(T0, rel=1e-9)
    S = model.state_names.index("S")
    assert x[S] == pytest.approx(T0 / K_eff, rel=1e-9)  # the film at 5 m/s, 0.28 N: the spring K_eff
    assert np.array_equal(np.delete(x, S), np.delete(x0, S))  # the film's state that of the measured tension
    nominal, _, nvals, np_ = SPEC.replayer(FS)
    run_x = start_state(nominal, PLANT, OP.r1, OP.r2, w1 * 1.01, w2, T0, nvals, np_)
    assert np.array_equal(run_x, nominal.initial_state(PLANT, OP.r1, OP.r2, w1 * 1.01, w2, T0 / PLANT.K, nvals))
