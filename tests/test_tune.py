"""Controller auto-tuning (issue 5): specs, plant set, NLP, independent verification, CLI."""

import argparse
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import DESIGNS, PAPER_DESIGN, PAPER_FIT_JSON, TUNE_SPEC, tool

from tapeid.control import load_design
from tapeid.errors import ParameterError, SolverError
from tapeid.tune import (
    InfeasibleSpecError,
    PlantSet,
    RadiusPlant,
    RegionTooWide,
    TuningNLP,
    apply,
    confidence_region,
    convex_tune,
    detuned_starts,
    fit_at,
    load_fit,
    load_spec,
    loop_functions,
    margin_disc,
    members_at,
    plant_set_for,
    reference_margins,
    region_draws,
    robust_tune,
    spec_from_dict,
    tune,
    verify,
)

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

SPEC = str(TUNE_SPEC)


#: ``tapeid identify datasets/paper-fig4 --json`` (the real fit of the lab's calibrated Fig. 4
#: plant: K, D, tau, sensor_lag.tau, amplifier_lag.tau), stored once; see tests/data/README.md.
FIT = PAPER_FIT_JSON
figures = tool("readme_figures")  # README.md quotes the robust tunings of this module


def _fit_doc(drop_effect=None):
    doc = json.loads(FIT.read_text())
    if drop_effect:
        doc["model"]["effects"].pop(drop_effect)
        doc["params"].pop("tau" if drop_effect == "transport_delay" else f"{drop_effect}.tau", None)
    return doc


@pytest.fixture(scope="module")
def fit_path():
    return FIT


def test_fixture_is_the_fit_of_paper_fig4():
    """The stored fit recovers the lab's calibration (tapeid/lab/_calibration.py) within 2 %."""
    f = load_fit(FIT)
    assert f.effects == ("amplifier_lag", "sensor_lag", "transport_delay")
    assert f["K"] == pytest.approx(600.0, rel=0.02)            # air entrainment K_eff = 600 N/m
    assert f["tau"] == pytest.approx(0.002, rel=0.02)          # 2 ms delay
    assert f["sensor_lag.tau"] == pytest.approx(0.006, rel=0.02)
    assert f["amplifier_lag.tau"] == pytest.approx(0.003, rel=0.02)


@pytest.fixture(scope="module")
def spec():
    return load_spec(SPEC)


@pytest.fixture(scope="module")
def plants(spec, fit_path):
    return plant_set_for(spec, load_fit(fit_path), str(fit_path))


@pytest.fixture(scope="module")
def paper_check(spec, plants):
    return verify(spec.start, plants)


def _spec_dict():
    return tomllib.loads(open(SPEC, encoding="utf-8").read())


# ------------------------------------------------------------------ spec and plant set

def test_spec_loads_the_paper_structure_with_its_starting_values(spec, plants):
    keys = {p.key: p for p in spec.parameters}
    assert keys["tension_loop.gain"].start == 130.0
    assert keys["tension_loop.notch_22Hz_integrator.zeros[0].freq_hz"].start == pytest.approx(22.3)
    assert keys["tension_loop.notch_59Hz.zeros[0].re_over_im"].start == pytest.approx(0.2)
    assert keys["velocity_loop.pi.zeros[0].rad_s"].start == pytest.approx(10.0)
    r = [(p.r1 * 1e3, p.r2 * 1e3) for p in plants.nominal]
    assert r[0] == pytest.approx((9.75, 20.850), abs=1e-3)     # reel 1 empty, tape length of the fit's radii
    assert r[1][0] == pytest.approx(r[1][1]) == pytest.approx(16.276, abs=1e-3)
    assert r[2] == pytest.approx((20.850, 9.75), abs=1e-3)
    # the schedule's cases at every radius: steady (tension gain 0.7), start-up on the stiff tape
    assert [(p.case, p.velocity_gain, p.tension_gain) for p in plants.plants[3::3]] == [
        ("steady", 1.0, 0.7), ("start-up, no air film", 2.0, 1.0)]
    stiff = plants.plants[6].continuous
    assert stiff.delay == pytest.approx(plants.plants[0].delay)


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["goals"].update(bandwidth=3), ["unknown key", "bandwidth"]),
    (lambda d: d["parameters"]["tension_loop"]["gain"].update(lower=500.0, upper=100.0),
     ["gain", "lower = 500 > upper = 100"]),
    (lambda d: d["parameters"]["tension_loop"].update({"notch_22Hz_integrator.zeros[0].depth": {"lower": 1, "upper": 2}}),
     ["depth", "not tunable"]),
    (lambda d: d["parameters"]["velocity_loop"].update({"pid.zeros[0].rad_s": {"lower": 1, "upper": 2}}),
     ["no section 'pid'"]),
    (lambda d: d["parameters"]["velocity_loop"]["gain"].update(lower=20.0), ["start value 10", "[lower, upper] = [20, 100]"]),
    (lambda d: d["goals"]["tension_loop"].update(pm_deg=120.0), ["pm_deg", "120"]),
    (lambda d: d["plant"]["case"][0].update(tension_gian=0.7), ["[[plant.case]] #1", "unknown key", "tension_gian"]),
    (lambda d: d["goals"].update(hold_velocity_crossover=False), ["velocity_crossover_max_ratio",
                                                                  "needs hold_velocity_crossover"]),
])
def test_bad_specs_raise_naming_the_key(tmp_path, edit, words):
    d = _spec_dict()
    edit(d)
    with pytest.raises(ParameterError) as exc:
        spec_from_dict(d, "tune.toml", base=DESIGNS)
    for w in words:
        assert w in str(exc.value)


