"""The virtual lab: the paper's controller in closed loop, its experiments and shipped datasets."""

from __future__ import annotations

import argparse
import functools
import importlib.util
import math
import warnings

import numpy as np
import pytest

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from conftest import DATASETS, PAPER_DESIGN

from tapeid.artefacts import write_dataset_folder
from tapeid.commands import _lab as lab_command
from tapeid.control import ENCODER_COUNTS, load_design, raised_cosine
from tapeid.data import load_dataset
from tapeid.errors import ParameterError, SolverError
from tapeid.ident import estimate_frf, frf_resonance
from tapeid.lab import DATASET_DIGITS, PAPER_FIG4_EFFECTS, Lab, calibrated_sensor_gain, noise_injection, startup, steady
from tapeid.model import OperatingPoint, trim

DT = 0.002


@functools.cache
def make_module():
    """datasets/make.py as a module, loaded on first use (not when the tests are collected)."""
    spec = importlib.util.spec_from_file_location("datasets_make", DATASETS / "make.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def calibrated(paper_design):
    """The Fig. 4 plant of datasets/make.py with its sensor gain."""
    return Lab.create(paper_design, PAPER_FIG4_EFFECTS)


def _settle_time(res, t_ref_start):
    """Time [s] after the reference starts from which speed and tension stay inside Table I's bands."""
    V, T = res["V_true"], res["T_true"]
    inside = (np.abs(V - 5.08) <= 0.05 * 5.08) & (np.abs(T - 0.28) <= 0.15 * 0.28)
    out = np.nonzero(~inside)[0]
    return (res.t[out[-1] + 1] if len(out) else 0.0) - t_ref_start


def test_table_i_startup_on_calibrated_plant(calibrated):
    hold = 0.02
    result = startup(calibrated, radii=make_module().STARTUP_RADII, duration_s=0.6, hold_s=hold)
    assert result.ok and len(result.runs) == 3
    for res in result.runs:
        T = res["T_true"]
        assert _settle_time(res, hold) < 0.150  # Table I: start time 150 ms
        assert T.max() <= 0.56  # Table I: peak tension
        assert T.min() > 0.05  # never slack
        assert abs(res["V_true"][-1] - 5.08) < 0.05 * 5.08
        # the schedule: velocity gain x2 during start-up, x1 in steady; tension /4 when stopped
        assert res["g_v"][0] == pytest.approx(2.0) and res["g_v"][-1] == pytest.approx(1.0, abs=1e-3)
        assert res["g_t"][0] == pytest.approx(0.25)
        assert res["g_t"][-1] == pytest.approx(calibrated.design.schedule.tension_steady_gain, abs=1e-3)
        # bumpless: a factor moves by at most dt/(ramp+dt) of its jump per sample
        assert np.max(np.abs(np.diff(res["g_v"]))) <= 1.0 * DT / (0.01 + DT) + 1e-12


def test_paper_design_on_the_nominal_plant_is_unstable(paper_design):
    """Why Table I is not met on the nominal plant: C_ten (designed on the run-time plant of Fig. 4)
    does not notch the nominal 46 Hz resonance; with the design file's sensor gain of 1 V/N the
    start-up goes unstable, and the lab says so rather than logging it as data."""
    lab = Lab.create(paper_design, ())
    try:
        result = startup(lab, duration_s=0.4)
    except SolverError as exc:
        assert exc.status == "diverged"
    else:
        assert not result.ok and any(e.kind in ("slack", "over_tension") for e in result.events)


def test_whole_reel_reel1_full_to_nearly_empty(calibrated):
    plant = calibrated.plant
    area = plant.r_outer**2 + plant.r_inner**2  # eq. (32): reel 1 full, reel 2 empty
    r1a, r1b = 0.0210, 0.0103
    r2a = math.sqrt(area - r1a**2)
    duration = math.pi * (r1a**2 - r1b**2) / plant.thickness / 5.0  # tape length / speed
    result = steady(calibrated, r1=r1a, r2=r2a, speed=5.0, duration_s=duration)
    res = result.runs[0]
    assert result.ok
    assert res["r1_true"][-1] < 0.0105 and res["r2_true"][-1] > 0.0205
    settled = res.t > 0.2
    assert np.all(np.abs(res["T_true"][settled] - 0.28) < 0.15 * 0.28)
    assert np.all(np.abs(res["V_true"][settled] - 5.0) < 0.05 * 5.0)
    # eq. (34) tracks the radii from the omega ratio over the whole reel
    assert np.max(np.abs(res["r1"][settled] / res["r1_true"][settled] - 1)) < 0.01


def test_encoder_velocity_is_quantised_and_unbiased(calibrated):
    res = steady(calibrated, duration_s=0.5).runs[0]
    step = 2 * math.pi / (ENCODER_COUNTS * DT)  # one count per sample [rad/s]
    q = res["omega1"] / step
    assert np.max(np.abs(q - np.round(q))) < 1e-6
    assert np.mean(res["omega1"]) == pytest.approx(np.mean(res["omega1_true"]), rel=2e-3)
    assert np.std(res["omega1"] - res["omega1_true"]) > 0.1 * step  # the quantisation is there


def _run_from_trim(lab, n_samples, injection):
    """``n_samples`` of the lab's closed loop from the trim at 5 m/s, 0.28 N (r1 13 mm, r2 19 mm), with
    injections of standard deviation ``injection`` [V] and 2 mN of sensor noise drawn from seed 5:
    ``(x0, xc0, u0, q, d, noise, log)``, the plant's and the controller's initial states, the trim
    input, the controller's parameters, the injection, the noise and the run's log."""
    cl = lab.closed_loop
    r1, r2, N = 0.013, 0.019, n_samples
    x0, u0 = trim(lab.model, lab.plant, OperatingPoint(r1, r2, 5.0, 0.28), cl.p)
    xc0 = cl.runtime.initial_state(u0, r1, r2, 5 / r1, 5 / r2, v_ref=5.0)
    q = cl.runtime.parameters(r1, r2)
    rng = np.random.default_rng(5)
    d, noise = injection * rng.standard_normal((N, 2)), 0.002 * rng.standard_normal(N)
    log = cl.run(x0[None], xc0[None], u0[None], np.full((1, N), 5.0), np.full((1, N), 0.28), d[None], noise[None], [q])[0]
    return x0, xc0, u0, q, d, noise, log


def test_closed_loop_graph_matches_a_step_by_step_loop(paper_design):
    """The compiled mapaccum graph equals the controller and plant steps called one by one,
    including the input-delay buffer (tau = 2.5 samples)."""
    lab = Lab.create(paper_design, ["transport_delay:tau=0.005", "air_entrainment"], sensor_gain=0.3)
    cl = lab.closed_loop
    N = 60
    x0, xc0, u0, q, d, noise, res = _run_from_trim(lab, N, 0.05)
    names = lab.model.state_names
    x, xc, us = x0.copy(), xc0.copy(), [u0] * 3
    for k in range(N):
        y = np.asarray(lab.model.output(x, np.zeros(2), cl.p)).ravel()
        counts = np.floor(x[[names.index("theta1"), names.index("theta2")]] * ENCODER_COUNTS / (2 * math.pi))
        meas = np.concatenate([counts, [y[1] + noise[k]], x[[1, 2]]])
        xc, u, _ = (np.asarray(a).ravel() for a in cl.runtime.step(xc, meas, [5.0, 0.28], d[k], q))
        us.append(u)
        assert u == pytest.approx([res["u1"][k], res["u2"][k]], rel=1e-9, abs=1e-12)
        x = np.asarray(cl.sim.sample(x, us[-4], us[-3], cl.p, 0.5)[0]).ravel()  # u[k-3] then u[k-2]
    assert x == pytest.approx(res.x_final, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("options", [["measurement_delay:tau=0.003"],
                                     ["measurement_delay:tau=0.0033", "transport_delay:tau=0.005", "air_entrainment"],
                                     ["measurement_delay:tau=0.004", "transport_delay:tau=0.0013"]])
def test_measurement_delay_is_in_the_loop_and_the_log(paper_design, options):
    """The measurement delay sits inside the loop: the tension the controller used (logged T, minus
    the sensor noise) is, to 1e-12 N, what the open-loop `Simulator` with the measurement delay
    gives for the logged commands (its V is the logged true V); T_true stays undelayed. Radii
    frozen (thickness 0 in p) so that the trim is an equilibrium before the run."""
    from tapeid.model import NOMINAL_PARAMETERS, Simulator

    lab = Lab.create(paper_design, options, sensor_gain=0.3, compile=False)
    cl = lab.closed_loop
    cl.p[NOMINAL_PARAMETERS.index("thickness")] = 0.0
    x0, _, u0, _, _, noise, res = _run_from_trim(lab, 80, 0.02)
    u = np.column_stack([res["u1"], res["u2"]])
    sim = Simulator(lab.model, cl.dt, cl.sim.substeps, compile=False)
    pre = 30  # the steady pre-history of the input delay: u0
    y = sim.simulate(x0, np.vstack([np.tile(u0, (pre, 1)), u]), cl.p).y[pre:]
    assert np.max(np.abs(res["T"] - noise - y[:, 1])) < 1e-12
    assert np.max(np.abs(res["V_true"] - y[:, 0])) < 1e-12
    assert np.ptp(res["T_true"]) > 0.02  # the tension moved
    tau = lab.model.output_delay(cl.p)
    if tau == 0.004:  # two whole samples: the sensor reports T_true two samples late
        np.testing.assert_allclose(res["T"][2:] - noise[2:], res["T_true"][:-2], rtol=0, atol=1e-12)
        assert res["T"][0] - noise[0] == pytest.approx(res["T_true"][0], abs=1e-12)


def test_noise_injection_with_a_measurement_delay_steepens_the_T_phase_only(calibrated, tmp_path):
    """The Fig. 4 plant with a 3 ms measurement delay against the same plant without (8 runs each,
    same seed): the measured u->T FRFs carry the extra -omega tau (fitted slope 3 ms +- 0.3 ms on
    5-60 Hz), the u->V FRFs no slope beyond three standard errors (their fitted slope is within
    0.6 ms of 0)."""
    delayed = Lab.create(calibrated.design, list(PAPER_FIG4_EFFECTS) + ["measurement_delay:tau=0.003"])
    frf = {}
    for key, lab in (("nominal", calibrated), ("delayed", delayed)):
        result = noise_injection(lab, runs=8, samples=1024, seed=4)
        assert result.ok
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            frf[key] = estimate_frf(result.dataset)  # the dataset in memory, as the lab returns it
    ds = result.dataset
    assert ds.truth["effects"]["measurement_delay"] == {"tau": 0.003}
    f = frf["nominal"].freqs_hz
    band = (f > 5) & (f < 60)
    w = 2 * np.pi * f[band]
    for ch in ("u1->T", "u2->T", "u1->V", "u2->V"):
        a, b = frf["delayed"], frf["nominal"]
        phase = np.unwrap(np.angle(a.channel(ch)[band] / b.channel(ch)[band]))
        sd = np.hypot(a.std(ch) / np.abs(a.channel(ch)), b.std(ch) / np.abs(b.channel(ch)))[band]
        (slope, _), cov = np.polyfit(w, phase, 1, w=1 / sd, cov="unscaled")
        se = math.sqrt(cov[0, 0])
        print(f"{ch}: extra phase slope {-slope * 1e3:.3f} ms (standard error {se * 1e3:.3f} ms)")
        if ch.endswith("T"):
            assert -slope == pytest.approx(0.003, abs=3e-4), ch
        else:
            assert abs(slope) < 3 * se and abs(slope) < 6e-4, (ch, slope, se)


def test_noise_injection_dataset(calibrated, tmp_path):
    result = noise_injection(calibrated, runs=3, samples=512, seed=4)
    ds = load_dataset(write_dataset_folder(result.dataset, tmp_path / "ni", digits=DATASET_DIGITS))
    for run, kept in zip(ds.runs, result.dataset.runs):  # the file holds the memory's values to 9 digits
        assert run.table == kept.table and set(run.signals) == set(kept.signals)
        np.testing.assert_array_equal(run.t, kept.t)
        for name in kept.signals:
            np.testing.assert_allclose(run.signals[name], kept.signals[name], rtol=6e-9, atol=1e-300)
    assert len(ds.runs) == 3 and all(r.kind == "noise_injection" and r.n_samples == 512 for r in ds.runs)
    T = np.concatenate([r.signals["T"] for r in ds.runs])
    assert 0.15 < np.std(T) / 0.28 < 0.25  # Appendix B: about 20 % of 0.28 N
    assert np.mean(T) == pytest.approx(0.28, rel=0.05)
    d = ds.runs[0].d
    assert np.std(d[:, 0]) == pytest.approx(result.truth["injection_std"], rel=0.15)
    u = ds.runs[0].u
    assert np.corrcoef(d[:, 1], u[:, 1])[0, 1] > 0.3  # the excitation is in the applied input
    assert ds.truth["effects"]["air_entrainment"]["K_eff"] == pytest.approx(600.0)
    assert ds.truth["seed"] == 4 and ds.truth["tension_sensor_gain"] == calibrated.design.tension_sensor_gain
    assert ds.truth["ok"] is True and ds.operating_point == {"speed": 5.0, "tension": 0.28}
    assert ds.runs[0].r1 == pytest.approx(0.013, abs=2e-4)  # after the 0.2 s warm-up


def test_same_seed_same_data(calibrated):
    a = noise_injection(calibrated, runs=2, samples=128, seed=11)
    b = noise_injection(calibrated, runs=2, samples=128, seed=11)
    c = noise_injection(calibrated, runs=2, samples=128, seed=12)
    for ra, rb, rc in zip(a.runs, b.runs, c.runs):
        for name in ("u1", "T", "omega2", "d1"):
            assert np.array_equal(ra[name], rb[name])
        assert not np.array_equal(ra["T"], rc["T"])


def test_slack_and_over_tension_are_recorded(paper_design, tmp_path):
    # ten times the calibrated sensor gain: the tension loop is unstable and the tape goes slack
    unstable = Lab.create(paper_design, PAPER_FIG4_EFFECTS, sensor_gain=10 * paper_design.tension_sensor_gain)
    result = noise_injection(unstable, runs=2, samples=256, seed=3)
    assert not result.ok
    kinds = {e.kind for e in result.events}
    assert "slack" in kinds
    path = write_dataset_folder(result.dataset, tmp_path / "bad", digits=DATASET_DIGITS)
    ds = load_dataset(path)
    assert ds.truth["ok"] is False and len(ds.truth["events"]) == len(result.events)
    assert "WARNING" in ds.notes and "slack" in ds.notes
    meta = tomllib.loads((path / "dataset.toml").read_text())["run"]
    assert any(not m["ok"] and m["slack_samples"] > 0 for m in meta)
    # an event is where the true tension is 0
    e = next(e for e in result.events if e.kind == "slack")
    res = result.runs[e.run]
    k = int(round(e.start_s / DT))
    assert res["T_true"][k] == 0.0 and e.extreme_n == 0.0


def test_shipped_nominal_noise_peaks_at_46_hz(nominal_noise):

    ds = nominal_noise
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fr = estimate_frf(ds)
    f = fr.freqs_hz
    band = (f > 5) & (f < 150)
    for ch in ("u1->T", "u2->T"):
        peak = f[band][np.argmax(np.abs(fr.channel(ch))[band])]
        assert peak == pytest.approx(46.0, abs=1.0)


def test_make_regenerates_bit_for_bit(tmp_path):
    for name in ("paper-startup", "nominal-noise"):
        make_module().make(name, tmp_path)
        shipped = DATASETS / name
        files = sorted(p.name for p in shipped.iterdir())
        assert files == sorted(p.name for p in (tmp_path / name).iterdir())
        for f in files:
            assert (tmp_path / name / f).read_bytes() == (shipped / f).read_bytes(), f


def _parser():
    p = argparse.ArgumentParser(prog="tapeid")
    sub = p.add_subparsers(dest="command", required=True)
    lab_command.register(sub)
    return p


def test_cli_runs_an_experiment(tmp_path, capsys):
    effects = [a for e in PAPER_FIG4_EFFECTS for a in ("--effect", e)]
    args = _parser().parse_args(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "startup", "--duration", "0.4",
                                 *effects, "--seed", "7",
                                 "-o", str(tmp_path / "su")])
    assert args.func(args) == 0
    ds = load_dataset(tmp_path / "su")
    assert ds.runs[0].kind == "startup" and ds.runs[0].n_samples == 200
    assert sorted(ds.truth["effect_names"]) == ["air_entrainment", "amplifier_lag", "sensor_lag", "transport_delay"]
    assert ds.runs[0].signals["v_ref"][-1] == pytest.approx(5.08)
    assert "startup: 1 run(s), ok" in capsys.readouterr().out
    # the softened span alone (no delay, no sensor lag) goes slack on start-up: exit 1, events kept
    args = _parser().parse_args(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "startup", "--duration", "0.4",
                                 "--sensor-gain", "0.3", "--effect", "air_entrainment:K_eff=438",
                                 "-o", str(tmp_path / "bad")])
    assert args.func(args) == 1
    assert load_dataset(tmp_path / "bad").truth["ok"] is False
    args = _parser().parse_args(["lab", "effects"])
    out = capsys.readouterr().out if args.func(args) == 0 else ""
    assert "transport_delay" in out and "measurement_delay" in out
    # the measurement delay through the generic --effect option
    args = _parser().parse_args(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "steady", "--duration", "0.2",
                                 *effects, "--effect", "measurement_delay:tau=0.003", "-o", str(tmp_path / "md")])
    assert args.func(args) == 0
    assert load_dataset(tmp_path / "md").truth["effects"]["measurement_delay"] == {"tau": 0.003}


