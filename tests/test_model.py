"""The one CasADi model: parameters, linearisation against the paper's closed form, tension mode, Figs. 3 and 5."""

import numpy as np
import pytest

from tapeid.errors import ParameterError
from tapeid.model import (
    OperatingPoint,
    PlantParameters,
    closed_form_reduced,
    decoupling_matrix,
    describe,
    linearise,
    reduce_to_paper_state,
    simulated_frequency_response,
    trim,
)


def relative_difference(M, ref):
    """Elementwise |M - ref| / |ref|, with entries that are zero in ``ref`` judged against the matrix scale."""
    scale = np.where(ref != 0, np.abs(ref), np.abs(ref).max())
    return np.max(np.abs(M - ref) / scale)


@pytest.mark.parametrize("r1, r2", [(10.0e-3, 21.0e-3), (16.0e-3, 16.1e-3), (21.0e-3, 10.2e-3)])
def test_casadi_linearisation_equals_closed_form(transport_model, r1, r2):
    """Eqs. (14)-(16) by hand and the CasADi Jacobians agree to 1e-9 (reel 1 nearly empty, mid, nearly full)."""
    plant = PlantParameters.table_ii()
    lin = reduce_to_paper_state(transport_model, plant, OperatingPoint(r1=r1, r2=r2, speed=5.0, tension=0.28))
    A, B, C = closed_form_reduced(plant, r1, r2)
    assert relative_difference(lin.A, A) < 1e-9
    assert relative_difference(lin.B, B) < 1e-9
    assert relative_difference(lin.C, C) < 1e-9
    assert np.all(lin.D == 0)


def test_tension_mode_matches_the_paper(transport_model):
    """At r1 = 13 mm, r2 = 19 mm: poles at 46.5 Hz, |u2->T| peak at 46.0 Hz, 65 deg lag (section III)."""
    summary = describe(PlantParameters.table_ii(), OperatingPoint())
    mode = summary.linear.poles[np.argmax(summary.linear.poles.imag)]
    assert mode.imag / (2 * np.pi) == pytest.approx(46.5, abs=0.3)
    assert summary.peak_hz == pytest.approx(46.0, abs=0.5)
    lags = {c.channel: c.lag_deg for c in summary.channels}
    assert lags["u1->T"] == pytest.approx(65.0, abs=3.0)
    assert lags["u2->T"] == pytest.approx(65.0, abs=3.0)
    # "the model predicts about 47 Hz": the natural frequency of the pair
    assert summary.tension_pole_hz == pytest.approx(47.2, abs=0.3)
    assert 0.1 < summary.tension_pole_damping < 0.25


def test_full_model_agrees_with_reduced_above_a_few_hertz(transport_model):
    """The epsilon terms matter only near DC: the full 7-state linearisation equals the reduced one within 0.1 dB above 5 Hz."""
    plant, op = PlantParameters(), OperatingPoint()
    full = linearise(transport_model, plant, op)
    red = reduce_to_paper_state(transport_model, plant, op)
    assert full.A.shape == (7, 7) and full.B.shape == (7, 2) and full.C.shape == (2, 7)
    f = np.geomspace(5, 200, 50)
    ratio = full.response(f) / red.response(f)
    assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 0.1
    assert np.max(np.abs(np.angle(ratio, deg=True))) < 1.0


def test_fig3_linear_model_matches_nonlinear_simulation(transport_model):
    """Fig. 3: small sines on the nonlinear model around 5 m/s, 0.28 N agree with the linear model within 1 dB and
    5 deg, 1-100 Hz."""
    plant = PlantParameters()
    op = OperatingPoint(r1=16e-3, r2=16.2e-3)
    f, G_sim = simulated_frequency_response(transport_model, plant, op, np.geomspace(1, 100, 12))
    G_lin = reduce_to_paper_state(transport_model, plant, op).response(f)
    ratio = G_sim / G_lin
    assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 1.0
    assert np.max(np.abs(np.angle(ratio, deg=True))) < 5.0


