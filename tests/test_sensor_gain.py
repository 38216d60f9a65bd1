"""The tension sensor's calibration error, ``sensor_gain`` (issue 22, item 3): added to the library
through its registry entry only, it is found by the structure selection within 1 % of its value on
data of the virtual lab and of the independent generator (tapeid.generator2), alone and with one
other effect, and the V channel tells it from a torque mismatch. (That it is never chosen on data
without it is the selection set's: tests/test_selection.py. benchmarks/bench_sensor_gain.py
measures more gains and pairs.)"""

from __future__ import annotations

import selection_set as S

from tapeid.data import load_dataset
from tapeid.diagnose import diagnose
from tapeid.ident import identify


def _identified(case, tmp_path):
    return identify(S.make_case(case, tmp_path / case.label), jackknife=False)


def test_lab_sensor_gain_alone_within_one_percent(tmp_path):
    res = _identified(S.Case("lab", 101, {"sensor_gain": {"gain": 1.05}}, 5.0, 0.28, None, "lab-gain"), tmp_path)
    assert set(res.structure) == {"sensor_gain"}, res.structure
    assert abs(res.fit.params["sensor_gain.gain"] - 1.05) <= 0.01 * 1.05
    assert abs(res.fit.params["K"] - 2000.0) <= 0.02 * 2000.0
    assert res.adequate, res.adequacy.reason


def test_generator2_sensor_gain_with_a_torque_mismatch_is_told_apart_by_V(tmp_path):
    # the look-alike: a ratio scales the u2 column (V and T), the sensor gain both T rows; V tells them apart
    case = S.Case("generator2", 202, {"sensor_gain": {"gain": 0.95}, "torque_mismatch": {"ratio": 1.1}}, 3.0, 0.2,
                  None, "g2-gain-ratio")
    res = _identified(case, tmp_path)
    assert set(res.structure) == {"sensor_gain", "torque_mismatch"}, res.structure
    assert abs(res.fit.params["sensor_gain.gain"] - 0.95) <= 0.01 * 0.95
    assert abs(res.fit.params["torque_mismatch.ratio"] - 1.1) <= 0.02 * 1.1
    assert res.adequate, res.adequacy.reason


def test_generator2_sensor_gain_with_a_delay(tmp_path):
    case = S.Case("generator2", 303, {"sensor_gain": {"gain": 1.08}, "transport_delay": {"tau": 0.004}}, 5.0, 0.28,
                  None, "g2-gain-delay")
    res = _identified(case, tmp_path)
    assert set(res.structure) == {"sensor_gain", "transport_delay"}, res.structure
    assert abs(res.fit.params["sensor_gain.gain"] - 1.08) <= 0.01 * 1.08
    assert abs(res.fit.params["tau"] - 0.004) <= 0.5e-3


def test_the_diagnosis_names_the_sensor_gain_where_a_torque_ratio_alone_misses_V(tmp_path):
    case = S.Case("generator2", 12, {"sensor_gain": {"gain": 1.06}}, 5.0, 0.28, None, "g2-gain")
    rep = diagnose(load_dataset(S.make_case(case, tmp_path / case.label))).to_json()
    assert rep["best"] == "sensor_gain" and rep["explained"] is True, rep["chain"]
    assert abs(rep["chain"]["params"]["sensor_gain"]["gain"] - 1.06) <= 0.01 * 1.06
    ranking = {r["effect"]: r for r in rep["ranking"]}
    # the look-alike, alone: a torque ratio of about 1.05 that does not close the gap
    assert ranking["torque_mismatch"]["shrink"] < ranking["sensor_gain"]["shrink"]
    assert "the V channel" in rep["testable"]["sensor_gain"]