def test_bad_input_is_refused(paper_design, tmp_path):
    with pytest.raises(ParameterError, match="unknown effect 'air_drag'.*air_entrainment"):
        Lab.create(paper_design, ["air_drag:K=1"])
    with pytest.raises(ParameterError, match="transport_delay.*tau.*outside its range"):
        Lab.create(paper_design, ["transport_delay:tau=1.0"])
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER_DESIGN.read_text().replace("[velocity_loop]", "[velocity_loop_x]"))
    args = _parser().parse_args(["lab", "run", "--design", str(bad), "--experiment", "steady", "-o", str(tmp_path / "x")])
    with pytest.raises(ParameterError, match="bad.toml"):
        args.func(args)
    unstable = tmp_path / "unstable.toml"
    unstable.write_text(PAPER_DESIGN.read_text().replace("{ rad_s = 1500.0 }", "{ rad_s = -1500.0 }"))
    with pytest.raises(ParameterError, match="unstable block"):
        load_design(unstable)
    lab = Lab.create(paper_design, (), sensor_gain=0.3)
    with pytest.raises(ParameterError, match="wind past a hub"):
        steady(lab, r1=0.0100, r2=0.0210, duration_s=5.0)
    with pytest.raises(ParameterError, match="'r1' = 0.05 m is outside the reel"):
        noise_injection(lab, r1=0.05, runs=2, samples=64)
    with pytest.raises(ParameterError, match="runs"):
        noise_injection(lab, runs=1)
    with pytest.raises(ParameterError, match="sensor_gain"):
        Lab.create(paper_design, (), sensor_gain=-1.0)