def test_fig5_decoupling_at_equal_packs(transport_model):
    """Fig. 5: at equal radii the off-diagonal entries of G*De are at least 40 dB below the diagonal above 10 Hz."""
    plant = PlantParameters()
    r = 15.5e-3
    lin = linearise(transport_model, plant, OperatingPoint(r1=r, r2=r))
    f = np.geomspace(10, 250, 200)
    GD = lin.response(f) @ decoupling_matrix(transport_model, plant, r, r)
    # Compare within each output row, where the units agree: v_i->V vs t_i->V and t_i->T vs v_i->T.
    v_row = 20 * np.log10(np.abs(GD[:, 0, 1]) / np.abs(GD[:, 0, 0]))
    t_row = 20 * np.log10(np.abs(GD[:, 1, 0]) / np.abs(GD[:, 1, 1]))
    assert np.max(v_row) < -40 and np.max(t_row) < -40


def test_decoupling_breaks_down_at_low_frequency_when_radii_differ(transport_model):
    """Fig. 5: with reel 1 empty the v_i->T coupling is no longer negligible at low frequency."""
    plant = PlantParameters()
    r1, r2 = 10e-3, 21e-3
    lin = linearise(transport_model, plant, OperatingPoint(r1=r1, r2=r2))
    GD = lin.response(np.array([1.0])) @ decoupling_matrix(transport_model, plant, r1, r2)
    assert 20 * np.log10(abs(GD[0, 1, 0]) / abs(GD[0, 1, 1])) > -20


def test_decoupling_matrix_is_eq19(transport_model):
    plant = PlantParameters()
    De = decoupling_matrix(transport_model, plant, 12e-3, 20e-3)
    def J(r):
        return plant.J_m + plant.K_J * (r**4 - plant.r_inner**4)  # eq. (3)

    a = 20e-3 * J(12e-3) / (12e-3 * J(20e-3))
    np.testing.assert_allclose(De, [[a, -a], [1, 1]], rtol=1e-12)


def test_trim_holds_the_operating_point(transport_model):
    plant, op = PlantParameters(), OperatingPoint(r1=12e-3, r2=20e-3, speed=-3.0, tension=0.4)
    p = transport_model.parameter_vector(plant)
    x0, u0 = trim(transport_model, plant, op, p)
    xdot = np.asarray(transport_model.ode(x0, u0, p)).ravel()
    y = np.asarray(transport_model.output(x0, u0, p)).ravel()
    assert y == pytest.approx([-3.0, 0.4], rel=1e-12)
    assert np.abs(xdot[3:5]).max() < 1e-9  # steady omegas


# ------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize("key, value", [("K", -5.0), ("D", 0.0), ("J_m", "heavy"), ("beta", float("nan"))])
def test_bad_plant_value_is_refused_naming_key_value_and_range(key, value):
    with pytest.raises(ParameterError) as err:
        PlantParameters.from_table({key: value}, source="data/x/dataset.toml [plant]")
    msg = str(err.value)
    assert key in msg and repr(value) in msg and "dataset.toml" in msg
    assert "[" in msg and "]" in msg  # the allowed range


def test_unknown_plant_key_is_refused():
    with pytest.raises(ParameterError, match="unknown key.*'Kt1'.*valid keys"):
        PlantParameters.from_table({"Kt1": 0.02})


def test_hub_larger_than_full_reel_is_refused():
    with pytest.raises(ParameterError, match="r_outer"):
        PlantParameters.from_table({"r_inner": 0.03})


def test_missing_keys_take_table_ii_and_K_follows_the_tape():
    plant = PlantParameters.from_table({"span": 0.66})
    assert plant.D == 2.0 and plant.J_m == 103.5e-7
    assert plant.K == pytest.approx(8.29e9 * 10e-6 * 8e-3 / 0.66)
    assert PlantParameters.from_table({"K": 1500.0}).K == 1500.0


@pytest.mark.parametrize("op, key", [
    (OperatingPoint(r1=0.005), "r1"),
    (OperatingPoint(r2=0.03), "r2"),
    (OperatingPoint(tension=-0.1), "tension"),
    (OperatingPoint(tension=0.0), "tension"),
])
def test_bad_operating_point_is_refused(op, key):
    with pytest.raises(ParameterError, match=f"'{key}'"):
        op.validated(PlantParameters())