def test_a_plant_file_that_does_not_match_the_spec_is_refused(tmp_path, spec):
    p = tmp_path / "nodelay.json"
    p.write_text(json.dumps(_fit_doc("transport_delay")))
    with pytest.raises(ParameterError, match=r"required_effects.*transport_delay"):
        plant_set_for(spec, load_fit(p))
    d = _spec_dict()
    d["plant"]["radius"] = [{"label": "huge", "r1_mm": 30.0, "r2_mm": 10.0}]
    s = spec_from_dict(d, "tune.toml", DESIGNS)
    good = tmp_path / "fit.json"
    good.write_text(json.dumps(_fit_doc()))
    with pytest.raises(ParameterError, match=r"'huge': r1 = 30 mm does not match the fitted plant"):
        plant_set_for(s, load_fit(good))
    d = _spec_dict()
    d["plant"]["case"][1]["plant"] = {"Kk": 2000.0}
    with pytest.raises(ParameterError, match=r"start-up, no air film'.plant: unknown plant parameter.*Kk"):
        plant_set_for(spec_from_dict(d, "tune.toml", DESIGNS), load_fit(good))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ParameterError, match="not a JSON fit"):
        load_fit(tmp_path / "bad.json")


def test_sampled_plant_state_space_matches_its_frequency_response(plants):
    p = plants.plants[0]
    A, B, C, _ = p.state_space()
    w = np.array([3.0, 113.0, 900.0])
    H = np.array([C @ np.linalg.solve(np.exp(1j * x * p.T) * np.eye(len(A)) - A, B) for x in w])
    assert np.max(np.abs(H - p.frequency_response(w))) < 1e-12
    # the hold adds half a sample of delay at low frequency: d22 lags the continuous (frozen-radius)
    # model with its delay by w T / 2 = 1 mrad at 1 rad/s
    from tapeid.control import FROZEN_STATES
    from tapeid.model import transfer_matrix
    lin = p.continuous
    keep = [i for i, s in enumerate(lin.state_names) if s not in FROZEN_STATES]
    g = transfer_matrix(lin.A[np.ix_(keep, keep)], lin.B[keep] @ p.De, lin.C[:, keep], lin.D,
                        [1.0 / (2 * np.pi)], lin.delay)[0]
    lag = np.angle(p.frequency_response([1.0])[0, 1, 1] / g[1, 1])
    assert lag == pytest.approx(-0.001, abs=1e-5)


# ------------------------------------------------------------------ the paper's controller

