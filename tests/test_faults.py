"""Fault detection and recovery (section V): the observer of eqs. (23)-(27), the run-time tests and
stops, the initialisation tests, and the ``fault`` experiment with its events.csv."""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np
import pytest
from conftest import PAPER_DESIGN

from tapeid.commands import _lab as lab_command
from tapeid.control import EXTRA_STATE_NAMES, ControllerRuntime, InitTestSettings, MonitorSettings, observer_matrices
from tapeid.data import load_dataset
from tapeid.errors import ParameterError
from tapeid.lab import FAULTS, PAPER_FIG4_EFFECTS, check_fault, fault_lab, init_tests, monitor_events, run_time
from tapeid.model import PlantParameters

DT = 0.002
ECCENTRIC = "reel_eccentricity:e1=2e-5,e2=2e-5,phase1=0.3,phase2=1.1"


@pytest.fixture(scope="module")
def lab(paper_design):
    """The calibrated Fig. 4 plant with eccentric packs on both reels, every fault switchable."""
    return fault_lab(paper_design, PAPER_FIG4_EFFECTS + (ECCENTRIC,))


def test_observer_is_the_zoh_of_eqs_23_27_with_poles_at_0_9(paper_design):
    plant = PlantParameters()
    obs = observer_matrices(plant, 0.013, 0.019)
    assert obs.poles == pytest.approx([0.9, 0.9], abs=1e-12)
    J1 = plant.J_m + plant.K_J * (0.013**4 - plant.r_inner**4)
    assert obs.Phi[0, 0] == pytest.approx(math.exp(-plant.beta * DT / J1), rel=1e-12)
    assert obs.Gamma[0, 2] > 0 > obs.Gamma[1, 2]  # tension pulls reel 1 forward, holds reel 2 back
    # the controller step's observer update is that same discrete observer, at its radii
    rt = ControllerRuntime(paper_design)
    q = rt.parameters(0.013, 0.019, nominal=plant, monitor=MonitorSettings())
    xc = rt.initial_state(np.array([0.5, 0.8]), 0.013, 0.019, 300.0, 260.0, v_ref=5.0)
    i_obs = len(rt.state_names) - len(EXTRA_STATE_NAMES) + EXTRA_STATE_NAMES.index("obs.omega1")
    xc[i_obs:i_obs + 2] = [310.0, 250.0]
    c1p, c2p = xc[rt.state_names.index("count1_prev")], xc[rt.state_names.index("count2_prev")]
    counts = [c1p + 300 * DT * 4096 / (2 * math.pi) // 1, c2p + 260 * DT * 4096 / (2 * math.pi) // 1]
    meas = [counts[0], counts[1], 0.27, 0.013, 0.019]
    xn, u, sig = (np.asarray(a).ravel() for a in rt.step(xc, meas, [5.0, 0.28], [0.0, 0.0], q))
    r1h, r2h = sig[3], sig[4]
    w = sig[:2]
    ref = observer_matrices(plant, r1h, r2h)
    x_hat = np.array([310.0, 250.0])
    expect = ref.Phi @ x_hat + ref.Gamma @ np.array([u[0], u[1], 0.27]) + ref.L @ (w - x_hat)
    assert xn[i_obs:i_obs + 2] == pytest.approx(expect, rel=1e-10)


def test_every_run_time_fault_is_named_before_its_deadline(lab):
    at = 0.6
    runs = [(None, 0.0), ("encoder_disconnect", at), ("tape_break", at), ("amplifier_failure", at),
            ("guide_stiction", 0.0)]
    res = dict(zip([r[0] for r in runs], run_time(lab, runs, duration_s=2.5, seed=3)))
    k = int(round(at / DT))
    assert monitor_events(res[None]) == ()

    # Fig. 11: the encoder of reel 1 disconnected; the observer names it within 10 ms, and the
    # transport is stopped under tension control (two-step stop), the tension within (0, 0.6) N
    r = res["encoder_disconnect"]
    ev = monitor_events(r)
    assert ev[0].test == "observer" and ev[0].fault == "encoder_disconnect" and at < ev[0].t <= at + 0.010
    assert "0.95" in ev[0].action and len(ev) == 1  # the tension never left the band: no second step
    T = r["T_true"][k:]
    assert 0.15 < T.min() and T.max() < 0.45
    assert abs(r["V_true"][-1]) < 0.05 * 5.08 and abs(r["V_true"][k]) > 4.5  # from 5 m/s to a creep
    assert np.all(r["mode"][int(round(ev[0].t / DT)):] == 1)

    # tape break: slack for more than 20 ms -> both reels stopped by proportional control in < 60 ms
    r = res["tape_break"]
    ev = monitor_events(r)
    slack_from = r.t[k + np.argmax(r["T"][k:] <= 0.02)]  # the measured tension reaches the slack level
    assert ev[0].test == "slack" and ev[0].fault == "tape_break"
    assert 0.020 < ev[0].t - slack_from <= 0.024
    j = int(round((ev[0].t + 0.060) / DT))
    w0 = (abs(r["omega1_true"][k]), abs(r["omega2_true"][k]))
    assert abs(r["omega1_true"][j]) < 0.02 * w0[0] and abs(r["omega2_true"][j]) < 0.02 * w0[1]

    # amplifier failure of reel 1: the over-tension trips within 20 ms, the proportional stop finds
    # reel 1 still turning at its 60 ms deadline and names the amplifier; reel 2 is stopped
    r = res["amplifier_failure"]
    ev = monitor_events(r)
    assert ev[0].test == "over_tension" and at < ev[0].t <= at + 0.020
    named = next(e for e in ev if e.fault)
    assert named.fault == "amplifier_failure" and named.test == "stop_timeout"
    assert named.t == pytest.approx(ev[0].t + 0.060, abs=DT)
    assert abs(r["omega2_true"][int(round(named.t / DT))]) < 0.02 * abs(r["omega2_true"][k])

    # stiction at the guides: the start-up transient trips a check, named within the start-up
    ev = monitor_events(res["guide_stiction"])
    assert ev[0].fault == "guide_stiction" and ev[0].t < 0.02 + 0.1 + 0.1


def test_no_false_alarm_in_20_nominal_start_and_run_cycles(lab):
    rng = np.random.default_rng(8)
    angles = [tuple(a) for a in rng.uniform(0, 2 * math.pi, (20, 2))]
    res = run_time(lab, [(None, 0.0)] * 20, duration_s=1.0, seed=11, angles=angles)
    assert len(res) == 20
    assert all(monitor_events(r) == () for r in res)
    assert all(np.all(r["mode"] == 0) for r in res)
    # the runs are different (noise and start angles) and all reach the speed
    assert np.std([r["T_true"][300] for r in res]) > 1e-3
    assert all(abs(r["V_true"][-1] - 5.08) < 0.05 * 5.08 for r in res)
    # margins: the observer's worst error against its bound, the least measured tension
    ratio = max(np.max(np.abs(r["obs1"] - r["omega1"]) / (0.1 * np.maximum(np.abs(r["omega1"]), 250.0))) for r in res)
    assert ratio < 1.0
    assert min(r["T"].min() for r in res) > 0.0


def test_initialisation_tests_pass_on_a_good_transport_and_name_each_fault(lab):
    report, record = init_tests(lab, None, r1=0.013, r2=0.019)
    assert report.passed and [t.name for t in report.tests] == ["zero_current", "tension_ramp", "quarter_spool"]
    assert report.radii == pytest.approx((0.013, 0.019), rel=2e-3)  # eqs. (33)-(34) from the encoders
    s = InitTestSettings()
    ramp = report.tests[1]
    assert ramp.value == pytest.approx(s.ramp_tension_n, rel=0.05)  # dT/ds: the static tension of the ramps
    assert np.max(record["T"]) < 0.6  # never beyond the tension specification
    expected = {"encoder_disconnect": ("quarter_spool", "encoder_disconnect"),
                "tape_break": ("tension_ramp", "unthreaded"),
                "unthreaded": ("tension_ramp", "unthreaded"),
                "guide_stiction": ("quarter_spool", "guide_stiction"),
                "sensor_offset": ("zero_current", "sensor_offset"),
                "amplifier_failure": ("tension_ramp", "amplifier_failure")}
    for name in FAULTS:
        rep, _ = init_tests(lab, name)
        failed = rep.tests[-1]
        assert (failed.name, rep.fault) == expected[name], name
        assert not failed.passed and all(t.passed for t in rep.tests[:-1])
    rep, _ = init_tests(lab, "sensor_offset")
    assert rep.tests[0].value == pytest.approx(0.1, abs=0.01)  # the offset, read at zero current


def _parser():
    p = argparse.ArgumentParser(prog="tapeid")
    sub = p.add_subparsers(dest="command", required=True)
    lab_command.register(sub)
    return p


def _events(path):
    with open(path / "events.csv", newline="") as fh:
        return list(csv.reader(fh))


def test_fault_experiment_writes_events_csv(tmp_path, capsys):
    base = ["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "fault", "--duration", "1.2"]
    args = _parser().parse_args(base + ["-o", str(tmp_path / "none")])
    assert args.func(args) == 0
    assert _events(tmp_path / "none") == [["t", "test", "fault", "action"]]  # header only
    args = _parser().parse_args(base + ["--fault", "encoder_disconnect", "--at", "0.5", "-o", str(tmp_path / "enc")])
    assert args.func(args) == 0
    rows = _events(tmp_path / "enc")
    assert rows[0] == ["t", "test", "fault", "action"]
    assert rows[1][1:3] == ["observer", "encoder_disconnect"] and 0.5 < float(rows[1][0]) <= 0.51
    ds = load_dataset(tmp_path / "enc")
    assert [r.kind for r in ds.runs] == ["other", "fault"]
    assert ds.truth["fault"] == "encoder_disconnect" and ds.truth["detected"] == "encoder_disconnect"
    assert "observer -> encoder_disconnect" in capsys.readouterr().out
    # a fault present at power-up: the drive is not started, the user is told its name
    args = _parser().parse_args(base + ["--fault", "sensor_offset", "-o", str(tmp_path / "off")])
    assert args.func(args) == 0
    rows = _events(tmp_path / "off")
    assert rows[1][1:3] == ["init:zero_current", "sensor_offset"] and "not started" in rows[1][3]
    assert len(load_dataset(tmp_path / "off").runs) == 1


def test_bad_fault_input_is_refused(paper_design, tmp_path):
    with pytest.raises(ParameterError, match="unknown fault 'tape_tear'.*encoder_disconnect.*amplifier_failure"):
        check_fault("tape_tear", 0.5, 2.0)
    with pytest.raises(ParameterError, match=r"--at 2.5 s; expected a time in \[0, 2\) s"):
        check_fault("tape_break", 2.5, 2.0)
    with pytest.raises(ParameterError, match="--at -1"):
        check_fault("tape_break", -1, 2.0)
    with pytest.raises(ParameterError, match="power-up fault.*tape_break"):
        check_fault("unthreaded", 0.5, 2.0)
    assert check_fault("sensor_offset", None, 2.0) == ("sensor_offset", 0.0)
    base = ["lab", "run", "--design", str(PAPER_DESIGN), "--experiment"]
    args = _parser().parse_args(base + ["fault", "--fault", "snapped", "-o", str(tmp_path / "x")])
    with pytest.raises(ParameterError, match="unknown fault 'snapped'; valid faults are encoder_disconnect"):
        args.func(args)
    args = _parser().parse_args(base + ["steady", "--fault", "tape_break", "-o", str(tmp_path / "y")])
    with pytest.raises(ParameterError, match="--fault and --at belong to --experiment fault"):
        args.func(args)
    with pytest.raises(ParameterError, match="observer_ratio = -0.1"):
        MonitorSettings(observer_ratio=-0.1)
    with pytest.raises(ParameterError, match="observer pole"):
        observer_matrices(PlantParameters(), 0.013, 0.019, pole=1.2)
    with pytest.raises(ParameterError, match="monitor = 'on'"):
        ControllerRuntime(paper_design).parameters(0.013, 0.019, monitor="on")
    assert not (tmp_path / "x").exists()


def test_fault_lab_without_a_fault_is_the_plain_lab(paper_design):
    """The disengaged stiction effect and the zero fault switches change nothing."""
    from tapeid.lab import Lab, steady

    plain = steady(Lab.create(paper_design, PAPER_FIG4_EFFECTS), duration_s=0.3, seed=5).runs[0]
    with_faults = steady(fault_lab(paper_design, PAPER_FIG4_EFFECTS), duration_s=0.3, seed=5).runs[0]
    for name in ("u1", "u2", "T", "omega1", "T_true"):
        assert np.array_equal(plain[name], with_faults[name]), name
