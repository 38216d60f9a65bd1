"""Objects a Python user can work with (issue 25, item 5): short reprs, `FitResult.to_control()`,
a `LinearModel` response that cannot be taken for python-control's, and no delay dropped silently."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import PAPER_FIT_JSON, PAPER_STARTUP

from tapeid.data import load_dataset
from tapeid.diagnose import diagnose
from tapeid.errors import ParameterError
from tapeid.ident import DEFAULT_BAND_HZ, Adequacy, FitResult

#: The repr of the stored paper-fig4 fit (tests/data/fit-paper-fig4.json): the values in ms and
#: N/m with the digits their errors support, the structure, the chi-square figure, the mode.
GOLDEN_FIT = """\
FitResult: frequency-domain ML fit (IPOPT) of the exact sampled-data model at 500 Hz; solver: Solve_Succeeded
  structure: amplifier_lag + sensor_lag + transport_delay
  operating point: r1 = 12.22 mm, r2 = 19.50 mm, 5 m/s, 0.28 N
  parameter          value       std. error  unit
  K                    590.57    ± 0.26      N/m
  D                      1.9842  ± 0.0014    N s/m
  tau                    2.017   ± 0.005     ms
  sensor_lag.tau         5.982   ± 0.006     ms
  amplifier_lag.tau      2.975   ± 0.008     ms
  2 cost/dof = 1.08 (ML cost 1304.9 on 2419 degrees of freedom; 1 when the model is right)
  tension mode 21.9 Hz, u1->T lags its 0.1 Hz phase by 128.5° there
  .params, .standard_errors, .covariance; .to_control() (python-control), .to_json()"""


@pytest.fixture(scope="module")
def stored_fit():
    return FitResult.from_json(json.loads(PAPER_FIT_JSON.read_text()))


def test_the_fit_prints_its_parameter_table_in_engineering_units(stored_fit):
    assert repr(stored_fit) == GOLDEN_FIT
    assert str(stored_fit) == GOLDEN_FIT and stored_fit.summary() == GOLDEN_FIT


def test_to_control_is_the_fitted_frequency_response_on_the_fitted_band_delays_included(paper_plant):
    """paper-fig4: the exact discrete StateSpace at 500 Hz equals fit.frequency_response (the
    sampled-data response the fit compared with the data) within 1e-9 relative over 2-150 Hz."""
    fit = paper_plant.fit
    f = paper_plant.frf.freqs_hz
    f = f[(f >= DEFAULT_BAND_HZ[0]) & (f <= DEFAULT_BAND_HZ[1])]
    sys = fit.to_control()
    assert sys.dt == fit.hold == 0.002 and (sys.ninputs, sys.noutputs) == (2, 2)
    assert sys.input_labels == ["u1", "u2"] and sys.output_labels == ["V", "T"]
    # the states that reach an output (the reel angles dropped), the encoder and the delay lines:
    # tau = 2.017 ms is one whole sample and a fraction, so two delay states per row
    assert sys.state_labels == ["S", "r1", "r2", "omega1", "omega2", "amplifier_lag.torque1", "amplifier_lag.torque2",
                                "sensor_lag.T_measured", "V.encoder", "V.delay1", "V.delay2", "T.delay1", "T.delay2"]
    H = np.moveaxis(sys(np.exp(2j * np.pi * f * sys.dt)), -1, 0)  # (nf, out, in)
    G = fit.frequency_response(f)
    assert len(f) > 250 and np.max(np.abs(H - G) / np.abs(G)) < 1e-9
    # the delay is in it: the same plant without its delay misses by far more than that
    no_delay = dataclasses.replace(fit, effect_params={**fit.effect_params, "transport_delay.tau": 0.0})
    H0 = np.moveaxis(no_delay.to_control()(np.exp(2j * np.pi * f * sys.dt)), -1, 0)
    assert np.max(np.abs(H0 - G) / np.abs(G)) > 0.5


@pytest.mark.parametrize("velocity_average", [True, False])
@pytest.mark.parametrize(("delay_v", "delay_t"), [(0.0, 0.0), (0.0007, 0.002), (0.004, 0.0053), (0.002, 0.002)])
def test_the_discrete_state_space_is_the_sampled_response_for_any_delays(stored_fit, velocity_average, delay_v,
                                                                         delay_t):
    """Each row's own delay (whole samples, fractions, none) and both speed conventions: the state
    space of `sampled_state_space` against the independent check `reference_response` (scipy's
    expm, a solve per frequency) to 1e-11, and against the fit's `sampled_response` to 1e-9 on the
    fitted band (below 2 Hz the latter's Faddeev-LeVerrier polynomials lose digits: 5e-9 at 0.3 Hz)."""
    from tapeid.model import output_reaching_states, reference_response, sampled_response, sampled_state_space

    lin = stored_fit.linear_model()
    keep = output_reaching_states(lin.A, lin.C)
    A, B, C = lin.A[np.ix_(keep, keep)], lin.B[keep], lin.C[:, keep]
    h, f = 0.002, np.linspace(1.0, 240.0, 120)
    Ad, Bd, Cd, Dd, names = sampled_state_space(A, B, C, h, delay_v, delay_t, velocity_average)
    lines = [1 + int(np.floor(d / h)) for d in (delay_v, delay_t)]  # one state per sample of delay, plus one
    assert names == (("V.encoder",) if velocity_average else ()) + tuple(
        f"{row}.delay{k}" for row, n in zip("VT", lines) for k in range(1, n + 1))
    assert len(Ad) == len(keep) + len(names)
    z = np.exp(2j * np.pi * f * h)
    H = np.array([Cd @ np.linalg.solve(zk * np.eye(len(Ad)) - Ad, Bd) + Dd for zk in z])
    R = reference_response(A, B, C, f, h, delay_v, delay_t, velocity_average)
    assert np.max(np.abs(H - R) / np.abs(R)) < 1e-11
    band = f >= 2.0
    G = sampled_response(A, B, C, lin.D, f[band], h, delay_v, delay_t, velocity_average)
    assert np.max(np.abs(H[band] - G) / np.abs(G)) < 1e-9
    assert np.max(np.abs(np.linalg.eigvals(Ad))) < 1.0 + 1e-9  # no integrator added: the encoder needs none


def test_to_control_with_pade_delays_is_the_continuous_response(stored_fit):
    f = np.linspace(2.0, 150.0, 200)
    G = stored_fit.frequency_response(f, sampled=False)
    errors = {}
    for order in (4, 6, 8):
        sys = stored_fit.to_control(pade_order=order)
        assert sys.dt == 0 and sys.nstates == 10 + 2 * order  # every state of linearise, N per delayed input
        errors[order] = np.max(np.abs(np.moveaxis(sys(2j * np.pi * f), -1, 0) - G) / np.abs(G))
    assert errors[4] < 3e-5 and errors[6] < 3e-9 and errors[8] < 1e-11  # the approximant converges
    with pytest.raises(ParameterError, match="not both"):
        stored_fit.to_control(dt=0.001, pade_order=4)
    with pytest.raises(ParameterError, match="positive integer"):
        stored_fit.to_control(pade_order=0)
    with pytest.raises(ParameterError, match="has no sample period"):
        dataclasses.replace(stored_fit, hold=None).to_control()


def test_a_linear_model_never_drops_its_delay_silently(stored_fit):
    lin = stored_fit.linear_model()
    assert lin.delay == pytest.approx(2.017e-3, rel=1e-3)
    with pytest.raises(ParameterError, match=r"an input delay of 2\.017 ms.*pade_order=N"):
        lin.to_control()
    apart = lin.to_control(delays_apart=True)  # explicitly: the caller keeps lin.delay
    assert apart.nstates == len(lin.state_names) == 10
    f = np.array([5.0, 30.0, 80.0])
    np.testing.assert_allclose(np.moveaxis(apart(2j * np.pi * f), -1, 0) * np.exp(-2j * np.pi * f * lin.delay)[:, None, None],
                               lin.response(f), rtol=1e-9)


def test_linear_model_response_cannot_be_taken_for_python_controls(stored_fit):
    lin = stored_fit.linear_model()
    assert lin.response(np.array([10.0, 46.0])).shape == (2, 2, 2)  # Hz in, (nf, out, in) out
    with pytest.raises(AttributeError, match=r"now LinearModel.response\(freqs_hz\).*takes rad/s"):
        lin.frequency_response(np.array([10.0]))
    assert not hasattr(lin, "frequency_response")
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        lin.nonsense  # noqa: B018


def test_the_identification_prints_its_verdict_first_in_under_30_lines(paper_plant):
    text = repr(paper_plant)
    lines = text.splitlines()
    assert str(paper_plant) == text and len(lines) <= 30 and len(text) < 2500  # was 29,841 characters of arrays
    assert lines[0] == "Identification of paper-fig4: 20 runs, instrumented estimator"
    assert lines[1].startswith("  adequate: the model explains the data within their uncertainty (2V/nu = ")
    assert lines[2] == "  structure: transport_delay + sensor_lag + amplifier_lag (as given)"
    table = {ln.split()[0]: ln.split()[1:] for ln in lines if ln.startswith("  ") and len(ln.split()) >= 4}
    assert table["tau"] == ["2.017", "±", "0.007", "ms"]
    assert table["K"] == ["590.6", "±", "0.5", "N/m"]
    assert table["sensor_lag.tau"][-1] == "ms" and table["D"][-2:] == ["N", "s/m"]


def test_the_verdict_line_says_inadequate_or_not_identifiable_before_any_number(paper_plant):
    from tapeid.ident._fit_logs import Identifiability  # not on the package face: a time-domain fit's verdict

    bad = Adequacy(False, 3.2, 1.27, 1e-9, {}, {}, "2V/nu = 3.2 exceeds 1.27 (p = 1e-09)")
    assert repr(dataclasses.replace(paper_plant, adequacy=bad)).splitlines()[1] == \
        "  INADEQUATE: the model misses the data: 2V/nu = 3.2 exceeds 1.27 (p = 1e-09)"
    weak = Identifiability("air_entrainment.K_eff", False, 661.0, 110.0, "N/m", "the runs do not excite it")
    lines = repr(dataclasses.replace(paper_plant, identifiability=(weak,))).splitlines()
    assert lines[1].startswith("  ADEQUATE, BUT NOT IDENTIFIABLE from these data: air_entrainment.K_eff (fitted")
    assert "  not identifiable: air_entrainment.K_eff: the runs do not excite it" in lines


def test_the_frequency_response_prints_by_channel(paper_plant):
    lines = repr(paper_plant.frf).splitlines()
    assert lines[0] == "FrequencyResponse: 2x2 [u1, u2] -> [V, T], instrumented estimator, transient lpm, 20 runs"
    assert lines[1] == "  512 lines, 0.488 Hz to 250 Hz (0.488 Hz apart)"
    rows = {ln.split()[0]: ln.split() for ln in lines[3:7]}
    assert set(rows) == {"u1->V", "u1->T", "u2->V", "u2->T"}
    assert rows["u2->T"][2] == "N/V" and 21.0 <= float(rows["u2->T"][3]) <= 23.0  # the tension mode, ~22 Hz
    assert rows["u1->T"][-1] == "%" and len(lines) == 8


def test_the_diagnosis_prints_its_headline_chain_and_gaps_briefly():
    d = diagnose(load_dataset(PAPER_STARTUP))
    lines = repr(d).splitlines()
    assert str(d) == repr(d) and len(lines) <= 30
    assert lines[0] == ("Diagnosis: dataset paper-startup: none: the nominal model agrees with the data within "
                        "their uncertainty (at 5.08 m/s, 0.28 N, 10 um tape)")
    assert lines[1] == "  best = none, explained = true, data adequate = true"
    assert lines[3].split()[:2] == ["coulomb_friction", "misfit"] and lines[3].endswith("%)")
    assert lines[5] == "    time run-00.csv 0.002-0.998 s tension: 0.178 N [nominal]"
    assert lines[-1].endswith(".summary() for the full text, .to_json() for the report")