def test_paper_controller_on_the_fitted_plant(paper_check, plants, spec):
    t = {m.radius: m for m in paper_check.of("tension_loop")}
    v = {m.radius: m for m in paper_check.of("velocity_loop")}
    # Section III-B: "PM about 45 deg at a crossover of 113 rad/s"; velocity crossover about 36 rad/s
    # (design/paper.toml's tension_sensor_gain is set for 113 rad/s on the calibrated plant at
    # 13/19 mm; the fit's radii 12.2/19.5 mm are close to it)
    wc = [t[r].crossover_rad_s for r in ("reel 1 empty", "mid", "reel 1 full")]
    assert wc == pytest.approx([117.9, 108.9, 100.1], abs=0.2)
    pm = [t[r].pm_deg for r in ("reel 1 empty", "mid", "reel 1 full")]
    assert pm == pytest.approx([31.8, 37.9, 40.3], abs=0.2)    # misses PM >= 45 at every radius
    assert [t[r].gm_db for r in t] == pytest.approx([6.87, 7.39, 10.86], abs=0.02)
    assert [t[r].ms_db for r in t] == pytest.approx([5.88, 4.98, 5.06], abs=0.02)
    assert v["mid"].crossover_rad_s == pytest.approx(34.9, abs=0.2)
    assert v["reel 1 full"].crossover_rad_s < 0.75 * v["mid"].crossover_rad_s  # De does not hold it
    assert paper_check.crossover("tension_loop") == pytest.approx(100.1, abs=0.2)
    # stable at every member, with the schedule's cases; on the stiff tape at start-up its margins
    # are small (PM 4 deg at reel 1 empty)
    assert paper_check.stable
    stiff = paper_check.of("tension_loop", "start-up, no air film")
    assert [m.pm_deg for m in stiff] == pytest.approx([4.0, 15.7, 12.5], abs=0.3)
    assert not paper_check.meets(spec.goals)


def test_verification_agrees_with_python_control(paper_check, plants, spec):
    ref = reference_margins(spec.start, plants.plants[0], "tension_loop")
    m = paper_check.of("tension_loop")[0]
    assert ref["pm_deg"] == pytest.approx(m.pm_deg, abs=0.05)
    assert ref["wgc"] == pytest.approx(m.crossover_rad_s, rel=1e-4)
    assert ref["disk_margin"] == pytest.approx(m.disk_margin, rel=1e-3)
    refv = reference_margins(spec.start, plants.plants[0], "velocity_loop")
    mv = paper_check.of("velocity_loop")[0]
    assert refv["gm_db"] == pytest.approx(mv.gm_db, abs=0.01)
    assert refv["pm_deg"] == pytest.approx(mv.pm_deg, abs=0.05)


def test_verification_agrees_with_the_control_loops_module(paper_check, plants, spec):
    """tapeid.control._loops (another implementation of eq. (21) and the ZOH plant) gives the same."""
    from tapeid.control import _loops as loops
    for i, p in enumerate(plants.nominal):
        theirs = {m.loop: m for m in loops.loop_margins(p.continuous, p.De, spec.start, discrete=True)
                  if m.condition == "other_closed"}
        for mine in (m for m in paper_check.margins if m.radius == p.label and not m.case):
            t = theirs[mine.loop]
            assert mine.crossover_rad_s == pytest.approx(t.crossover_rad_s, rel=1e-4)
            assert mine.pm_deg == pytest.approx(t.pm_deg, abs=0.05)
            assert mine.gm_db == pytest.approx(t.gm_db, abs=0.02)
            assert mine.ms_db == pytest.approx(t.ms_db, abs=0.02)
            assert mine.disk_margin == pytest.approx(t.disk_margin, rel=1e-3)
        cs = loops.closed_loop_stability(p.continuous, p.De, spec.start, discrete=True)
        assert paper_check.max_pole_radius[i] == pytest.approx(cs.worst, rel=1e-9)


# ------------------------------------------------------------------ tuning through the CLI

@pytest.fixture(scope="module")
def tuned(fit_path, tmp_path_factory):
    from tapeid.commands._tune import register
    out = tmp_path_factory.mktemp("tuned") / "tuned.toml"
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["tune", SPEC, "--plant", str(fit_path), "-o", str(out), "--json"])
    return args, out


