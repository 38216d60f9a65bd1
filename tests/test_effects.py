"""The effect library (issue 3, item 2): each effect, switched on alone, changes the data the way
its physics says; effects compose; bad input is refused naming what is wrong and what is valid."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import scipy.linalg

from tapeid.commands import _effects as effects_command
from tapeid.errors import ParameterError
from tapeid.model import (
    EFFECTS,
    NOMINAL_PARAMETERS,
    STATE_NAMES,
    OperatingPoint,
    PlantParameters,
    ReelEccentricity,
    Simulator,
    TransportModel,
    air_compliance_steady,
    air_spring_constant,
    build_effects,
    describe_effects,
    linearise,
    make_effects,
    min_substeps,
    parse_effect_option,
    reported_parameters,
    trim,
)

PLANT = PlantParameters()
OP = OperatingPoint(r1=13e-3, r2=19e-3, speed=5.0, tension=0.28)
F_HZ = np.linspace(1.0, 100.0, 397)
DT = 0.002


@pytest.fixture(scope="module")
def nominal():
    return linearise(TransportModel(), PLANT, OP)


def _lin(names, values=None, plant=PLANT, op=OP):
    return linearise(TransportModel(make_effects(names)), plant, op, values)


def _db(G):
    return 20 * np.log10(np.abs(G))


def _resonance_hz(lin):
    """Frequency [Hz] of the peak of |u2->T| (the tension resonance), on a 5 mHz grid."""
    f = np.linspace(5.0, 100.0, 19001)
    return float(f[np.argmax(np.abs(lin.response(f)[:, 1, 1]))])


def _steady(names, values=None, n=1500, op=OP, u=None):
    """Open-loop run from the trim with the trim input held, radii frozen (epsilon = 0, as in
    the paper's section II-C) so that the operating point is an equilibrium of the nominal model."""
    model = TransportModel(make_effects(names))
    p = model.parameter_vector(PLANT, values)
    p[NOMINAL_PARAMETERS.index("thickness")] = 0.0
    x0, u0 = trim(model, PLANT, op, p)
    u = np.tile(u0 if u is None else u, (n, 1))
    return Simulator(model, DT, compile=False).simulate(x0, u, p), u0


# ----------------------------------------------------------------------------- one effect alone

def test_transport_delay_phase_falls_linearly_and_magnitude_is_unchanged(nominal):
    tau = 0.004
    lin = _lin(["transport_delay"], {"transport_delay.tau": tau})
    assert lin.delay == tau
    G, G0 = lin.response(F_HZ), nominal.response(F_HZ)
    assert np.max(np.abs(_db(G) - _db(G0))) < 0.01
    for o in range(2):
        for i in range(2):
            extra = np.unwrap(np.angle(G[:, o, i] / G0[:, o, i])) * 180 / np.pi
            slope, _ = np.polyfit(F_HZ, extra, 1)
            assert slope == pytest.approx(-360 * tau, rel=0.02)
            assert np.max(np.abs(extra - slope * F_HZ)) < 1.0  # linear in f


@pytest.mark.parametrize("delay_samples", [3.0, 2.5])
def test_transport_delay_is_exact_on_the_held_input(delay_samples):
    """The delayed model equals the nominal one simulated at half the sample period with the input
    shifted by 2*tau/dt half-samples: the delay is exact, whole or fractional."""
    rng = np.random.default_rng(1)
    n = 200
    model0 = TransportModel()
    p0 = model0.parameter_vector(PLANT)
    x0, u0 = trim(model0, PLANT, OP, p0)
    u = u0 + 0.05 * rng.standard_normal((n, 2))
    u[:10] = u0
    model = TransportModel(make_effects(["transport_delay"]))
    p = model.parameter_vector(PLANT, {"transport_delay.tau": delay_samples * DT})
    y = Simulator(model, DT, substeps=4, compile=False).simulate(x0, u, p).y
    half = int(round(2 * delay_samples))
    u_fine = np.concatenate([np.tile(u[:1], (half, 1)), np.repeat(u, 2, axis=0)])[: 2 * n]
    # the same RK4 steps (dt/8 when the delay splits a sample, dt/4 when not) at half the period
    y_ref = Simulator(model0, DT / 2, substeps=4 if half % 2 else 2, compile=False).simulate(x0, u_fine, p0).y[::2]
    assert np.max(np.abs(y[:, 1] - y_ref[:, 1])) < 1e-9
    assert np.max(np.abs(y[:, 0] - y_ref[:, 0])) < 1e-9
    assert np.ptp(y[:, 1]) > 0.01  # the input did move the tension


def _noise_input(n=200, seed=1):
    model0 = TransportModel()
    p0 = model0.parameter_vector(PLANT)
    x0, u0 = trim(model0, PLANT, OP, p0)
    u = u0 + 0.05 * np.random.default_rng(seed).standard_normal((n, 2))
    u[:10] = u0
    return x0, u


@pytest.mark.parametrize("others", [[], ["transport_delay"]])
@pytest.mark.parametrize("delay_samples", [0.0, 1.0, 3.0])
def test_measurement_delay_shifts_the_tension_by_whole_samples_exactly(delay_samples, others):
    """tau = m samples: T_with[k] = T_without[k - m] bit for bit (T_without[0] before the record
    starts), V identical; alone and composed with an input delay of 2.5 samples."""
    x0, u = _noise_input()
    values = {"transport_delay.tau": 2.5 * DT} if others else {}
    base = TransportModel(make_effects(others))
    y0 = Simulator(base, DT, substeps=4, compile=False).simulate(x0, u, base.parameter_vector(PLANT, values)).y
    model = TransportModel(make_effects(others + ["measurement_delay"]))
    p = model.parameter_vector(PLANT, dict(values, **{"measurement_delay.tau": delay_samples * DT}))
    assert model.output_delay(p) == delay_samples * DT and model.input_delay(p) == values.get("transport_delay.tau", 0.0)
    y = Simulator(model, DT, substeps=4, compile=False).simulate(x0, u, p).y
    m = int(delay_samples)
    np.testing.assert_array_equal(y[:, 0], y0[:, 0])
    np.testing.assert_array_equal(y[m:, 1], y0[:len(u) - m, 1])
    np.testing.assert_array_equal(y[:m, 1], np.full(m, y0[0, 1]))
    assert np.ptp(y0[:, 1]) > 0.1  # the input did move the tension


@pytest.mark.parametrize("others", [[], ["transport_delay"]])
@pytest.mark.parametrize("delay_samples", [0.4, 1.25, 2.5])
def test_measurement_delay_is_exact_to_rk4_accuracy_for_a_fraction_of_a_sample(delay_samples, others):
    """A fractional tau: T_with[k] is the tension at k dt - tau of a reference at dt/20 (RK4 step
    dt/20), within what the dt/4 RK4 of the model without the delay itself misses of it (2.7e-6 N
    of 0.27 N peak to peak; the bound is 5e-6 N); V identical to the model without the delay."""
    x0, u = _noise_input()
    n, sub = len(u), 20
    tau_in = 0.004 if others else 0.0  # two whole samples: the dt/20 reference takes it exactly
    values = {"transport_delay.tau": tau_in} if others else {}
    base = TransportModel(make_effects(others))
    y0 = Simulator(base, DT, substeps=4, compile=False).simulate(x0, u, base.parameter_vector(PLANT, values)).y
    model = TransportModel(make_effects(others + ["measurement_delay"]))
    p = model.parameter_vector(PLANT, dict(values, **{"measurement_delay.tau": delay_samples * DT}))
    y = Simulator(model, DT, substeps=4, compile=False).simulate(x0, u, p).y
    np.testing.assert_array_equal(y[:, 0], y0[:, 0])
    nominal = TransportModel()
    u_fine = np.repeat(np.concatenate([np.tile(u[:1], (int(round(tau_in / DT)), 1)), u])[:n], sub, axis=0)
    T_fine = Simulator(nominal, DT / sub, substeps=1, compile=False).simulate(x0, u_fine, nominal.parameter_vector(PLANT)).y[:, 1]
    shift = int(round(delay_samples * sub))
    T_ref = np.concatenate([np.full(shift, T_fine[0]), T_fine])[:sub * n][::sub]  # T(k dt - tau)
    err = np.max(np.abs(y[:, 1] - T_ref))
    err_nominal = np.max(np.abs(y0[:, 1] - T_fine[::sub]))  # the RK4 error of the undelayed model
    assert err < 5e-6 and err < 1.5 * err_nominal, (err, err_nominal)
    # and it is not the undelayed tension: the shift is there
    assert np.max(np.abs(y[:, 1] - y0[:, 1])) > 100 * err


def _zoh(A, B, h):
    """``(exp(A h), int_0^h exp(A s) ds B)``: the zero-order-hold sample of ``dx = A x + B u`` over h."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * h, B * h
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def test_measurement_delay_matches_the_sampled_linear_model_on_T_only(nominal):
    """Sinusoids at 10, 30 and 70 Hz into u1 of the simulated open-loop plant with and without a
    measurement delay of 3.3 ms (1.65 samples): the extra u1->T phase is that of the linear model
    sampled with the hold and measured tau late, y_k = C x(k dt - tau) (within 0.01 deg; the
    sampled signal's phase is not exactly -360 f tau: the hold's images alias differently at the
    shifted instants, 0.95 deg off at 70 Hz), the |u1->T| ratio too (within 0.01 %), and V
    is the same to the last bit."""
    tau, n = 0.0033, 1500
    model0 = TransportModel()
    p0 = model0.parameter_vector(PLANT)
    p0[NOMINAL_PARAMETERS.index("thickness")] = 0.0  # radii frozen: the trim is an equilibrium
    x0, u0 = trim(model0, PLANT, OP, p0)
    model = TransportModel(make_effects(["measurement_delay"]))
    p = np.concatenate([p0, [tau]])
    m, b = divmod(tau / DT, 1.0)
    Phi, Gam = _zoh(nominal.A, nominal.B, DT)
    E_g, Gam_g = _zoh(nominal.A, nominal.B, (1 - b) * DT)
    t = np.arange(n) * DT
    k = slice(n // 2, n // 2 + 500)  # 1 s after the transient: a whole number of periods
    for f in (10.0, 30.0, 70.0):
        u = np.tile(u0, (n, 1))
        u[:, 0] += 0.01 * np.sin(2 * np.pi * f * t)
        y0 = Simulator(model0, DT, compile=False).simulate(x0, u, p0).y
        y = Simulator(model, DT, compile=False).simulate(x0, u, p).y
        np.testing.assert_array_equal(y[:, 0], y0[:, 0])
        phasor = lambda s: np.sum((s[k] - s[k].mean()) * np.exp(-2j * np.pi * f * t[k]))  # noqa: E731, B023
        ratio = phasor(y[:, 1]) / phasor(y0[:, 1])
        z = np.exp(2j * np.pi * f * DT)
        X = np.linalg.solve(z * np.eye(len(Phi)) - Phi, Gam[:, :1])
        H0 = nominal.C[1] @ X + nominal.D[1, 0]
        H = z ** -(m + 1) * (nominal.C[1] @ (E_g @ X + Gam_g[:, :1]) + nominal.D[1, 0])
        predicted = (H / H0).item()
        print(f"{f:g} Hz: simulated {np.degrees(np.angle(ratio)):.4f} deg x{abs(ratio):.5f}, sampled linear model "
              f"{np.degrees(np.angle(predicted)):.4f} deg x{abs(predicted):.5f}, -360 f tau = {-360 * f * tau:.2f} deg")
        assert np.degrees(np.angle(ratio / predicted)) == pytest.approx(0.0, abs=0.01), f
        assert abs(ratio) == pytest.approx(abs(predicted), rel=1e-4), f
        assert np.degrees(np.angle(predicted)) == pytest.approx(-360 * f * tau, abs=1.0), f


def test_sensor_lag_rolls_off_the_tension_only(nominal):
    tau = 0.006
    lin = _lin(["sensor_lag"], {"sensor_lag.tau": tau})
    G, G0 = lin.response(F_HZ), nominal.response(F_HZ)
    w = 2 * np.pi * F_HZ
    for i in range(2):
        ratio = np.abs(G[:, 1, i] / G0[:, 1, i])
        np.testing.assert_allclose(ratio, 1 / np.sqrt(1 + (w * tau) ** 2), rtol=1e-6)
        np.testing.assert_allclose(np.angle(G[:, 1, i] / G0[:, 1, i]), -np.arctan(w * tau), atol=1e-6)
        assert np.max(np.abs(_db(G[:, 0, i]) - _db(G0[:, 0, i]))) < 1e-6  # V channels unchanged
    assert 20 * np.log10(ratio[-1]) == pytest.approx(-11.82, abs=0.01)  # at 100 Hz: w tau = 3.77


def test_amplifier_lag_lags_all_four_channels(nominal):
    tau = 0.002
    lin = _lin(["amplifier_lag"], {"amplifier_lag.tau": tau})
    G, G0 = lin.response(F_HZ), nominal.response(F_HZ)
    lag = 1 / (1 + 2j * np.pi * F_HZ * tau)
    np.testing.assert_allclose(G / G0, np.broadcast_to(lag[:, None, None], G.shape), rtol=1e-6, atol=1e-9)
    # the trim torques are the steady commands Kt*u0
    np.testing.assert_allclose(lin.x0[-2:], PLANT.Kt * lin.u0, rtol=1e-12)


def _k_eff(speed, tension):
    c = float(air_compliance_steady(speed, tension, 1 / 438.0 - 1 / PLANT.K))
    k = 1 / (1 / PLANT.K + c)
    assert air_spring_constant(PLANT.K, 438.0, speed, tension) == pytest.approx(k, rel=1e-12)
    return k


def test_air_entrainment_lowers_the_resonance_to_what_K_eff_predicts(nominal):
    """With a film slow against the resonance (tau_air = 0.5 s) the tension resonance is that of
    the nominal model with K = K_eff(V, T) within 0.5 %; K_eff = 438 N/m at 5 m/s, 0.28 N and
    lower at higher speed, higher at higher tension, as the film law says."""
    model = TransportModel(make_effects(["air_entrainment"]))
    f_nominal = _resonance_hz(nominal)
    assert f_nominal == pytest.approx(46.1, abs=0.5)
    found = {}
    for speed, tension in [(5.0, 0.28), (2.5, 0.28), (7.0, 0.28), (5.0, 0.2), (5.0, 0.4)]:
        op = OperatingPoint(r1=13e-3, r2=19e-3, speed=speed, tension=tension)
        values = {"air_entrainment.K_eff": 438.0, "air_entrainment.tau_air": 0.5}
        f_air = _resonance_hz(linearise(model, PLANT, op, values))
        k = _k_eff(speed, tension)
        f_pred = _resonance_hz(linearise(TransportModel(), PLANT.with_values(K=k), op))
        assert f_air == pytest.approx(f_pred, rel=0.005)
        found[speed, tension] = f_air
    assert _k_eff(5.0, 0.28) == pytest.approx(438.0, rel=1e-12)
    assert air_spring_constant(PLANT.K, 438.0, 0.0, 0.28) == pytest.approx(PLANT.K, rel=1e-12)  # no film at rest
    assert found[5.0, 0.28] == pytest.approx(20.0, abs=0.3)  # sqrt(438/2010) * 46 Hz
    assert found[7.0, 0.28] < found[5.0, 0.28] < found[2.5, 0.28] < f_nominal
    assert found[5.0, 0.2] < found[5.0, 0.28] < found[5.0, 0.4]
    # the default fast film (0.05 s) follows the tension oscillation a little and stiffens by < 4 %
    f_fast = _resonance_hz(_lin(["air_entrainment"]))
    assert found[5.0, 0.28] < f_fast < 1.04 * found[5.0, 0.28]


def test_air_film_is_absent_at_rest_and_builds_up_to_its_steady_value():
    model = TransportModel(make_effects(["air_entrainment"]))
    at_rest = model.initial_state(PLANT, 13e-3, 19e-3, stretch=0.28 / PLANT.K)
    assert at_rest[-1] == 0.0
    x0, _ = trim(model, PLANT, OP, model.parameter_vector(PLANT))
    assert x0[-1] == pytest.approx(1 / 438.0 - 1 / PLANT.K, rel=1e-9)


@pytest.mark.parametrize("reel", [1, 2])
def test_reel_eccentricity_puts_a_tension_line_at_that_reels_rotation_frequency(reel):
    e = 5e-6
    values = {f"reel_eccentricity.{k}": v for k, v in ReelEccentricity.from_report(reel, e).items()}
    res, _ = _steady(["reel_eccentricity"], values)
    res0, _ = _steady([])  # the nominal model
    r = {1: OP.r1, 2: OP.r2}
    f_rot = {i: OP.speed / (2 * np.pi * r[i]) for i in (1, 2)}  # 61.2 Hz and 41.9 Hz

    def spectrum(y):
        T = y[500:, 1] - y[500:, 1].mean()  # the last 2 s, after the start transient
        w = np.hanning(len(T))
        return np.fft.rfftfreq(len(T), DT), np.abs(np.fft.rfft(T * w)) * 2 / w.sum()

    f, A = spectrum(res.y)
    _, A0 = spectrum(res0.y)
    at = {i: np.argmin(np.abs(f - f_rot[i])) for i in (1, 2)}
    assert abs(f[np.argmax(A)] - f_rot[reel]) <= f[1]  # the strongest line, within one bin
    line = A[at[reel] - 1: at[reel] + 2].max()
    assert 0.005 < line < 0.05  # of the order of K e = 0.01 N, lifted by the resonance
    assert A[at[3 - reel] - 1: at[3 - reel] + 2].max() < 1e-3 * line  # not at the other reel
    assert A0.max() < 1e-9  # no line without the effect


def test_coulomb_friction_raises_the_holding_torque_by_C():
    C = 4e-3
    model, model0 = TransportModel(make_effects(["coulomb_friction"])), TransportModel()
    for speed in (5.0, -5.0):
        op = OperatingPoint(r1=13e-3, r2=19e-3, speed=speed, tension=0.28)
        _, u = trim(model, PLANT, op, model.parameter_vector(PLANT, {"coulomb_friction.C": C}))
        _, u0 = trim(model0, PLANT, op)
        np.testing.assert_allclose(PLANT.Kt * (u - u0), np.sign(speed) * C, rtol=1e-9)
    # on data: the friction trim input holds 5 m/s; the nominal one lets the tape slow down
    held, u_c = _steady(["coulomb_friction"], {"coulomb_friction.C": C}, n=500)
    _, u_nom = trim(model0, PLANT, OP)
    slowed, _ = _steady(["coulomb_friction"], {"coulomb_friction.C": C}, n=500, u=u_nom)
    assert np.max(np.abs(held.y[:, 0] - 5.0)) < 1e-9
    assert slowed.y[-1, 0] < 5.0 - 0.1


def test_torque_mismatch_scales_the_u2_channels_by_the_ratio(nominal):
    ratio = 1.25
    lin = _lin(["torque_mismatch"], {"torque_mismatch.ratio": ratio})
    G, G0 = lin.response(F_HZ), nominal.response(F_HZ)
    np.testing.assert_allclose(G[:, :, 1], ratio * G0[:, :, 1], rtol=1e-9)
    np.testing.assert_allclose(G[:, :, 0], G0[:, :, 0], rtol=1e-9)
    assert lin.u0[1] == pytest.approx(nominal.u0[1] / ratio, rel=1e-12)
    assert lin.u0[0] == pytest.approx(nominal.u0[0], rel=1e-12)


@pytest.mark.parametrize("name", list(EFFECTS))
def test_trim_gives_consistent_effect_states(name):
    """At the trim every effect state is steady, the measured tension is the operating tension (the
    loop holds the reading), the true one too but for a miscalibrated sensor, and the reels do not
    accelerate."""
    model = TransportModel(make_effects([name]))
    p = model.parameter_vector(PLANT)
    x0, u0 = trim(model, PLANT, OP, p)
    xdot = np.asarray(model.ode(x0, u0, p)).ravel()
    true = 0.28 / 1.05 if name == "sensor_gain" else 0.28  # the default gain 1.05, offset 0
    assert float(model.tension(x0, u0, p)) == pytest.approx(true, abs=1e-12)
    assert np.max(np.abs(xdot[3:5])) < 1e-8
    assert np.max(np.abs(xdot[len(STATE_NAMES):]), initial=0.0) < 1e-10
    assert float(model.output(x0, u0, p)[1]) == pytest.approx(0.28, abs=1e-12)


def test_sensor_gain_scales_the_tension_rows_only_and_the_offset_is_no_response(nominal):
    # measured T = gain T + offset: u1->T and u2->T scaled by the gain, V untouched (the witness)
    values = {"sensor_gain.gain": 1.06, "sensor_gain.offset": 0.01}
    G = _lin(["sensor_gain"], values).response(F_HZ)
    # at the true tension the reading 0.28 N implies: (0.28 - 0.01)/1.06
    G0 = _lin([], op=OperatingPoint(OP.r1, OP.r2, OP.speed, 0.27 / 1.06)).response(F_HZ)
    np.testing.assert_allclose(G[:, 1, :], 1.06 * G0[:, 1, :], rtol=1e-9)
    np.testing.assert_allclose(G[:, 0, :], G0[:, 0, :], rtol=1e-9)
    # and the true operating tension hardly moves the response (the offset is invisible to it)
    np.testing.assert_allclose(G0, nominal.response(F_HZ), rtol=1e-3)
    # a closed loop holds the reading: the simulated reading of the trimmed state is the operating tension
    model = TransportModel(make_effects(["sensor_gain"]))
    p = model.parameter_vector(PLANT, values)
    x0, u0 = trim(model, PLANT, OP, p)
    assert float(model.output(x0, u0, p)[1]) == pytest.approx(0.28, abs=1e-12)
    assert float(model.tension(x0, u0, p)) == pytest.approx(0.27 / 1.06, abs=1e-12)


# ----------------------------------------------------------------------------- composition

def test_effects_compose_and_their_order_does_not_matter(nominal):
    values = {"transport_delay.tau": 0.003, "sensor_lag.tau": 0.004, "amplifier_lag.tau": 0.001}
    lin = _lin(["transport_delay", "sensor_lag", "amplifier_lag"], values)
    lin_b = _lin(["amplifier_lag", "transport_delay", "sensor_lag"], values)
    assert lin.state_names == lin_b.state_names
    np.testing.assert_array_equal(lin.A, lin_b.A)
    s = 2j * np.pi * F_HZ
    expected = nominal.response(F_HZ) * (np.exp(-s * 0.003) / (1 + s * 0.001))[:, None, None]
    expected[:, 1, :] /= (1 + s * 0.004)[:, None]
    np.testing.assert_allclose(lin.response(F_HZ), expected, rtol=1e-6, atol=1e-12)


def test_many_effects_at_once_simulate_and_linearise():
    effects, values = build_effects(["air_entrainment:K_eff=600", "coulomb_friction:C=0.002",
                                     "reel_eccentricity:reel=2,e=2e-6", "torque_mismatch:ratio=0.9",
                                     "amplifier_lag", "sensor_lag:tau=0.002", "transport_delay:tau=0.003"])
    model = TransportModel(effects)
    lin = linearise(model, PLANT, OP, values)
    assert lin.delay == 0.003
    assert np.all(np.isfinite(lin.response(F_HZ)))
    p = model.parameter_vector(PLANT, values)
    x0, u0 = trim(model, PLANT, OP, p)
    res = Simulator(model, DT, substeps=min_substeps(model, p), compile=False).simulate(x0, np.tile(u0, (300, 1)), p)
    assert np.all(np.isfinite(res.y))
    assert np.all(res.y[:, 1] > 0.1) and np.all(res.y[:, 1] < 0.6)
    assert reported_parameters(model, p) == {
        "air_entrainment": {"K_eff": 600.0}, "amplifier_lag": {"tau": 0.001},
        "coulomb_friction": {"C": 0.002}, "reel_eccentricity": {"reel": 2, "e": 2e-6},
        "sensor_lag": {"tau": 0.002}, "torque_mismatch": {"ratio": 0.9}, "transport_delay": {"tau": 0.003},
    }


def test_fast_lags_get_enough_substeps():
    model = TransportModel(make_effects(["sensor_lag", "amplifier_lag"]))
    p = model.parameter_vector(PLANT, {"sensor_lag.tau": 1e-4, "amplifier_lag.tau": 1e-3})
    assert min_substeps(model, p) == 20
    assert min_substeps(TransportModel(), TransportModel().parameter_vector(PLANT)) == 4


# ----------------------------------------------------------------------------- registry and bad input

def test_options_parse_to_effect_parameters():
    assert parse_effect_option("sensor_lag:tau=0.003") == ("sensor_lag", {"tau": 0.003})
    assert parse_effect_option(" transport_delay ") == ("transport_delay", {})
    assert parse_effect_option("reel_eccentricity:reel=1,e=1e-5") == ("reel_eccentricity", {"e1": 1e-5, "e2": 0.0})
    effects, values = build_effects(["torque_mismatch:ratio=1.2", "sensor_lag"])
    assert [e.name for e in effects] == ["torque_mismatch", "sensor_lag"]
    assert values == {"torque_mismatch.ratio": 1.2}


@pytest.mark.parametrize("option, words", [
    ("viscous_drag:tau=1", ["viscous_drag", "air_entrainment", "torque_mismatch"]),
    ("sensor_lag:tau=5", ["sensor_lag", "tau", "5", "0.0001", "0.2"]),
    ("sensor_lag:tau=-0.001", ["sensor_lag", "tau", "-0.001"]),
    ("sensor_lag:gain=2", ["sensor_lag", "gain", "valid parameters are tau"]),
    ("sensor_lag:tau", ["'tau'", "param=value"]),
    ("sensor_lag:tau=fast", ["sensor_lag", "tau", "fast", "not a number"]),
    ("sensor_lag:tau=nan", ["sensor_lag", "tau", "nan"]),
    ("sensor_lag:tau=0.001,tau=0.002", ["tau", "twice"]),
    ("reel_eccentricity:reel=3,e=1e-5", ["reel", "3", "1 and 2"]),
    ("reel_eccentricity:e=1e-5", ["reel", "together"]),
    ("torque_mismatch:ratio=0", ["torque_mismatch", "ratio", "0.5", "2"]),
])
def test_bad_effect_options_are_refused_naming_what_is_valid(option, words):
    with pytest.raises(ParameterError) as info:
        parse_effect_option(option)
    for word in words:
        assert word in str(info.value)


def test_unknown_or_repeated_effects_and_bad_values_are_refused():
    with pytest.raises(ParameterError, match="unknown effect 'friction'.*coulomb_friction"):
        make_effects(["friction"])
    with pytest.raises(ParameterError, match="once"):
        make_effects(["sensor_lag", "sensor_lag"])
    model = TransportModel(make_effects(["coulomb_friction"]))
    with pytest.raises(ParameterError, match=r"coulomb_friction.*'C' = 0\.1.*\[0, 0\.05\] N m"):
        model.parameter_vector(PLANT, {"coulomb_friction.C": 0.1})
    with pytest.raises(ParameterError, match="unknown effect parameter.*sensor_lag.tau.*coulomb_friction.C"):
        model.parameter_vector(PLANT, {"sensor_lag.tau": 0.01})


def test_describe_effects_lists_every_parameter_with_unit_and_range():
    rows = describe_effects()
    assert {r.name for r in rows} == set(EFFECTS) == {
        "air_entrainment", "transport_delay", "measurement_delay", "sensor_lag", "amplifier_lag",
        "coulomb_friction", "reel_eccentricity", "torque_mismatch", "sensor_gain"}
    by_key = {(r.name, r.parameter): r for r in rows}
    assert by_key["air_entrainment", "K_eff"].unit == "N/m"
    assert by_key["coulomb_friction", "C"].unit == "N m"
    assert by_key["reel_eccentricity", "e1"].unit == "m"
    for r in rows:
        assert r.lower <= r.default <= r.upper and r.lower < r.upper and r.unit and r.description
    for name, cls in EFFECTS.items():  # the spec's reported parameters
        assert cls.reported == {"air_entrainment": ("K_eff",), "transport_delay": ("tau",),
                                "measurement_delay": ("tau",), "sensor_lag": ("tau",),
                                "amplifier_lag": ("tau",), "coulomb_friction": ("C",),
                                "reel_eccentricity": ("reel", "e"), "torque_mismatch": ("ratio",),
                                "sensor_gain": ("gain", "offset")}[name]


def test_lab_effects_command_prints_the_table(capsys):
    parser = argparse.ArgumentParser(prog="tapeid lab")
    effects_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["effects", "--json"])
    assert args.func(args) == 0
    table = json.loads(capsys.readouterr().out)
    assert [e["name"] for e in table] == list(EFFECTS)
    delay = next(e for e in table if e["name"] == "transport_delay")
    assert delay["reported"] == ["tau"]
    assert delay["parameters"] == [{"name": "tau", "unit": "s", "default": 0.005, "lower": 0.0, "upper": 0.05,
                                    "description": "input delay"}]
    args = parser.parse_args(["effects"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "K_eff" in text and "N/m" in text and "reel=1|2" in text
    assert len(text.splitlines()) == 1 + len(EFFECTS) + len(describe_effects()) + 2
