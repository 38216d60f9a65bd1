"""Fixed-step simulation: accuracy against CVODES, slack, batching and bad input."""

import numpy as np
import pytest

from tapeid.errors import ParameterError
from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, make_effects, simulate_reference, trim

DT = 0.002


@pytest.fixture(scope="module")
def simulator(transport_model):
    return Simulator(transport_model, sample_time=DT, substeps=4)


def startup_inputs(transport_model, plant, n):
    """Open-loop start-up: from the input that holds 0.28 N at rest to the trim input of 5 m/s, by a raised cosine over 0.3 s."""
    p = transport_model.parameter_vector(plant)
    r1, r2 = 13e-3, 19e-3
    u_rest = np.array([-0.28 * r1 / plant.Kt, 0.28 * r2 / plant.Kt])  # tension torque balanced, eqs. (6)-(7)
    _, u_run = trim(transport_model, plant, OperatingPoint(r1, r2, 5.0, 0.28), p)
    t = np.arange(n) * DT
    blend = 0.5 * (1 - np.cos(np.pi * np.clip(t / 0.3, 0, 1)))
    u = u_rest + blend[:, None] * (u_run - u_rest)
    x0 = transport_model.initial_state(plant, r1, r2, stretch=0.28 / plant.K)
    return x0, u, p


def test_fixed_step_matches_cvodes_on_a_2s_startup(transport_model, simulator):
    plant = PlantParameters()
    x0, u, p = startup_inputs(transport_model, plant, 1000)
    fixed = simulator.simulate(x0, u, p)
    ref = simulate_reference(transport_model, x0, u, p, sample_time=DT)
    assert fixed.y[-1, 0] > 4.0  # it did start up
    assert fixed.y[:, 1].min() > 0  # and stayed taut: the comparison is not across a kink
    err = np.max(np.abs(fixed.y - ref.y), axis=0) / np.max(np.abs(ref.y), axis=0)
    assert np.all(err < 1e-4), err
    err_x = np.max(np.abs(fixed.x - ref.x), axis=0) / np.maximum(np.max(np.abs(ref.x), axis=0), 1e-12)
    assert np.max(err_x[:5]) < 1e-4


def test_slack_gives_zero_tension_never_negative(transport_model, simulator):
    """Reel 2 driven backwards while reel 1 holds: the tape goes slack, T = 0, and the integration goes on."""
    plant = PlantParameters()
    p = transport_model.parameter_vector(plant)
    r1, r2 = 13e-3, 19e-3
    x0 = transport_model.initial_state(plant, r1, r2, stretch=0.28 / plant.K)
    n = 500
    u = np.empty((n, 2))
    u[:, 0] = -0.28 * r1 / plant.Kt  # reel 1 holds against the tension it had
    u[:, 1] = -1.0  # reel 2 unwinds
    res = simulator.simulate(x0, u, p)
    T = res.y[:, 1]
    assert np.all(np.isfinite(res.x))
    assert T.min() == 0.0  # exactly zero when slack, not a small negative number
    slack = T == 0.0
    assert slack.sum() > 0.5 * n  # most of the run is slack
    assert res.state("S")[-1] < 0  # the tape has more length than the span: stretch negative
    assert res.state("omega2")[-1] < 0  # reel 2 kept running backwards


def test_runs_are_simulated_together_and_match_one_by_one(transport_model, simulator):
    plant = PlantParameters()
    p = transport_model.parameter_vector(plant)
    x0, u0 = trim(transport_model, plant, OperatingPoint(), p)
    rng = np.random.default_rng(3)
    us = u0 + 0.05 * rng.standard_normal((3, 256, 2))
    together = simulator.simulate_runs(np.repeat(x0[None], 3, axis=0), us, p)
    alone = simulator.simulate(x0, us[2], p)
    np.testing.assert_allclose(together[2].y, alone.y, rtol=1e-12, atol=1e-14)
    assert not np.allclose(together[0].y, together[1].y)