def test_tuned_design_meets_the_goals_by_independent_verification(tuned, capsys, spec, plants, paper_check):
    args, out = tuned
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["design"] == str(out) and doc["solver_status"]
    assert len(doc["margins"]) == 18                      # 2 loops x 3 radii x 3 cases
    for m in doc["margins"]:
        g = spec.goals[m["loop"]] if not m["case"] else (
            next(c for c in spec.cases if c.label == m["case"]).goals or spec.goals)[m["loop"]]
        assert m["pm_deg"] >= g.pm_deg and m["gm_db"] >= g.gm_db and m["ms_db"] <= g.ms_db
    d = load_design(out)  # numerator/denominator checked against the sections on load
    assert "numerator" in open(out).read()
    chk = verify(d, plants)
    assert chk.stable and chk.meets(spec.goals)
    wc = chk.crossover("tension_loop")
    assert wc == pytest.approx(doc["crossover_rad_s"]["tension_loop"], rel=1e-6)
    # the verified (lowest) crossover is the one maximised: at least the paper's 100.1 rad/s, and
    # within 3 % of the best a 100-start search of the structure finds (102.6 rad/s, 11 of the
    # 54 verified designs of benchmarks/bench_tune.py --search-only, seeds 1 and 2)
    assert wc >= paper_check.crossover("tension_loop")
    assert wc >= 0.97 * 102.6
    # the nominal goals (PM >= 45 deg, GM >= 6 dB, Ms <= 6 dB) at every radius, where the paper's misses PM
    for m in chk.of("tension_loop"):
        assert m.pm_deg >= 45.0 and m.gm_db >= 6.0 and m.ms_db <= 6.0
    # the velocity crossover held within [1, 2] x the start's at every radius
    for mine, start in zip(chk.of("velocity_loop"), paper_check.of("velocity_loop")):
        assert start.crossover_rad_s * 0.99 <= mine.crossover_rad_s <= 2.02 * start.crossover_rad_s
    # the verification agrees with python-control on the tuned loops
    ref = reference_margins(d, plants.plants[2], "tension_loop")
    m = chk.of("tension_loop")[2]
    assert ref["pm_deg"] == pytest.approx(m.pm_deg, abs=0.05) and ref["wgc"] == pytest.approx(wc, rel=1e-3)


def test_tuned_tension_loop_beats_the_paper_at_every_radius_by_python_control(tuned, plants, spec):
    """Issue 26, item 1: on the fitted plant, python-control on the exact discrete loop (the ZOH
    sample with the fitted delay as a delay line, the velocity loop closed): the tuned tension
    crossover at least the paper's design's at every radius (117.9 / 108.9 / 100.1 rad/s), with
    PM >= 45 deg, GM >= 6 dB and Ms <= 6 dB there."""
    args, out = tuned
    if not out.exists():
        assert args.func(args) == 0
    d = load_design(out)
    for p in plants.nominal:
        mine = reference_margins(d, p, "tension_loop")
        paper = reference_margins(spec.start, p, "tension_loop")
        assert mine["crossover_rad_s"] >= paper["crossover_rad_s"], p.label
        assert mine["pm_deg"] >= 45.0 and mine["gm_db"] >= 6.0 and mine["ms_db"] <= 6.0, (p.label, mine)
    # python-control's gain margin includes the Nyquist end point, as the verification's
    paper_empty = reference_margins(spec.start, plants.nominal[0], "tension_loop")
    assert paper_empty["gm_db"] == pytest.approx(6.87, abs=0.02) and paper_empty["wpc"] == pytest.approx(math.pi / 0.002)
    assert paper_empty["crossover_rad_s"] == pytest.approx(117.9, abs=0.2)
    assert paper_empty["ms_db"] == pytest.approx(5.88, abs=0.02)


def _settle(t, ok, t0):
    bad = np.nonzero(~ok)[0]
    return 0.0 if not len(bad) else (math.inf if bad[-1] + 1 >= len(t) else float(t[bad[-1] + 1] - t0))


def test_tuned_design_meets_table_i_in_the_lab(tuned):
    """Nonlinear closed loop on the calibrated Fig. 4 plant, the design's gain schedule: start-up
    at three radius pairs against Table I, and the steady tension noise against the paper's."""
    from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, startup, steady
    _, out = tuned
    assert out.exists(), "the tuning test (which writes the tuned design) must run first"
    radii = ((0.013, 0.019), (0.020, 0.0114), (0.0115, 0.01995))
    std = {}
    for name, design in (("paper", load_design(PAPER_DESIGN)), ("tuned", load_design(out))):
        lab = Lab.create(design, PAPER_FIG4_EFFECTS)
        res = startup(lab, radii=radii, duration_s=0.6, hold_s=0.02)
        std[name] = float(steady(lab, duration_s=2.0).runs[0]["T_true"].std())
        if name == "tuned":
            assert res.ok                                       # no slack, no over-tension
            speed, tension = [], []
            for run in res.runs:
                t, V, T = run.t, run["V_true"], run["T_true"]
                speed.append(_settle(t, np.abs(V - 5.08) <= 0.05 * 5.08, 0.02))
                tension.append(_settle(t, np.abs(T - 0.28) <= 0.15 * 0.28, 0.02))
                assert T.max() <= 0.56 and T.min() > 0.05
            assert max(speed) < 0.150                           # 96, 102, 96 ms (the paper's: 98, 104, 98)
            assert max(tension) < 0.120                         # 46, 88, 46 ms (the paper's: 46, 84, 64)
    assert std["tuned"] <= std["paper"]                         # 2.11 mN against 2.49 mN


