"""The command line: output keys, numbers and error messages (run in-process through ``main``)."""

import json

import pytest
from conftest import PAPER_DESIGN

from tapeid.cli import main


def test_model_json_has_the_documented_keys_and_numbers(capsys):
    assert main(["model", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("A", "B", "C", "D", "poles", "tension_pole_hz", "tension_pole_damping"):
        assert key in out
    assert len(out["A"]) == 3 and len(out["B"][0]) == 2 and len(out["C"]) == 2
    assert out["tension_pole_hz"] == pytest.approx(47.3, abs=0.3)
    assert all(len(p) == 2 for p in out["poles"])
    assert max(p[1] for p in out["poles"]) / (2 * 3.141592653589793) == pytest.approx(46.6, abs=0.3)


def test_model_text_and_full_model(capsys):
    assert main(["model", "--r1", "0.016", "--r2", "0.016", "--full"]) == 0
    text = capsys.readouterr().out
    assert "theta1" in text and "tension mode" in text and "u2->T" in text


def test_model_refuses_negative_tension_with_a_clear_message(capsys):
    assert main(["model", "--tension", "-0.1"]) == 2
    err = capsys.readouterr().err
    assert "'tension' = -0.1" in err and "positive" in err
    assert "Traceback" not in err


def test_model_refuses_radius_outside_the_reel(capsys):
    assert main(["model", "--r1", "0.05"]) == 2
    assert "[r_inner, r_outer]" in capsys.readouterr().err


def test_lab_effects_lists_every_effect_of_the_spec(capsys):
    assert main(["lab", "effects", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = {r["name"] for r in rows}
    assert {"air_entrainment", "transport_delay", "sensor_lag", "amplifier_lag", "coulomb_friction",
            "reel_eccentricity", "torque_mismatch"} <= names


def test_lab_run_refuses_an_unknown_effect_naming_the_valid_ones(tmp_path, capsys):
    code = main(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "steady", "--effect", "wobble",
                 "-o", str(tmp_path / "x")])
    assert code == 2
    err = capsys.readouterr().err
    assert "wobble" in err and "transport_delay" in err