def test_compiled_and_virtual_machine_agree(transport_model, simulator):
    plant = PlantParameters()
    x0, u, p = startup_inputs(transport_model, plant, 200)
    vm = Simulator(transport_model, sample_time=DT, substeps=4, compile=False)
    np.testing.assert_allclose(simulator.simulate(x0, u, p).y, vm.simulate(x0, u, p).y, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("effects", [(), ("transport_delay", "sensor_lag"), ("measurement_delay",)])
def test_a_compiled_sample_gives_the_virtual_machines_numbers_bit_for_bit(effects):
    """``compile="sample"`` (the diagnosis's replays): the one sample in C, chained by CasADi's VM,
    gives exactly the VM's states and outputs, an input delay's split and an output delay included."""
    plant = PlantParameters()
    m = TransportModel(make_effects(list(effects)))
    values = {"transport_delay.tau": 0.0033, "sensor_lag.tau": 0.006, "measurement_delay.tau": 0.0031}
    p = m.parameter_vector(plant, {k: v for k, v in values.items() if k.partition(".")[0] in effects})
    x0, u0 = trim(m, plant, OperatingPoint(), p)
    us = u0 + 0.05 * np.random.default_rng(5).standard_normal((2, 300, 2))
    vm = Simulator(m, sample_time=DT, substeps=4, compile=False).simulate_runs(np.repeat(x0[None], 2, axis=0), us, p)
    sample = Simulator(m, sample_time=DT, substeps=4, compile="sample")
    got = sample.simulate_runs(np.repeat(x0[None], 2, axis=0), us, p)
    for a, b in zip(vm, got):
        assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)
    assert not np.array_equal(got[0].y, got[1].y)
    assert float(np.ptp(got[0].y[:, 1])) > 1e-3  # the inputs moved the tension: a real comparison
    with pytest.raises(ParameterError, match="compile = 'yes'"):
        Simulator(m, sample_time=DT, compile="yes")


def test_bad_simulation_input_is_refused(transport_model, simulator):
    plant = PlantParameters()
    p = transport_model.parameter_vector(plant)
    x0 = transport_model.initial_state(plant, 13e-3, 19e-3)
    with pytest.raises(ParameterError, match="NaN"):
        simulator.simulate(x0, np.full((10, 2), np.nan), p)
    with pytest.raises(ParameterError, match="shape"):
        simulator.simulate(x0, np.zeros((10, 3)), p)
    with pytest.raises(ParameterError, match="sample_time"):
        Simulator(transport_model, sample_time=-1.0)
    with pytest.raises(ParameterError, match="r1"):
        transport_model.initial_state(plant, 0.05, 19e-3)


def _assert_matches_central_differences(sim, m, x0, u, p, dY, names):
    """dY[:, :, j] against central differences of whole simulations in state j (relative 1e-5)."""
    for name in names:
        j = m.state_names.index(name)
        h = 1e-6 * max(1.0, abs(x0[j]))
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        fd = (sim.simulate(xp, u, p).y - sim.simulate(xm, u, p).y) / (2 * h)
        assert np.max(np.abs(fd - dY[:, :, j])) < 1e-5 * np.max(np.abs(fd)), name


def _checked_sensitivity(effects, values, states, substeps=4):
    """The output sensitivity to x0 of the Table II plant with ``effects`` (parameters ``values``)
    over 300 samples of inputs about the trim, checked against central differences in ``states``:
    ``(model, p, simulator, x0, u, dY)``."""
    m = TransportModel(make_effects(effects))
    plant = PlantParameters.table_ii()
    p = m.parameter_vector(plant, values)
    x0, u0 = trim(m, plant, OperatingPoint(), p)
    u = u0 + 0.05 * np.random.default_rng(0).standard_normal((300, 2))
    sim = Simulator(m, DT, substeps, compile=False)
    dY = sim.output_sensitivity(x0, u, p)
    assert dY.shape == (300, 2, m.n_states)
    _assert_matches_central_differences(sim, m, x0, u, p, dY, states)
    return m, p, sim, x0, u, dY