# ------------------------------------------------------------------ canonical and infeasible problems

def _canonical(tmp_path, k=1.0, n_delay=2, T=0.002, pm=45.0, gm=6.0):
    """Decoupled integrators k/s behind a delay of n_delay samples, gain-only compensators."""
    start = tmp_path / "gain.toml"
    text = open(PAPER_DESIGN, encoding="utf-8").read()
    d = tomllib.loads(text)
    d["tension_sensor_gain"] = 1.0
    for lp, g in (("tension_loop", 30.0), ("velocity_loop", 2.0)):
        d[lp] = {"gain": g, "section": [{"name": "k", "zeros": [], "poles": []}]}
    import tomli_w
    start.write_text(tomli_w.dumps(d))
    sd = {"format": "tapeid-tune/1", "name": "canonical", "start": str(start),
          "plant": {"radius": [{"label": "one", "r1_mm": 16.0, "r2_mm": 16.0}]},
          "goals": {"hold_velocity_crossover": False, "tension_loop": {"pm_deg": pm, "gm_db": gm, "ms_db": 6.0}},
          "grid": {"points": 400, "w_min_rad_s": 1.0}, "solver": {"starts": 1, "max_iter": 100},
          "parameters": {"tension_loop": {"gain": {"lower": 1.0, "upper": 1000.0}}}}
    spec = spec_from_dict(sd, "canonical.toml")
    rp = RadiusPlant("one", 0.016, 0.016, T, np.eye(2), np.diag([1.0, k]) * T, np.zeros((2, 2)), np.eye(2),
                     n_delay, np.eye(2), n_delay * T, None)
    return spec, PlantSet((rp,), None, "canonical")


def test_canonical_integrator_with_delay_gain_only_optimum(tmp_path):
    spec, plants = _canonical(tmp_path)
    T, n = 0.002, 2
    # exact sampled loop: L = K T z^-n / (z - 1); the optimum gain puts L on the margin disc (or the
    # Ms circle), found here by bisection on a very fine grid, independently of the NLP
    sigma, rho = margin_disc(spec.goals["tension_loop"])
    w = np.geomspace(1.0, math.pi / T, 200000)
    z = np.exp(1j * w * T)

    def ok(K):
        L = K * T * z ** (-n) / (z - 1)
        return np.min(np.abs(L - sigma)) >= rho and np.min(np.abs(1 + L)) >= 10 ** (-6 / 20)

    lo, hi = 1.0, 1000.0
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    K_star = lo
    wc_star = 2 / T * math.asin(K_star * T / 2)  # |L| = K T / (2 sin(wT/2)) = 1
    nlp = TuningNLP(spec, plants, inflate=1.0)
    sol = nlp.solve(nlp.start_vector([30.0], 100.0))
    assert sol.feasible
    assert sol.values[0] == pytest.approx(K_star, rel=0.01)
    assert sol.crossover_rad_s == pytest.approx(wc_star, rel=0.01)
    cv = convex_tune(spec, plants, spec.start)
    assert cv.status == "optimal" and cv.least_slack >= -1e-6
    assert cv.values[0] == pytest.approx(K_star, rel=0.01)


def test_canonical_sampled_integrator_closed_form_optimum(tmp_path):
    """Sampled integrator k/s behind the hold, gain-only: L(e^{jwT}) = K k T/(z - 1) runs on the
    vertical line Re L = -K k T/2 (L = -KkT/2 (1 + j cot(wT/2))), which touches the margin disc
    only at its right end -1/GM on the real axis (at Nyquist). So K* = 2/(GM k T) in closed form
    (when 1/GM < 1 - 1/Ms, the Ms circle is slack), and w_c* = (2/T) asin(K* k T/2)."""
    T, k, gm_db = 0.002, 2.0, 8.0
    spec, plants = _canonical(tmp_path, k=k, n_delay=0, T=T, gm=gm_db)
    K_star = 2 * 10 ** (-gm_db / 20) / (k * T)
    wc_star = 2 / T * math.asin(K_star * k * T / 2)
    nlp = TuningNLP(spec, plants, inflate=1.0)
    sol = nlp.solve(nlp.start_vector([100.0], 150.0))
    assert sol.status == "Solve_Succeeded" and sol.feasible
    assert sol.values[0] == pytest.approx(K_star, rel=0.01)          # 199.05
    assert sol.crossover_rad_s == pytest.approx(wc_star, rel=0.01)   # 409.5 rad/s
    assert "1571 rad/s" in sol.binding and "PM/GM disc" in sol.binding
    cv = convex_tune(spec, plants, spec.start)
    assert cv.status == "optimal"
    assert cv.values[0] == pytest.approx(K_star, rel=0.01)


