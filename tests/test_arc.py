"""Adaptive ripple cancellation (section IV, Figs. 8-10) on the lab: the paper's setting, the
stability region, the automatic phase over a whole reel, and "off" changing nothing."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest
from conftest import PAPER_DESIGN

from tapeid.commands import _lab as lab_command
from tapeid.control import ARC_OFF, PAPER_ARC, ArcSettings, arc_plant, load_design
from tapeid.data import load_dataset
from tapeid.errors import ParameterError
from tapeid.lab import (
    PAPER_FIG4_EFFECTS,
    Lab,
    automatic,
    convergent_gains,
    line_growth_rate,
    parse_arc,
    reduction,
    ripple,
    search_arc_phases,
    searched_arc,
    steady_runs,
)
from tapeid.model import OperatingPoint

ECCENTRIC = "reel_eccentricity:e1=2e-5,e2=2e-5,phase1=0.3,phase2=1.1"
#: Section IV: "reel-2 full and tape-up on reel-1", at the paper's speed.
R1, R2, SPEED = 0.0114, 0.0200, -5.08
RUN_S, SETTLED_S = 1.5, 1.0


@pytest.fixture(scope="module")
def lab():
    return Lab.create(load_design(PAPER_DESIGN), PAPER_FIG4_EFFECTS + (ECCENTRIC,))


@pytest.fixture(scope="module")
def plant_at_paper_radii(lab):
    return arc_plant(lab.model, lab.plant, lab.design, OperatingPoint(R1, R2, SPEED, 0.28), lab.closed_loop.effect_params)


def _db(a, b):
    return 20 * math.log10(a / b)


def test_paper_setting_against_this_plant_and_the_automatic_phase(lab, plant_at_paper_radii):
    pl = plant_at_paper_radii
    # the rotation frequencies of section IV: about 71 Hz (reel 1, nearly empty) and 40 Hz (reel 2 full)
    assert pl.freqs_hz == pytest.approx((70.9, 40.4), abs=0.1)
    # this plant's phases there; the paper's phi_1 = 44 deg lies 79 deg from it (inside the 90 deg
    # region but near its edge), phi_2 = 180 deg lies 53 deg from it
    assert pl.phase_deg == pytest.approx((122.7, -126.5), abs=0.5)
    off_1 = abs((44.0 - pl.phase_deg[0] + 180) % 360 - 180)
    off_2 = abs((180.0 - pl.phase_deg[1] + 180) % 360 - 180)
    assert off_1 == pytest.approx(78.7, abs=0.5) and off_2 == pytest.approx(53.5, abs=0.5)
    pl.check(PAPER_ARC)  # inside the region: accepted
    k = convergent_gains(lab, pl.operating_point)
    auto = ArcSettings(phi_deg=pl.phase_deg, k=k)
    off, paper, on = steady_runs(lab, [None, PAPER_ARC, auto], r1=R1, r2=R2, speed=SPEED, duration_s=RUN_S)
    r_off, r_paper, r_on = (ripple(r, SETTLED_S) for r in (off, paper, on))
    assert r_off.std == pytest.approx(0.030, abs=0.003)  # the ripple without ARC (Fig. 9(a))
    # the paper's setting: reel 2's line goes (the phase is 53 deg off), reel 1's hardly moves with
    # its k_1 = 0.06 (cos 79 deg and |P_1| = 0.037 N/V make the adaptation some 10 s slow)
    assert _db(r_off.lines[1], r_paper.lines[1]) > 20
    assert _db(r_off.lines[0], r_paper.lines[0]) < 6
    assert 1 - r_paper.std / r_off.std < 0.58
    # phi_i at this plant's phase, k_i for a 0.2 s adaptation: at least the paper's 58 % and 20 dB
    assert 1 - r_on.std / r_off.std >= 0.80
    assert _db(r_off.lines[0], r_on.lines[0]) >= 20 and _db(r_off.lines[1], r_on.lines[1]) >= 20
    assert on.ok and np.max(np.abs(on["arc1"])) < 0.5  # a modest feedforward [V]


def test_stability_condition_on_the_lab(lab, plant_at_paper_radii):
    """Reel 2 alone: phi_2 within 90 deg of the plant phase converges, 120 deg off diverges."""
    pl = plant_at_paper_radii
    psi = pl.phase_deg[1]
    k2 = convergent_gains(lab, pl.operating_point)[1]
    inside = ArcSettings(phi_deg=(0.0, psi + 60.0), k=(0.0, k2))
    outside = ArcSettings(phi_deg=(0.0, psi + 120.0), k=(0.0, k2))
    off, r_in, r_out = steady_runs(lab, [None, inside, outside], r1=R1, r2=R2, speed=SPEED, duration_s=RUN_S)
    line_off = ripple(off, SETTLED_S).lines[1]
    assert ripple(r_in, SETTLED_S).lines[1] < 0.1 * line_off
    lines = [ripple(r_out, a, a + 0.1).lines[1] for a in (0.0, 0.1, 0.2)]
    assert lines[0] < lines[1] < lines[2]  # growing: unstable
    assert ripple(r_out, SETTLED_S).lines[1] > 5 * line_off
    assert not r_out.ok and r_in.ok  # the tape goes slack or over 0.6 N
    # the region computed on the LTI form of the loop: the lab's verdicts, and about +-90 deg
    assert pl.spectral_radius(inside.phi_deg, inside.k) < 1.0 < pl.spectral_radius(outside.phi_deg, outside.k)
    lo, hi = pl.stable_phases(2, k2)
    assert lo == pytest.approx(psi - 87, abs=3) and hi == pytest.approx(psi + 85, abs=3)
    with pytest.raises(ParameterError, match=r"outside the stability region.*phi_2 in \(-213.5, -41.5\) deg.*no gain k > 0"):
        pl.check(outside)
    k_limit = pl.largest_gain(2, psi)
    assert k_limit == pytest.approx(0.356, rel=0.02) and k_limit > 5 * k2  # "sufficiently small" k
    with pytest.raises(ParameterError, match=f"k_2 < {k_limit:.3g} at this phi"):
        pl.check(ArcSettings(phi_deg=(0.0, psi), k=(0.0, 1.3 * k_limit)))
    below = ArcSettings(phi_deg=(0.0, psi), k=(0.0, 0.7 * k_limit))
    above = ArcSettings(phi_deg=(0.0, psi), k=(0.0, 1.3 * k_limit))
    pl.check(below)
    r_below, r_above = steady_runs(lab, [below, above], r1=R1, r2=R2, speed=SPEED, duration_s=RUN_S)
    assert r_below.ok and ripple(r_below, SETTLED_S).lines[1] < 0.1 * line_off  # the lab agrees
    assert not r_above.ok


@pytest.fixture(scope="module")
def searches(lab):
    """The paper's procedure on the lab (section IV): each reel's ARC alone at k = 0.06, 2 s trials."""
    return search_arc_phases(lab, r1=R1, r2=R2, speed=SPEED)


def _inside(phi, lo, hi):
    return (phi - lo) % 360 < (hi - lo) % 360


def _diff(a, b):
    """a - b [deg], wrapped to [-180, 180)."""
    return (a - b + 180) % 360 - 180


def test_the_papers_phase_search_on_the_lab(lab, searches, plant_at_paper_radii):
    pl = plant_at_paper_radii
    s1, s2 = searches
    # a 30 deg scan and 5 bisections per boundary, to 1 deg
    assert [len(s.trials) for s in searches] == [22, 22]
    # the instability boundaries found on the lab, and phi at their average
    assert s1.boundaries_deg == pytest.approx((27.9, -165.5), abs=1.0)
    assert s2.boundaries_deg == pytest.approx((149.4, -37.0), abs=1.0)
    assert (s1.phi_deg, s2.phi_deg) == pytest.approx((111.2, -123.8), abs=1.0)
    # against the exact region of arc.py on the linearised plant (lab minus model): reel 2's ends
    # 1.7 and 4.3 deg above; reel 1's lower end 5.0 deg below, its upper end 17.9 deg below (the
    # radii drift in a 2 s trial; see the 1 s trials below)
    assert [_diff(a, b) for a, b in zip(s2.boundaries_deg, s2.model_region_deg)] == pytest.approx([1.7, 4.3], abs=1.0)
    assert [_diff(a, b) for a, b in zip(s1.boundaries_deg, s1.model_region_deg)] == pytest.approx([-5.0, -17.9], abs=1.5)
    assert _diff(s1.phi_deg, pl.phase_deg[0]) == pytest.approx(-11.5, abs=1.0)
    assert _diff(s2.phi_deg, pl.phase_deg[1]) == pytest.approx(2.7, abs=1.0)
    # each trial's verdict: adapting inside the boundaries, diverging outside
    for s in searches:
        for tr in s.trials:
            if min(abs(_diff(tr.phi_deg, b)) for b in s.boundaries_deg) > 2:
                assert (tr.rate_per_s < 0) == _inside(tr.phi_deg, *s.boundaries_deg)
    # the paper's numbers lie inside this lab's regions (phi_1 = 44 deg 16 deg from an edge)
    assert _inside(44.0, *s1.boundaries_deg) and _inside(180.0, *s2.boundaries_deg)
    # shorter trials (1 s, radii nearly still): reel 1's upper boundary moves onto arc.py's
    short = search_arc_phases(lab, r1=R1, r2=R2, speed=SPEED, trial_s=1.0)[0]
    assert _diff(short.boundaries_deg[1], s1.model_region_deg[1]) == pytest.approx(-0.9, abs=1.5)


def test_the_must_show_with_the_papers_procedure_and_gains(lab, searches):
    """Searched phi, k = 0.06 (the paper's procedure and gains) from the paper's radii, 10 s run."""
    arc = searched_arc(searches)
    assert arc.k == (0.06, 0.06)
    off, on, paper = steady_runs(lab, [None, arc, PAPER_ARC], r1=R1, r2=R2, speed=SPEED, duration_s=10.0)
    assert on.ok and paper.ok
    # after 2 s of adaptation, over the window [2, 4) s (r2 = 19.2 to 18.3 mm): the paper's 58 %
    # and 20 dB on both lines
    red = reduction(ripple(off, 2.0, 4.0), ripple(on, 2.0, 4.0))
    assert red.std_fraction == pytest.approx(0.888, abs=0.01) and red.std_fraction >= 0.58
    assert red.lines_db[0] == pytest.approx(23.6, abs=1.0) and red.lines_db[0] >= 20
    assert red.lines_db[1] >= 30
    # but in 1 s windows reel 1's line sits at 17-22 dB up to 8 s: a 2.5-3.5 mN residual of the
    # slow (k = 0.06) adaptation following the drifting radii, which turns between windows
    per_s = [reduction(ripple(off, a, a + 1), ripple(on, a, a + 1)) for a in range(2, 8)]
    assert [r.lines_db[0] for r in per_s] == pytest.approx([19.7, 19.5, 17.4, 17.9, 19.3, 21.6], abs=1.0)
    assert min(r.std_fraction for r in per_s) > 0.87 and min(r.lines_db[1] for r in per_s) > 30
    # the paper's literal phi (44, 180 deg): reel 1's line is down 20 dB only from 7 s on (its phi is
    # 67 deg from the searched one, so it adapts at a third of the rate); reel 2's at once
    lit = [reduction(ripple(off, a, a + 1), ripple(paper, a, a + 1)) for a in range(10)]
    assert next(a for a, r in enumerate(lit) if r.lines_db[0] >= 20) == 7
    assert lit[6].lines_db[0] < 17 and lit[7].lines_db[0] > 25
    lit_window = reduction(ripple(off, 2.0, 4.0), ripple(paper, 2.0, 4.0))
    assert lit_window.std_fraction == pytest.approx(0.639, abs=0.01) and lit_window.lines_db[0] < 8


def test_line_growth_rate_reads_the_arc_mode(lab, plant_at_paper_radii):
    """Reel 2 alone: the log-linear rate of the measured line has the sign of the exact region's verdict."""
    pl = plant_at_paper_radii
    psi = pl.phase_deg[1]
    runs = steady_runs(lab, [ArcSettings(phi_deg=(0.0, psi + o), k=(0.0, 0.06)) for o in (-120, 0)],
                       r1=R1, r2=R2, speed=SPEED, duration_s=2.0)
    grow, decay = (line_growth_rate(r, 2) for r in runs)
    assert grow > 0.5 and decay < -2.0
    assert pl.spectral_radius((0.0, psi - 120), (0.0, 0.06)) > 1 > pl.spectral_radius((0.0, psi), (0.0, 0.06))
    with pytest.raises(ParameterError, match="need >= 3"):
        line_growth_rate(runs[0], 2, start_s=1.5)


def test_automatic_phase_over_a_whole_reel(lab):
    """Reel 2 full to nearly empty at 5.08 m/s (20.7 s): >= 80 % less ripple at every radius."""
    plant = lab.plant
    area = plant.r_outer**2 + plant.r_inner**2
    r2a, r2b = 0.0210, 0.0103
    r1a = math.sqrt(area - r2a**2)
    duration = math.pi * (r2a**2 - r2b**2) / plant.thickness / abs(SPEED)
    auto = automatic(lab, (r1a, math.sqrt(area - r2b**2)), area, SPEED)
    assert len(auto.schedule) == 12
    off, on = steady_runs(lab, [None, auto], r1=r1a, r2=r2a, speed=SPEED, duration_s=duration)
    assert on["r2_true"][-1] < 0.0105 and on["r1_true"][-1] > 0.0205
    reductions = []
    for a in np.arange(1.0, duration - 1.0, 1.0):
        reductions.append(1 - ripple(on, a, a + 1).std / ripple(off, a, a + 1).std)
    assert min(reductions) >= 0.80
    assert on.ok


def test_arc_off_changes_nothing_and_settings_are_checked(lab):
    rt = lab.closed_loop.runtime
    q_default = rt.parameters(R1, R2)
    q_off = rt.parameters(R1, R2, arc=ArcSettings(enabled=False, phi_deg=(10.0, 20.0), k=(1.0, 1.0)))
    base, off = steady_runs(lab, [None, ARC_OFF], r1=R1, r2=R2, speed=SPEED, duration_s=0.3)
    assert np.array_equal(base["u1"], off["u1"]) and np.array_equal(base["T"], off["T"])
    assert not np.array_equal(q_default, q_off)  # the numbers differ, the loop does not use them
    with pytest.raises(ParameterError, match="ARC k"):
        ArcSettings(k=(-0.1, 0.06))
    with pytest.raises(ParameterError, match="increasing r1"):
        ArcSettings(schedule=((0.02, 0.0, 0.0), (0.01, 0.0, 0.0)))
    with pytest.raises(ParameterError, match="speed = 0"):
        arc_plant(lab.model, lab.plant, lab.design, OperatingPoint(R1, R2, 0.0, 0.28), lab.closed_loop.effect_params)


def test_cli_arc_experiment_and_refusal(tmp_path, capsys):
    p = argparse.ArgumentParser(prog="tapeid")
    lab_command.register(p.add_subparsers(dest="command", required=True))
    effects = [a for e in PAPER_FIG4_EFFECTS + (ECCENTRIC,) for a in ("--effect", e)]
    base = ["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "arc", *effects, "--r1", str(R1), "--r2", str(R2),
            "--speed", str(SPEED), "--duration", "0.6"]
    args = p.parse_args(base + ["--arc=-126,120:0.06,0.06", "-o", str(tmp_path / "bad")])
    with pytest.raises(ParameterError, match=r"outside the stability region.*reel 1: phi_1 = -126 deg.*"
                                             r"phi_1 in \(33.7, 211.7\) deg"):
        args.func(args)
    assert not (tmp_path / "bad").exists()
    args = p.parse_args(base + ["--arc=122,-126:1.3,0.1", "-o", str(tmp_path / "ok")])
    assert args.func(args) == 0
    ds = load_dataset(tmp_path / "ok")
    assert ds.truth["arc_phi_deg"] == [122.0, -126.0] and "arc1" in ds.runs[0].signals
    with pytest.raises(ParameterError, match="PHI1,PHI2"):
        parse_arc("fast", Lab.create(load_design(PAPER_DESIGN), (), compile=False), R1, R2, SPEED)
    # the paper's procedure from the CLI: the search on the lab, then the run with its phi
    capsys.readouterr()
    args = p.parse_args(base + ["--arc=search", "-o", str(tmp_path / "search")])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "reel 1, k = 0.06: lab boundaries phi = 27.9 and -165.5 deg (22 trials) -> phi_1 = 111.2 deg" in out
    assert "phi_2 = -123.8 deg" in out
    assert load_dataset(tmp_path / "search").truth["arc_phi_deg"] == pytest.approx([111.2, -123.8], abs=0.05)
