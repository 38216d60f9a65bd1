"""The paper's controller as data, its prewarped discretisation, and its loops (issues 3 and 5).

Run with ``-s`` to see the measured figures (sensor gain, crossover, margins).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import PAPER_DESIGN

from tapeid.artefacts import write_design
from tapeid.control import (
    PHASES,
    closed_loop_stability,
    compare,
    computed_radii,
    default_grid,
    discretize,
    friction_bias_v,
    load_design,
    loop_responses,
    margins_from_response,
    notch_centres,
    schedule_gains,
    schedule_phases,
    tension_sensor_gain_for_crossover,
    update_radii,
)
from tapeid.errors import ParameterError
from tapeid.model import OperatingPoint, PlantParameters, TransportModel, decoupling_matrix, linearise, make_effects

OP = OperatingPoint(r1=13e-3, r2=19e-3, speed=5.0, tension=0.28)
DELAY_S = 0.004
K_SOFT = 0.219 * 2000.0


@pytest.fixture(scope="module")
def nominal():
    plant = PlantParameters.table_ii()
    model = TransportModel()
    return linearise(model, plant, OP), decoupling_matrix(model, plant, OP.r1, OP.r2)


@pytest.fixture(scope="module")
def softened():
    """Table II with K lowered (resonance near 22 Hz) and a 4 ms input delay (transport_delay)."""
    plant = PlantParameters.table_ii().with_values(K=K_SOFT)
    model = TransportModel(make_effects(["transport_delay"]))
    lm = linearise(model, plant, OP, {"transport_delay.tau": DELAY_S})
    return lm, decoupling_matrix(TransportModel(), plant, OP.r1, OP.r2)


# --------------------------------------------------------------------------- design files

def test_paper_design_holds_eq20_and_eq22(paper_design):
    ct, cv = paper_design.loops["tension_loop"], paper_design.loops["velocity_loop"]
    assert paper_design.sample_rate_hz == 500.0 and paper_design.sample_time == pytest.approx(2e-3)
    # eq. (20) written out from the paper's zeros, evaluated at 113 rad/s
    z1, z2 = -22.3 * 2 * np.pi * (0.1 + 1j), -58.9 * 2 * np.pi * (0.2 + 1j)
    s = 113j
    ref = (130 * (s / -z1 + 1) * (s / -np.conj(z1) + 1) / (s * (s / 1500 + 1))
           * (s / -z2 + 1) * (s / -np.conj(z2) + 1) * (s / 87.5 + 1) / ((s / 1200 + 1) ** 2 * (s / 179 + 1)))
    assert ct.frequency_response(np.array([113.0]))[0] == pytest.approx(ref, rel=1e-12)
    assert cv.frequency_response(np.array([36.0]))[0] == pytest.approx(10 * (36j / 10 + 1) / 36j, rel=1e-12)
    # one integrator per loop; the continuous polynomials have the paper's orders
    assert np.polyval(ct.denominator(), 0.0) == 0.0 and len(ct.numerator()) == 6 and len(ct.denominator()) == 6
    sch = paper_design.schedule
    assert (sch.velocity_startup_gain, sch.velocity_steady_gain, sch.tension_stopped_gain) == (2.0, 1.0, 0.25)
    assert paper_design.friction_bias.static_v == 0.0732 and paper_design.friction_bias.coulomb_v == 0.0610
    assert paper_design.reference.speed_m_s == 5.08 and paper_design.reference.tension_n == 0.28


def test_save_design_round_trips_with_transfer_functions(paper_design, tmp_path):
    out = write_design(paper_design, tmp_path / "sub" / "copy.toml")
    back = load_design(out)
    assert back == paper_design  # bit for bit, factor forms included
    assert [f.to_table() for s in back.tension_loop.sections for f in s.zeros] == \
        [{"freq_hz": 22.3, "re_over_im": 0.1}, {"freq_hz": 58.9, "re_over_im": 0.2}, {"rad_s": 87.5}]
    import tomllib

    table = tomllib.loads(out.read_text())
    for name, loop in paper_design.loops.items():
        t = table[name]
        np.testing.assert_allclose(t["numerator"], loop.numerator(), rtol=1e-15)
        np.testing.assert_allclose(t["denominator"], loop.denominator(), rtol=1e-15)
    assert not list(out.parent.glob(".*.tmp"))  # atomic write leaves no temporary behind
    # a tuned loop with programmatic factors (no source form) round-trips too
    from tapeid.control import Factor

    sec = paper_design.tension_loop.sections[1]
    pairs = [Factor(2 * np.pi * 61.0 * 1.01, 0.17 + k * 1e-3) for k in range(20)]
    tuned = [replace(sec, zeros=(f,), prewarp_rad_s=f.notch_rad_s) for f in pairs]
    for t in tuned:
        loop = paper_design.tension_loop
        moved = replace(paper_design, tension_sensor_gain=0.5,
                        tension_loop=replace(loop, sections=(loop.sections[0], t, loop.sections[2])))
        back = load_design(write_design(moved, tmp_path / "moved.toml"))
        assert back == moved
        assert back.tension_loop.sections[1].zeros[0].zeta == t.zeros[0].zeta  # bit for bit


def _edited(tmp_path, old, new, count=1):
    text = PAPER_DESIGN.read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, count))
    return path


@pytest.mark.parametrize("old, new, expect", [
    ("sample_rate_hz = 500.0", "sample_rate_hz = 500.0\nsampel_rate = 1", ["unknown key", "sampel_rate", "valid keys"]),
    ("[velocity_loop]\ngain = 10.0", "[velocity_looop]\ngain = 10.0",
     ["velocity_looop", "valid keys", "velocity_loop"]),
    ("poles = [{ rad_s = 179.0 }]", "poles = [{ rad_s = -179.0 }]", ["unstable block", "lead", "rad_s > 0"]),
    ("poles = [{ rad_s = 1200.0, count = 2 }]", "poles = [{ wn_rad_s = 1200.0, zeta = -0.1 }]",
     ["unstable block", "notch_59Hz", "zeta > 0"]),
    ("gain = 130.0", "gain = nan", ["[tension_loop].gain", "not a finite number"]),
    ("gain = 130.0", 'gain = "130"', ["[tension_loop].gain", "not a finite number"]),
    ("gain = 130.0", "gain = -130.0", ["[tension_loop].gain", "outside (0"]),
    ("poles = [{ rad_s = 179.0 }]", "poles = [{ rad_s = 179.0 }, { rad_s = 10.0 }, { rad_s = 20.0 }]",
     ["lead", "at most 2"]),
    ('source = "computed"', 'source = "guessed"', ["[radius].source", "measured", "computed"]),
    ("zeros = [{ rad_s = 87.5 }]", "zeros = [{ rad_s = 87.5, q = 1 }]", ["zeros[0]", "freq_hz, re_over_im"]),
    ("[velocity_loop]\ngain = 10.0", "[velocity_loop]\ngain = 10.0\nnumerator = [1.0, 11.0]",
     ["[velocity_loop].numerator", "does not match"]),
    ("settle_time_s = 0.1", "settle_time_s = 0.1\nhold = 1", ["[schedule]", "hold", "valid keys"]),
])
def test_bad_design_files_are_refused_naming_file_and_key(tmp_path, old, new, expect):
    path = _edited(tmp_path, old, new)
    with pytest.raises(ParameterError) as err:
        load_design(path)
    msg = str(err.value)
    assert str(path) in msg
    for e in expect:
        assert e in msg, msg


@pytest.mark.parametrize("block, key", [(None, "velocity_loop"), (None, "friction_bias"), ("tension_loop", "section"),
                                        ("radius", "min_tension_n")])
def test_missing_blocks_are_named(tmp_path, block, key):
    import tomli_w
    import tomllib

    data = tomllib.loads(PAPER_DESIGN.read_text())
    del (data if block is None else data[block])[key]
    path = tmp_path / "missing.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ParameterError) as err:
        load_design(path)
    msg = str(err.value)
    assert str(path) in msg and "missing" in msg and key in msg, msg


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_design(tmp_path / "none.toml")
    (tmp_path / "x.toml").write_text("format = \n")
    with pytest.raises(ParameterError, match="not a valid TOML"):
        load_design(tmp_path / "x.toml")


# --------------------------------------------------------------------------- discretisation

def test_prewarped_notch_centres_within_half_percent(paper_design):
    dd = discretize(paper_design)
    centres = notch_centres(paper_design.tension_loop, dd.tension, whole_loop=False)
    assert [c.section for c in centres] == ["notch_22Hz_integrator", "notch_59Hz"]
    for c in centres:
        print(f"{c.section}: continuous {c.continuous_rad_s / 2 / np.pi:.3f} Hz, discrete "
              f"{c.discrete_rad_s / 2 / np.pi:.3f} Hz ({100 * c.relative_error:.3f} %)")
        assert c.relative_error < 0.005
    # without prewarping the 59 Hz notch moves by more than 1 %: the prewarp is what holds it
    plain = notch_centres(paper_design.tension_loop, discretize(paper_design, prewarp=False).tension, whole_loop=False)
    assert plain[1].relative_error > 0.01
    # the 22 Hz notch of the whole cascade stays within 0.5 % as well
    whole = notch_centres(paper_design.tension_loop, dd.tension)
    assert whole[0].relative_error < 0.005


def test_discrete_parts_from_continuous_above_crossover_below_nyquist(paper_design):
    dd = discretize(paper_design)
    nyq = np.pi * paper_design.sample_rate_hz
    ten = compare(paper_design.tension_loop, dd.tension)
    vel = compare(paper_design.velocity_loop, dd.velocity, w_min=0.5)
    print(f"C_ten parts by 1 dB / 5 deg at {ten.parts_at_rad_s:.1f} rad/s "
          f"({ten.parts_at_rad_s / 2 / np.pi:.1f} Hz); C_vel at {vel.parts_at_rad_s:.1f} rad/s")
    assert 3 * 113.0 < ten.parts_at_rad_s < nyq
    below = ten.w_rad_s <= 113.0  # up to the crossover the cascade is within 0.2 dB and 0.5 deg
    assert np.max(np.abs(ten.mag_db[below])) < 0.2 and np.max(np.abs(ten.phase_deg[below])) < 0.5
    # the integrator's section is prewarped at 22 Hz: its low-frequency gain is off by tan(x)/x
    x = 2 * np.pi * paper_design.tension_loop.sections[0].prewarp_rad_s / (2 * np.pi) * paper_design.sample_time / 2
    assert ten.mag_db[0] == pytest.approx(20 * np.log10(np.tan(x) / x), abs=1e-3)
    plain = compare(paper_design.tension_loop, discretize(paper_design, prewarp=False).tension)
    assert plain.parts_at_rad_s < ten.parts_at_rad_s  # prewarping holds the cascade closer for longer
    assert vel.parts_at_rad_s > 10 * 36.0  # the PI agrees to near Nyquist (a pure warp of a flat gain)


def test_discrete_state_space_matches_biquads_and_steady_state_holds(paper_design):
    import control  # here, not at the top: the collection does not pay for it

    dd = discretize(paper_design)
    w = np.logspace(0, 3, 50)
    for loop in dd.loops.values():
        A, B, C, D = loop.state_space()
        sys = control.ss(A, B, C, D, dt=loop.T)
        h = np.squeeze(sys(np.exp(1j * w * loop.T)))
        np.testing.assert_allclose(h, loop.frequency_response(w), rtol=1e-9)
        x = loop.steady_state(1.7)
        np.testing.assert_allclose(A @ x, x, atol=1e-12)
        assert (C @ x)[0] == pytest.approx(1.7, rel=1e-12)
        assert np.min(np.abs(np.linalg.eigvals(A) - 1.0)) < 1e-12  # the integrator at z = 1


# --------------------------------------------------------------------------- loops and margins

def test_margins_agree_with_python_control(paper_design, nominal, softened):
    import control  # here, not at the top: the collection does not pay for it

    checked_ms = 0
    for lm, De in (nominal, softened):
        for discrete in (False, True):
            loops = loop_responses(lm, De, paper_design, discrete=discrete, w_rad_s=default_grid(paper_design, discrete, n=1500))
            for r in (loops.tension, loops.velocity):
                m = r.margins()
                gm, pm, sm, wpc, wgc, wms = control.stability_margins(r.to_frd(), returnall=True)
                assert len(wgc) == len(m.crossovers_rad_s)
                np.testing.assert_allclose(m.crossovers_rad_s, wgc, rtol=1e-3)
                np.testing.assert_allclose(m.phase_margins_deg, pm, atol=0.5)
                inner = np.asarray(m.phase_crossovers_rad_s) < r.w_rad_s[-1]
                np.testing.assert_allclose(np.asarray(m.phase_crossovers_rad_s)[inner], np.sort(wpc), rtol=1e-3)
                if np.isfinite(m.gm_db) and m.phase_crossover_rad_s < r.w_rad_s[-1]:
                    # (python-control does not look at the grid's end: a discrete loop at Nyquist)
                    k = np.argmin(np.abs(np.log(gm)))
                    assert m.gm_db == pytest.approx(20 * np.log10(gm[k]), abs=0.05)
                    assert m.phase_crossover_rad_s == pytest.approx(wpc[k], rel=1e-3)
                # python-control reports the interior local minima of |1 + L|: ours is one of them
                if r.w_rad_s[1] < m.ms_rad_s < r.w_rad_s[-2] and m.ms_rad_s < 2000.0:
                    k = np.argmin(np.abs(np.log(wms / m.ms_rad_s)))
                    assert wms[k] == pytest.approx(m.ms_rad_s, rel=2e-3)
                    assert m.ms_db == pytest.approx(-20 * np.log10(sm[k]), abs=0.05)
                    assert m.ms_db >= -20 * np.log10(np.min(sm)) - 0.05
                    checked_ms += 1
    assert checked_ms >= 4


def test_disk_margin_agrees_with_python_control(paper_design):
    """On the softened plant with the 4 ms delay as a Pade approximant, so that python-control
    can take the loop as a transfer function."""
    import control  # here, not at the top: the collection does not pay for it

    plant = PlantParameters.table_ii().with_values(K=K_SOFT)
    lm = linearise(TransportModel(), plant, OP)
    De = decoupling_matrix(TransportModel(), plant, OP.r1, OP.r2)
    keep = [i for i, n in enumerate(lm.state_names) if n not in ("r1", "r2", "theta1", "theta2")]
    pade = control.ss(control.tf(*control.pade(DELAY_S, 4)))
    P = control.ss(lm.A[np.ix_(keep, keep)], lm.B[keep], lm.C[:, keep], lm.D) * control.append(pade, pade)
    Ct = control.tf(paper_design.tension_loop.numerator(), paper_design.tension_loop.denominator())
    w = np.logspace(np.log10(0.5), 3.5, 3000)
    G = np.moveaxis(P(1j * w), -1, 0)
    ours = loop_responses((w, G), De, paper_design).tension_alone.margins()
    L = paper_design.tension_sensor_gain * Ct * control.tf(control.ss(P.A, P.B @ De, P.C, P.D @ De)[1, 1])
    dm, dgm, dpm = control.disk_margins(L, w)
    print(f"softened plant, 4 ms Pade delay, tension loop alone: disk margin {ours.disk_margin:.3f} "
          f"(python-control {dm:.3f}), disk GM {ours.disk_gm_db:.2f} dB, disk PM {ours.disk_pm_deg:.2f} deg")
    assert ours.disk_margin < 1.5
    assert ours.disk_margin == pytest.approx(dm, rel=1e-6)
    assert ours.disk_gm_db == pytest.approx(dgm, abs=1e-3) and ours.disk_pm_deg == pytest.approx(dpm, abs=1e-3)
    # the analytic (polynomial) margins of the same loop agree with ours between grid points
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(L, returnall=True)
    inside = (wgc > w[0]) & (wgc < w[-1])
    np.testing.assert_allclose(np.sort(wgc[inside]), ours.crossovers_rad_s, rtol=1e-4)
    np.testing.assert_allclose(pm[inside][np.argsort(wgc[inside])], ours.phase_margins_deg, atol=0.05)


def test_sensor_gain_puts_tension_crossover_at_113(paper_design, nominal, softened):
    import control  # here, not at the top: the collection does not pay for it

    figures = {}
    for label, (lm, De) in (("nominal", nominal), ("softened+delay", softened)):
        for discrete in (False, True):
            grid = default_grid(paper_design, discrete, n=2000)
            ch = tension_sensor_gain_for_crossover(lm, De, paper_design, 113.0, discrete=discrete, w_rad_s=grid)
            assert ch.margins.crossover_rad_s == pytest.approx(113.0, rel=1e-6)
            # independent: the loop is linear in the sensor gain, |L(j113)| = 1 from python-control
            loops = loop_responses(lm, De, ch.design, discrete=discrete, w_rad_s=np.unique(np.append(grid, 113.0)))
            mag = abs(np.interp(np.log(113.0), np.log(loops.w_rad_s), np.log(np.abs(loops.tension.L))))
            assert mag < 1e-4
            pm_ref = control.stability_margins(loops.tension.to_frd(), returnall=True)[1]
            assert np.min(np.abs(pm_ref - ch.pm_deg)) < 0.5
            figures[label, discrete] = ch
            print(f"{label:15s} discrete={discrete!s:5s} g_s = {ch.gain_v_per_n:.4f} V/N, crossover "
                  f"{ch.margins.crossover_rad_s:.1f} rad/s, PM {ch.pm_deg:.1f} deg (paper 45), "
                  f"GM {ch.margins.gm_db:.1f} dB at {ch.margins.phase_crossover_rad_s:.0f} rad/s, "
                  f"Ms {ch.margins.ms_db:.1f} dB, disk {ch.margins.disk_margin:.3f}")
    # the delay costs at least its phase at 113 rad/s on top of the resonance shift; the hold
    # costs about half a sample (113 * 1 ms = 6.5 deg) in every case
    lag_delay = np.degrees(113.0 * DELAY_S)
    assert figures["softened+delay", False].pm_deg < figures["nominal", False].pm_deg - lag_delay
    for label in ("nominal", "softened+delay"):
        drop = figures[label, False].pm_deg - figures[label, True].pm_deg
        assert np.degrees(113.0 * 1e-3) - 1.0 < drop < np.degrees(113.0 * 1e-3) + 1.5
    # the biproper C_ten (gain ~200 at high frequency) leaves |L| > 1 where the sampled loop's
    # phase passes -180 deg: negative gain margin on both, as the closed-loop poles confirm
    for label, (lm, De) in (("nominal", nominal), ("softened+delay", softened)):
        assert figures[label, True].margins.gm_db < 0
        assert not closed_loop_stability(lm, De, figures[label, True].design, discrete=True).stable


def test_crossover_gain_on_a_lagged_plant_leaves_the_sampled_loop_stable(paper_design):
    """With lags that roll the plant off, the 113 rad/s gain keeps the sampled loop stable (the
    shipped gain itself is checked on the lab's calibrated plant in tests/test_lab.py)."""
    plant = PlantParameters.table_ii().with_values(K=K_SOFT)
    model = TransportModel(make_effects(["amplifier_lag", "sensor_lag"]))
    lm = linearise(model, plant, OP, {"amplifier_lag.tau": 0.003, "sensor_lag.tau": 0.005})
    De = decoupling_matrix(TransportModel(), plant, OP.r1, OP.r2)
    ch = tension_sensor_gain_for_crossover(lm, De, paper_design, 113.0, discrete=True)
    m = ch.margins
    vel = loop_responses(lm, De, ch.design, discrete=True).velocity.margins()
    print(f"lagged reference plant: g_s = {ch.gain_v_per_n:.4f} V/N, PM {ch.pm_deg:.1f} deg at 113 rad/s, "
          f"GM {m.gm_db:.1f} dB, Ms {m.ms_db:.1f} dB, disk {m.disk_margin:.3f}; velocity loop "
          f"{vel.crossover_rad_s:.1f} rad/s, PM {vel.pm_deg:.1f} deg")
    assert closed_loop_stability(lm, De, ch.design, discrete=True).stable
    assert m.gm_db > 0 and 0 < ch.pm_deg < 90
    assert 30.0 < vel.crossover_rad_s < 45.0  # the paper's "about 36 rad/s"


def test_velocity_loop_crossover_and_startup_doubling(paper_design, nominal):
    lm, De = nominal
    base = loop_responses(lm, De, paper_design).velocity.margins()
    fast = loop_responses(lm, De, paper_design, gains=(2.0, 1.0)).velocity.margins()
    print(f"velocity loop: crossover {base.crossover_rad_s:.1f} rad/s (paper about 36), "
          f"PM {base.pm_deg:.1f} deg; doubled: {fast.crossover_rad_s:.1f} rad/s")
    assert 30.0 < base.crossover_rad_s < 45.0
    assert 1.7 * base.crossover_rad_s < fast.crossover_rad_s < 2.1 * base.crossover_rad_s


def test_closed_loop_poles_agree_with_gain_margin(paper_design, nominal):
    """State-space poles (ZOH plant + biquads) against the frequency-domain gain margin."""
    lm, De = nominal
    assert closed_loop_stability(lm, De, paper_design).stable  # continuous: phase never reaches -180
    m = loop_responses(lm, De, paper_design, discrete=True).tension.margins()
    assert m.gm_db < 0  # the biproper C_ten keeps |L| > 1 up to Nyquist on the rigid model
    assert not closed_loop_stability(lm, De, paper_design, discrete=True).stable
    below = closed_loop_stability(lm, De, paper_design, discrete=True, gains=(1.0, 10 ** ((m.gm_db - 3) / 20)))
    above = closed_loop_stability(lm, De, paper_design, discrete=True, gains=(1.0, 10 ** ((m.gm_db + 3) / 20)))
    assert below.stable and not above.stable
    # eq. (21): with the tension loop closed, T follows T_ref at low frequency
    ls = loop_responses(lm, De, paper_design)
    assert abs(ls.tension_closed()[0, 1, 1]) == pytest.approx(1.0, abs=1e-3)
    assert np.abs(ls.closed_loop()[0]) == pytest.approx(np.eye(2), abs=2e-2)


def test_measured_sampled_response_gives_the_same_loops(paper_design, softened):
    """A response measured from 500 Hz data is the sampled plant: used as it is, no second hold."""
    from types import SimpleNamespace

    from tapeid.control import zoh_frequency_response

    lm, De = softened
    w = default_grid(paper_design, True, n=800)
    measured = SimpleNamespace(freqs_hz=w / (2 * np.pi), response=zoh_frequency_response(lm, paper_design.sample_time, w))
    a = loop_responses(measured, De, paper_design, discrete=True).tension
    b = loop_responses(lm, De, paper_design, discrete=True, w_rad_s=w).tension
    np.testing.assert_allclose(a.L, b.L, rtol=1e-12)
    # the hold approximation on the continuous response (aliases neglected) agrees to 1 % and
    # 0.2 deg up to an eighth of Nyquist, and is off by more than 20 % towards Nyquist
    c = loop_responses((w, lm.response(w / (2 * np.pi))), De, paper_design, discrete=True).tension
    ratio = c.L / b.L
    low = w < np.pi / paper_design.sample_time / 8
    assert np.max(np.abs(np.abs(ratio[low]) - 1)) < 0.01 and np.max(np.abs(np.angle(ratio[low], deg=True))) < 0.2
    assert np.min(np.abs(ratio)) < 0.8


def test_loop_inputs_are_checked(paper_design, nominal):
    lm, De = nominal
    with pytest.raises(ParameterError, match="2x2"):
        loop_responses(lm, np.eye(3), paper_design)
    with pytest.raises(ParameterError, match="schedule factors"):
        loop_responses(lm, De, paper_design, gains=(1.0, -1.0))
    w = np.logspace(0, 3, 10)
    G = lm.response(w / 2 / np.pi)
    G[4, 1, 1] = np.nan
    with pytest.raises(ParameterError, match="not finite at"):
        loop_responses((w, G), De, paper_design)
    with pytest.raises(ParameterError, match="shape"):
        loop_responses((w, G[:, :1]), De, paper_design)
    with pytest.raises(ParameterError, match="outside the plant's frequency grid"):
        tension_sensor_gain_for_crossover((w, lm.response(w / 2 / np.pi)), De, paper_design, 5000.0)
    with pytest.raises(ParameterError, match="zero or not finite"):
        margins_from_response(w, np.zeros(10))


# --------------------------------------------------------------------------- run-time laws

def test_schedule_phases_on_raised_cosine(paper_design):
    sch = paper_design.schedule
    t = np.arange(0, 0.6, 0.002)
    rise = paper_design.reference.rise_time_s
    t0 = 0.05
    x = np.clip((t - t0) / rise, 0, 1)
    v = paper_design.reference.speed_m_s * 0.5 * (1 - np.cos(np.pi * x))
    ph = schedule_phases(t, v, sch)
    names = np.array(PHASES)[ph]
    assert set(names[t <= t0]) == {"stopped"}
    moving = (t > t0 + 0.01) & (t < t0 + rise + sch.settle_time_s - 0.003)
    assert set(names[moving]) == {"startup"}
    assert set(names[t > t0 + rise + sch.settle_time_s + 0.003]) == {"steady"}
    kv, kt = schedule_gains(ph, sch)
    assert kv[0] == kv[moving][0] == 2.0 and kv[-1] == 1.0 and kt[0] == 0.25 and kt[moving][0] == 1.0
    # stopping again: tension gain divided by four once the reference is back at rest
    ph2 = schedule_phases(t, v[::-1].copy(), sch)
    assert PHASES[ph2[-1]] == "stopped" and schedule_gains(ph2, sch)[1][-1] == 0.25
    assert kt[-1] == sch.tension_steady_gain < 1.0
    with pytest.raises(ParameterError, match="increase"):
        schedule_phases(t[::-1], v, sch)


def test_friction_bias_eq30(paper_design):
    fb = paper_design.friction_bias
    u = np.array([0.5, -0.5, 0.5, -0.5, 0.0])
    w = np.array([1.0, 1.0, 50.0, -50.0, -7.12])
    np.testing.assert_allclose(friction_bias_v(u, w, fb), [0.0732, -0.0732, 0.0610, -0.0610, -0.0610])
    assert np.all(friction_bias_v(u, w, replace(fb, enabled=False)) == 0.0)


def test_radius_computation_eq34(paper_design):
    r10, r20 = 13e-3, 19e-3
    r1 = np.linspace(10e-3, 21e-3, 12)
    r2 = np.sqrt(r10**2 + r20**2 - r1**2)  # eq. (32): the tape area is conserved
    V = 5.0
    c1, c2 = computed_radii(V / r1, V / r2, r10, r20)
    np.testing.assert_allclose(c1, r1, rtol=1e-12)
    np.testing.assert_allclose(c2, r2, rtol=1e-12)
    setting = paper_design.radius
    held = update_radii((r10, r20), 5.0 / 0.015, 5.0 / 0.0178, 0.01, (r10, r20), setting, 0.002)
    assert held == (r10, r20)  # tension below min_tension_n: no update
    new = update_radii((r10, r20), V / r1[3], V / r2[3], 0.28, (r10, r20), replace(setting, filter_time_s=0.0), 0.002)
    assert new == pytest.approx((r1[3], r2[3]), rel=1e-12)
    # filtered: r1 moves by dt/(tau + dt) of the way, r2 keeps the area of eq. (32)
    f1, f2 = update_radii((r10, r20), V / r1[3], V / r2[3], 0.28, (r10, r20), setting, 0.002)
    a = 0.002 / (setting.filter_time_s + 0.002)
    assert f1 == pytest.approx(r10 + a * (r1[3] - r10), rel=1e-12)
    assert f1**2 + f2**2 == pytest.approx(r10**2 + r20**2, rel=1e-12)
    with pytest.raises(ParameterError, match="same direction"):
        computed_radii(1.0, -1.0, r10, r20)


# --------------------------------------------------------------------------- sampled plant

def test_zoh_plant_with_fractional_delay_matches_continuous_simulation():
    """The exact hold + fractional-delay discretisation against scipy integrating the continuous
    plant under the held, delayed input, sample by sample."""
    from scipy.integrate import solve_ivp

    from tapeid.control import frozen_state_space, zoh_plant

    tau, T = 0.0031, 0.002
    lm = linearise(TransportModel(make_effects(["transport_delay"])), PlantParameters.table_ii(), OP,
                   {"transport_delay.tau": tau})
    A, B, C, _ = frozen_state_space(lm)
    Ad, Bd, Cd, Dd = zoh_plant(lm, T)
    rng = np.random.default_rng(1)
    n = 25
    u = rng.normal(size=(n, 2))
    x = np.zeros(A.shape[0])
    z = np.zeros(Ad.shape[0])
    y_c, y_d = [], []
    for k in range(n):
        y_c.append(C @ x)
        y_d.append(Cd @ z + Dd @ u[k])
        z = Ad @ z + Bd @ u[k]
        split = k * T + tau % T
        for a, b in ((k * T, split), (split, (k + 1) * T)):
            j = int(math.floor(((a + b) / 2 - tau) / T))  # the held sample reaching the plant
            uk = u[j] if 0 <= j < n else np.zeros(2)
            x = solve_ivp(lambda t, xx: A @ xx + B @ uk, (a, b), x, rtol=1e-11, atol=1e-13).y[:, -1]  # noqa: B023
    y_c, y_d = np.array(y_c), np.array(y_d)
    assert np.max(np.abs(y_c - y_d)) < 1e-8 * np.max(np.abs(y_c))
    assert np.max(np.abs(y_c[:2])) == 0.0  # nothing arrives before the 3.1 ms delay