def test_convex_layer_gives_a_certified_start_fast(fit_path):
    """On the nominal plant set (three radii, no schedule cases: the detuned paper design, the
    convex layer's start, violates the stiff start-up case's goals, and a tangent-plane step cannot
    repair that) with the low-frequency gain floor at 0.4 of the start design's, the convex
    layer's design is certified by the independent verification and holds the floor."""
    d = _spec_dict()
    d["plant"].pop("case")
    d["goals"]["hold_tension_gain_fraction"] = 0.4
    spec = spec_from_dict(d, "tune.toml", DESIGNS)
    plants = plant_set_for(spec, load_fit(fit_path))
    paper_check = verify(spec.start, plants)
    hold = [m.crossover_rad_s for m in paper_check.of("velocity_loop")]
    nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio)
    d0 = apply(spec.start, spec.parameters, np.exp(detuned_starts(spec, plants, nlp, 100.0)[0][:-1]))
    cv = convex_tune(spec, plants, d0, hold)
    assert cv.elapsed_s < 2.0 and cv.iterations >= 2 and cv.status == "optimal"
    assert cv.least_slack >= -1e-5                      # tangent planes are inside the true discs
    assert cv.floor_slack >= 0.0
    dc = apply(spec.start, spec.parameters, cv.values)
    chk = verify(dc, plants)
    assert chk.stable and chk.meets(spec.goals)         # certified by the independent verification
    assert min(m.crossover_rad_s for m in chk.of("velocity_loop")) >= min(hold) * 0.999
    # the floor, checked independently on a fine grid below 20 rad/s: |L_ten| >= 0.4 x the paper's
    w = np.geomspace(1.0, 20.0, 300)
    for p in plants.plants:
        ratio = np.abs(loop_functions(dc, p)(w)[0]) / np.abs(loop_functions(spec.start, p)(w)[0])
        assert ratio.min() >= 0.4 * 0.999


def test_convex_layer_names_the_gain_floor_it_cannot_hold(spec, plants, paper_check):
    """design/tune.toml's floor (0.6 x the paper's |L_ten| below 20 rad/s) cannot hold with the
    poles fixed at the detuned start and the margins at every member: the error says so."""
    hold = [m.crossover_rad_s for m in paper_check.of("velocity_loop")]
    nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio)
    d0 = apply(spec.start, spec.parameters, np.exp(detuned_starts(spec, plants, nlp, 100.0)[0][:-1]))
    with pytest.raises(SolverError, match=r"hold_tension_gain_fraction = 0.6.*radius '.*', [0-9.]+ rad/s"):
        convex_tune(spec, plants, d0, hold)


def test_infeasible_spec_names_the_binding_constraint(tmp_path):
    spec, plants = _canonical(tmp_path, pm=85.0)
    sd = {"format": "tapeid-tune/1", "name": "infeasible", "start": str(spec.start_path),
          "plant": {"radius": [{"label": "one", "r1_mm": 16.0, "r2_mm": 16.0}]},
          "goals": {"hold_velocity_crossover": False, "tension_loop": {"pm_deg": 85.0, "gm_db": 30.0, "ms_db": 0.5}},
          "grid": {"points": 100}, "solver": {"starts": 1, "max_iter": 40},
          "parameters": {"tension_loop": {"gain": {"lower": 20.0, "upper": 1000.0}}}}
    spec = spec_from_dict(sd, "infeasible.toml")
    with pytest.raises(InfeasibleSpecError) as exc:
        tune(spec, plants)
    msg = str(exc.value)
    assert "binding constraint" in msg and "tension_loop" in msg and "radius 'one'" in msg and "rad/s" in msg
    assert "best margins reached" in msg and "PM" in msg
    assert exc.value.best is not None