def test_raised_cosine_reference():
    t = np.arange(0, 0.2, DT)
    v = raised_cosine(t, 5.08, 0.1, 0.02)
    assert v[0] == 0.0 and v[t >= 0.12].min() == pytest.approx(5.08)
    assert v[np.argmin(np.abs(t - 0.07))] == pytest.approx(2.54, rel=1e-9)
    assert np.all(np.diff(v) >= 0)


def test_paper_sensor_gain_puts_the_tension_crossover_at_113_rad_s(paper_design):
    """design/paper.toml's sensor gain is the one that makes C_ten cross at 113 rad/s on the Fig. 4 plant."""
    choice = calibrated_sensor_gain(paper_design)
    assert paper_design.tension_sensor_gain == pytest.approx(choice.gain_v_per_n, rel=2e-3)
    # the phase margin this gives, next to the paper's 45 deg, and the other margins of that loop
    assert 30.0 < choice.pm_deg < 45.0
    assert choice.margins.gm_db > 6.0 and choice.margins.ms_db < 6.0


def test_paper_fig4_reproduces_the_papers_fig4(paper_fig4):
    """The shipped paper-fig4 dataset: resonance at 22 +- 1 Hz with 128 +- 10 deg of lag at it (Fig. 4)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fr = estimate_frf(paper_fig4)
    for channel in ("u1->T", "u2->T"):
        res = frf_resonance(fr, channel)
        assert res.peak_hz == pytest.approx(22.0, abs=1.0), channel
        assert res.lag_deg == pytest.approx(128.0, abs=10.0), channel