def test_output_sensitivity_to_the_initial_state_is_exact():
    """The forward sensitivities of the outputs to x0 (through the same RK4 sample, the input
    delay split included) agree with central differences of whole simulations, for the states the
    outputs depend on linearly (S, omega1) and nonlinearly (the air film's compliance)."""
    _checked_sensitivity(["air_entrainment", "transport_delay"],
                         {"air_entrainment.K_eff": 600.0, "air_entrainment.tau_air": 0.5, "transport_delay.tau": 0.003},
                         ("S", "omega1", "air_entrainment.compliance"))


def test_output_sensitivity_with_a_measurement_delay_is_exact():
    """With a measurement delay of 1.65 samples on top of an input delay of 1.5 samples, the
    sensitivities still agree with central differences of whole simulations (relative 1e-5), and
    the T rows are the undelayed model's shifted: a delay of whole samples (2) gives exactly
    the undelayed rows two samples later (the first sample's rows before)."""
    plant = PlantParameters.table_ii()
    m, p, sim, x0, u, _ = _checked_sensitivity(["measurement_delay", "transport_delay"],
                                                {"measurement_delay.tau": 0.0033, "transport_delay.tau": 0.003},
                                                ("S", "omega1", "omega2"))
    base = TransportModel(make_effects(["transport_delay"]))
    p_base = base.parameter_vector(plant, {"transport_delay.tau": 0.003})
    dY0 = Simulator(base, DT, 4, compile=False).output_sensitivity(x0, u, p_base)
    p[m.parameter_names.index("measurement_delay.tau")] = 2 * DT
    dY2 = sim.output_sensitivity(x0, u, p)
    np.testing.assert_array_equal(dY2[:, 0], dY0[:, 0])
    np.testing.assert_array_equal(dY2[2:, 1], dY0[:-2, 1])
    np.testing.assert_array_equal(dY2[:2, 1], dY0[[0, 0], 1])


def test_output_sensitivity_over_many_substeps_is_the_chained_substep_and_exact():
    """The sensitivity sample chains one substep's sensitivity (its C does not grow with the
    substeps: 50 substeps of one flat expression took minutes to compile); with 12 substeps, an
    input delay of 1.5 samples and a measurement delay of 1.65 samples, it agrees with central
    differences of whole simulations (relative 1e-5)."""
    _checked_sensitivity(["measurement_delay", "transport_delay", "amplifier_lag"],
                         {"measurement_delay.tau": 0.0033, "transport_delay.tau": 0.003, "amplifier_lag.tau": 3e-4},
                         ("S", "omega1", "omega2"), substeps=12)
    _checked_sensitivity(["air_entrainment"], {"air_entrainment.K_eff": 600.0, "air_entrainment.tau_air": 0.5},
                         ("S", "air_entrainment.compliance"), substeps=12)


def test_measurement_delay_runs_together_match_one_by_one_and_the_reference_refuses_it():
    plant = PlantParameters()
    m = TransportModel(make_effects(["measurement_delay"]))
    p = m.parameter_vector(plant, {"measurement_delay.tau": 0.0031})
    x0, u0 = trim(m, plant, OperatingPoint(), p)
    us = u0 + 0.05 * np.random.default_rng(3).standard_normal((3, 256, 2))
    sim = Simulator(m, sample_time=DT, substeps=4)  # compiled
    together = sim.simulate_runs(np.repeat(x0[None], 3, axis=0), us, p)
    alone = Simulator(m, sample_time=DT, substeps=4, compile=False).simulate(x0, us[2], p)
    np.testing.assert_allclose(together[2].y, alone.y, rtol=1e-12, atol=1e-14)
    assert not np.allclose(together[0].y, together[1].y)
    assert sim.output_delay_split(p) == (1, pytest.approx(0.55))
    with pytest.raises(ParameterError, match="output-delay.*measurement_delay"):
        simulate_reference(m, x0, us[0], p)
    with pytest.raises(ParameterError, match="no output delay"):
        Simulator(TransportModel(), DT).measured_record_function(10)