def test_a_fit_with_a_measurement_delay_is_refused_by_the_tuner_with_the_reason(tmp_path, spec):
    doc = _fit_doc()
    doc["model"]["effects"]["measurement_delay"] = {"tau": 0.0015}
    p = tmp_path / "mdelay.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ParameterError, match=r"measurement delay of 1.5 ms.*input only"):
        plant_set_for(spec, load_fit(p))


# ------------------------------------------------------------------ robust tuning (issue 26, item 2)

def test_the_confidence_region_is_the_fits_own():
    fit = load_fit(FIT)
    region = confidence_region(fit, 0.95)
    assert region.names == fit.names
    from scipy.stats import chi2  # here, not at the top: the collection does not pay for it

    assert region.radius == pytest.approx(math.sqrt(chi2.ppf(0.95, 5)))   # 3.327 for five parameters
    assert region.radius == pytest.approx(3.3272, abs=1e-4)
    # the standard errors are the larger of Fisher's and the scatter between runs (K: 0.51 N/m, not 0.26)
    assert np.sqrt(np.diag(region.covariance)) == pytest.approx(fit.se, rel=1e-12)
    assert region.half_widths()[0] == pytest.approx(region.radius * fit.se[0])
    Sinv = np.linalg.inv(region.covariance)
    corners = region.corners()
    assert len(corners) == 10
    for c in corners:  # on the region's boundary
        d = c - region.centre
        assert d @ Sinv @ d == pytest.approx(region.radius ** 2, rel=1e-9)
    draws = region_draws(region, 200, seed=1)
    d = draws - region.centre
    assert draws.shape == (200, 5) and np.all(np.einsum("ij,jk,ik->i", d, Sinv, d) <= region.radius ** 2)
    assert np.std(d[:, 0]) > 0.3 * fit.se[0]                            # not collapsed on the centre
    # a parameter set rebuilds the fit: K in the plant table, tau the transport delay's
    theta = region.centre.copy()
    theta[0], theta[2] = 600.0, 0.0025
    f2 = fit_at(fit, theta)
    assert f2.plant.K == 600.0 and f2.effect_params["transport_delay.tau"] == 0.0025
    assert f2.linear_model().delay == pytest.approx(0.0025)
    with pytest.raises(ParameterError, match="confidence level"):
        confidence_region(fit, 1.5)
    with pytest.raises(ParameterError, match="K = -1 .*positive"):
        fit_at(fit, [-1.0, *theta[1:]])
    wide = confidence_region(replace(fit, se=np.asarray(fit.se) * 10), 0.95)
    assert wide.half_widths() == pytest.approx(10 * region.half_widths())


@pytest.fixture(scope="module")
def robust(fit_path, tmp_path_factory):
    """``tapeid tune --robust 0.95 --json`` on the stored fit of paper-fig4."""
    from tapeid.commands._tune import register
    out = tmp_path_factory.mktemp("robust") / "robust.toml"
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["tune", SPEC, "--plant", str(fit_path), "-o", str(out), "--json", "--robust", "0.95", "-q"])
    return args, out


def test_robust_tuning_holds_the_goals_over_the_confidence_region(robust, capsys, spec, plants):
    args, out = robust
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    rb = doc["robust"]
    assert rb["level"] == 0.95 and rb["corners"] == 10
    w = rb["worst"]
    assert set(w) == {"loop", "radius", "pm_deg", "gm_db", "ms_db", "params"}
    assert set(w["params"]) == {"K", "D", "tau", "sensor_lag.tau", "amplifier_lag.tau"}
    g = spec.goals["tension_loop"]
    for loop, v in rb["loops"].items():
        gl = spec.goals[loop]
        assert v["worst"]["pm_deg"] >= gl.pm_deg and v["worst"]["gm_db"] >= gl.gm_db and v["worst"]["ms_db"] <= gl.ms_db
        assert v["worst"]["pm_deg"] <= v["nominal"]["pm_deg"] and v["worst"]["ms_db"] >= v["nominal"]["ms_db"]
    # paper-fig4's region is narrow (K +- 0.29 %, tau +- 1.2 %): the worst case costs a fraction of a degree
    assert rb["loops"]["tension_loop"]["nominal"]["pm_deg"] - w["pm_deg"] < 1.0
    # an independent check: 200 parameter sets drawn inside the region, the tuned design at every radius
    d = load_design(out)
    fit = load_fit(FIT)
    region = confidence_region(fit, 0.95)
    draws = region_draws(region, 200, seed=7)
    members = members_at(plants, fit, draws, "draw")
    chk = verify(d, PlantSet(tuple(members), fit, "draws"), n=4000)
    assert chk.stable
    drawn = chk.of("tension_loop", None)
    assert len(drawn) == 600                                            # 200 draws x 3 radii
    for m in drawn:
        assert m.pm_deg >= g.pm_deg and m.gm_db >= g.gm_db and m.ms_db <= g.ms_db, (m.radius, m.case)
    # ... python-control on the exact discrete loop agrees on the worst draw and on the worst corner
    worst = min(drawn, key=lambda m: m.pm_deg)
    ref = reference_margins(d, next(p for p in members if (p.label, p.case) == (worst.radius, worst.case)),
                            "tension_loop")
    assert ref["pm_deg"] == pytest.approx(worst.pm_deg, abs=0.1) and ref["pm_deg"] >= g.pm_deg
    corner = members_at(plants, fit, [list(w["params"].values())], "worst corner")
    ref = reference_margins(d, next(p for p in corner if p.label == w["radius"]), w["loop"])
    assert ref["pm_deg"] == pytest.approx(w["pm_deg"], abs=0.1) and ref["ms_db"] == pytest.approx(w["ms_db"], abs=0.05)


def _widened(fit, **half_widths):
    """``fit`` with the standard errors that give each named parameter the relative half-width given over the 95 % region."""
    se = np.asarray(fit.se, dtype=float).copy()
    c = confidence_region(fit, 0.95).radius
    for name, frac in half_widths.items():
        k = fit.names.index(name.replace("__", "."))
        se[k] = frac * fit.values[k] / c
    return replace(fit, se=se)


def test_robust_tuning_on_a_wide_spring_costs_crossover_and_holds_the_goals(spec, plants):
    """A logs-only fit's spring, K +- 10 % over the region (the time-domain fit of two start-ups: 662 +- 52 N/m)."""
    fit = _widened(load_fit(FIT), K=0.10)
    rb = robust_tune(spec, fit, 0.95)
    assert rb.rounds >= 2                            # the nominal design misses PM at the soft-spring corner
    doc = rb.to_json()
    for loop, v in doc["loops"].items():
        gl = spec.goals[loop]
        assert v["worst"]["pm_deg"] >= gl.pm_deg and v["worst"]["gm_db"] >= gl.gm_db and v["worst"]["ms_db"] <= gl.ms_db
    assert doc["worst"]["params"]["K"] < 0.95 * fit["K"]  # the soft spring is the worst case
    wc = [m.crossover_rad_s for m in rb.result.tuned_check.of("tension_loop")]
    assert max(wc) < 135.0                           # robustness costs bandwidth (nominal tuning: 139 / 119 / 103)
    # independently: 200 parameter sets drawn inside the region, every radius
    members = members_at(plants, fit, region_draws(rb.region, 200, seed=3), "draw")
    chk = verify(rb.result.tuned, PlantSet(tuple(members), fit, "draws"), n=4000)
    g = spec.goals["tension_loop"]
    assert chk.stable
    for m in chk.of("tension_loop", None):
        assert m.pm_deg >= g.pm_deg and m.gm_db >= g.gm_db and m.ms_db <= g.ms_db, (m.radius, m.case)
    tl = doc["loops"]["tension_loop"]["worst"]
    stale = figures.stale("tests/test_tune.py::test_robust_tuning_on_a_wide_spring_costs_crossover_and_holds_the_goals",
                          {"rounds": rb.rounds, "worst_pm": tl["pm_deg"], "worst_gm": tl["gm_db"], "worst_ms": tl["ms_db"],
                           "crossovers": wc})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)


def test_a_region_too_wide_to_tune_for_is_refused_naming_the_parameter(spec):
    """A logs-only fit's lags: a steady run does not identify them (the time-domain fit names both)."""
    fit = _widened(load_fit(FIT), K=0.10, sensor_lag__tau=1.5)
    with pytest.raises(RegionTooWide) as exc:
        robust_tune(spec, fit, 0.95)
    msg = str(exc.value)
    assert exc.value.parameter == "sensor_lag.tau"
    assert "nonpositive values of sensor_lag.tau" in msg and "(150 %)" in msg and "multisine" in msg
    with pytest.raises(ParameterError, match="confidence level"):
        robust_tune(spec, fit, 0.2)
