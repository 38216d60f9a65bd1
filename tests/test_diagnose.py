"""The diagnosis (issue 6): none on nominal data, the delay on a second generator's data, the chain
on paper-fig4, inadequate data reported as such, truth never read, the blind-check harness, the
residual tests (whiteness, independence from the injection) of the nominal model, and no spurious
effect on tests/test_report.py's synthetic plant. Issue 13: `unexplained` with the remaining gap
placed and described (load cell: T only; idler roller: V and T), the measurement delay told from
the input delay, three effects at once, other operating points and tapes, and an operating point
missing or contradicting the runs."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import DATASETS
from generator2_files import make_dataset
from test_diagnose_schema import check_report
from test_report import make_dataset as report_make_dataset

from tapeid.artefacts import write_dataset_folder
from tapeid.commands._diagnose import EXIT_INADEQUATE, register
from tapeid.data import load_dataset, write_dataset
from tapeid.diagnose import blinded, diagnose, gather, run_blindcheck, which


@pytest.fixture(scope="module")
def nominal(nominal_noise):
    return diagnose(nominal_noise)


@pytest.fixture(scope="module")
def delayed(tmp_path_factory):
    """Second generator (tapeid.generator2), transport delay 6 ms, 20 noise-injection runs."""
    path = tmp_path_factory.mktemp("g2") / "delay"
    truth = make_dataset(path, {"transport_delay": {"tau": 0.006}}, seed=11)
    return truth, diagnose(load_dataset(path))


@pytest.fixture(scope="module")
def fig4(paper_fig4):
    ds = paper_fig4
    # the scoring (not the diagnosis) reads the truth: the effects the lab's calibration used
    expected = set(ds.truth["effect_names"])
    return expected, diagnose(ds)


def test_nominal_data_give_none_and_a_misfit_near_one(nominal):
    assert nominal.adequacy.ok
    assert nominal.best == "none"
    assert nominal.chain == ()
    r = nominal.result
    # the nominal model agrees with its own data within their uncertainty: RMS standardised residual ~ 1
    assert 0.7 < r.baseline_assessment.misfit < 1.5
    assert r.baseline_assessment.rel_rms_uT < 0.05
    assert not any(c.significant for c in r.ranking)
    assert all(c.shrink < 0.2 for c in r.ranking)
    # noise runs at one speed: Coulomb friction cannot be tested, and the report says so
    assert "coulomb_friction" in nominal.adequacy.untestable
    assert "wrong K" in nominal.adequacy.testable["air_entrainment"]
    # no frequency-domain gap on the u->T channels
    assert not [g for g in nominal.gaps if g.channel in ("u1->T", "u2->T")]


def test_nominal_model_on_nominal_data_passes_the_residual_tests(nominal):
    """A good model on noisy data: the replayed tension residual is white and no channel's
    residual is correlated with its injected signal (tests at the 1 % level, 25 lags)."""
    (tests,) = [t for t in nominal.residuals if t.model == "nominal"]
    assert [c.channel for c in tests.channels] == ["u1->V", "u2->V", "u1->T", "u2->T"]
    assert tests.alpha == 0.01 and tests.lags == 25
    for c in tests.channels:
        assert c.independence.dof == 51 and c.independence.p_value > 0.05 and not c.flagged
        # the residuals' variance is the noise's: the normalised cross-correlations stay within ~3/sqrt(N)
        assert max(map(abs, c.independence.correlation)) < 3.5 / np.sqrt(c.independence.n)
    for name in ("u1->T", "u2->T"):
        w = tests.channel(name).whiteness
        assert w.dof == 25 and w.passed and w.p_value > 0.02
    assert tests.channel("u1->V").whiteness is None  # differenced encoder counts: coloured by construction
    j = nominal.to_json()["residual_tests"]["nominal"]
    assert [c["flagged"] for c in j["channels"]] == [False] * 4


def test_second_generator_delay_found_with_tau_within_25_percent(delayed):
    truth, d = delayed
    assert d.adequacy.ok
    assert d.best == "transport_delay"
    tau = d.fitted("transport_delay")["tau"]
    assert tau == pytest.approx(truth["params"]["tau"], rel=0.25)
    assert tau == pytest.approx(0.006, abs=0.0005)  # in fact much closer than 25 %
    top = d.result.ranking[0]
    assert top.effect == "transport_delay" and top.shrink > 0.9
    assert d.chain == ("transport_delay",)  # one effect, and nothing else significant after it
    assert d.result.final_assessment.misfit < 1.5
    # where: a phase gap in the u->T channels growing to > 90 deg by 100 Hz
    phase = [g for g in d.gaps if g.channel in ("u1->T", "u2->T") and g.quantity == "phase"]
    assert phase and max(abs(g.size) for g in phase) > 90
    check_report(d.to_json())


def test_paper_fig4_chain_finds_every_calibrated_effect_and_closes_the_gap(fig4):
    expected, fig4 = fig4
    assert fig4.adequacy.ok
    assert len(expected) >= 2 and "air_entrainment" in expected
    assert set(fig4.chain) == expected
    j = fig4.to_json()["chain"]
    assert j["gap_uT_shrink"] >= 0.8
    assert j["shrink"] >= 0.8
    # each step shrinks the misfit of the model before it
    for step in j["steps"]:
        assert step["misfit_after"] < step["misfit_before"]
        assert step["shrink"] == pytest.approx(1 - step["misfit_after"] / step["misfit_before"])
    # the stiffness the data show is far below the nominal 2010 N/m (the 47 -> 22 Hz shift)
    assert fig4.fitted("air_entrainment")["K_eff"] < 1000.0
    check_report(fig4.to_json())
    # the nominal model fails the residual tests: its tension residual follows both injections
    nominal = next(t for t in fig4.residuals if t.model == "nominal")
    for name in ("u1->T", "u2->T"):
        c = nominal.channel(name)
        assert c.flagged and c.independence.p_value < 1e-12 and c.independence.statistic > 1000
        assert not c.whiteness.passed
    # the final chain model (the calibration's four effects) passes them: with the initial state
    # estimated per run (the air film is not at its trim when a record starts) its tension
    # residual is white and no channel's residual follows its injection at the 1 % level
    final = next(t for t in fig4.residuals if t.model == "final")
    for name in ("u1->T", "u2->T"):
        assert final.channel(name).independence.statistic < 0.02 * nominal.channel(name).independence.statistic
        assert final.channel(name).whiteness.passed
    assert not any(c.flagged for c in final.channels)


def test_report_generator_plant_gives_its_delay_and_no_spurious_lag(tmp_path):
    """tests/test_report.py's linear plant (4 ms delay, ZOH, encoder-differenced speeds, little
    speed noise): the delay alone brings the misfit to ~1 and nothing joins it. The speed average
    used to be divided out of the data at the base frequency only, 8 % wrong on u->V at 100 Hz by
    the alias terms; a 0.5 ms amplifier lag then absorbed the error (misfit 2.56 -> 1.01)."""
    path = report_make_dataset(tmp_path / "report-plant", seed=1)
    ds = load_dataset(path)
    ev = gather(ds)
    r = which(ev, ds, ["transport_delay", "amplifier_lag"])
    assert [c.effect for c in r.chain] == ["transport_delay"]
    assert r.final.values["transport_delay.tau"] == pytest.approx(0.004, rel=0.02)
    a = r.final_assessment
    assert 0.7 < a.misfit < 1.2
    assert a.chi2["frf_V"] / a.dof["frf_V"] < 1.3  # was 24 with the data-side correction


def test_the_diagnosis_never_reads_the_truth_and_the_cli_json_matches_the_spec(tmp_path, nominal, capsys):
    shipped = load_dataset(DATASETS / "nominal-noise")
    assert shipped.truth["seed"] == 1 and blinded(shipped).truth is None
    blind = write_dataset_folder(blinded(shipped), tmp_path / "nominal-noise")
    assert load_dataset(blind).truth is None and "[truth]" not in (blind / "dataset.toml").read_text()
    parser = argparse.ArgumentParser(prog="tapeid")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["diagnose", str(blind), "--json", "-q"])
    assert args.func(args) == 0
    other = json.loads(capsys.readouterr().out)
    check_report(other)
    ref = nominal.to_json()
    assert other["best"] == ref["best"] == "none"
    assert other["dataset"] == "nominal-noise"
    assert [e["effect"] for e in other["ranking"]] == [e["effect"] for e in ref["ranking"]]
    for a, b in zip(other["ranking"], ref["ranking"]):
        assert a["misfit_after"] == pytest.approx(b["misfit_after"], rel=1e-9)


def _rewrite(src: Path, dst: Path, edit) -> Path:
    ds = load_dataset(src)
    runs = []
    for k, run in enumerate(ds.runs):
        cols = {"t": np.asarray(run.t), **{c: np.array(v) for c, v in run.signals.items()}}
        cols = edit(k, cols)
        runs.append(({"file": f"run-{k:02d}.csv", "kind": run.kind, "r1": run.r1, "r2": run.r2}, cols))
    return write_dataset(dst, ds.name + "-edited", ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point)


def _short(k, cols):
    return {c: v[:200] for c, v in cols.items()}


def _unexcited(k, cols):
    cols["d1"] = np.zeros_like(cols["d1"])
    cols["d2"] = np.zeros_like(cols["d2"])
    return cols


def _slack(k, cols):
    cols["T"][100:300] = 0.0
    return cols


def _saturated(k, cols):
    cols["u1"] = np.minimum(cols["u1"], np.percentile(cols["u1"], 60))
    return cols


@pytest.mark.parametrize("edit, words", [(_short, "too short"), (_unexcited, "unexcited"),
                                         (_slack, "slack"), (_saturated, "saturated")])
def test_inadequate_data_are_reported_not_diagnosed(tmp_path, edit, words):
    path = _rewrite(DATASETS / "nominal-noise", tmp_path / "bad", edit)
    d = diagnose(load_dataset(path))
    assert not d.adequacy.ok
    assert any(words in p for p in d.adequacy.problems)
    j = d.to_json()
    assert j["adequate"] is False and j["best"] == "none" and j["ranking"] == []
    assert "nan" not in json.dumps(j).lower()


def test_cli_reports_inadequate_data_with_exit_code_and_json(tmp_path, capsys):
    path = _rewrite(DATASETS / "nominal-noise", tmp_path / "bad", _slack)
    parser = argparse.ArgumentParser(prog="tapeid")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["diagnose", str(path), "--json", "-q", "-o", str(tmp_path / "out")])
    assert args.func(args) == EXIT_INADEQUATE
    out = json.loads(capsys.readouterr().out)
    assert out["adequate"] is False
    assert any("slack" in p for p in out["problems"])
    assert (tmp_path / "out" / "diagnosis.json").exists()
    assert (tmp_path / "out" / "diagnosis-channels.png").stat().st_size > 1000


def test_blindcheck_harness_scores_against_truth_it_keeps_to_itself(tmp_path):
    """A generator whose data cannot support a conclusion: every effect case is missed, none is right."""
    calls, kept = [], []
    short = load_dataset(_rewrite(DATASETS / "nominal-noise", tmp_path / "short", _short))

    def generator(effect, params, seed):
        calls.append((effect, dict(params)))
        return dataclasses.replace(short, truth={"effect": effect})

    res = run_blindcheck(6, seed=3, generator=generator, keep=lambda i, ds: kept.append((i, ds)))
    assert len(res.cases) == 6 and len(calls) == 6
    assert [c.truth for c in res.cases] == [e for e, _ in calls]
    # the truth table was dropped before the diagnosis (and the keeper) saw the dataset
    assert [i for i, _ in kept] == list(range(6)) and all(ds.truth is None for _, ds in kept)
    n_none = sum(c.truth == "none" for c in res.cases)
    assert res.accuracy == pytest.approx(n_none / 6)
    assert res.false_positive_rate == 0.0
    conf = res.confusion
    assert sum(sum(row.values()) for row in conf.values()) == 6
    assert sum(row["none"] for row in conf.values()) == 6  # every answer was none (inadequate data)
    j = res.to_json()
    assert j["n_cases"] == 6 and math.isfinite(j["accuracy"])


def test_second_generator_eccentricity_found_on_the_right_reel(tmp_path):
    """Tension ripple once per revolution of reel 2 (generator2, e = 3 um): the reel and e within 10 %."""
    truth = make_dataset(tmp_path / "ecc", {"reel_eccentricity": {"reel": 2, "e": 3e-6}}, seed=5)
    d = diagnose(load_dataset(tmp_path / "ecc"))
    assert d.best == "reel_eccentricity"
    got = d.fitted("reel_eccentricity")
    assert got["reel"] == 2
    assert got["e"] == pytest.approx(truth["params"]["e"], rel=0.10)
    ripple = [g for g in d.gaps if g.quantity.startswith("ripple (reel 2")]
    assert len(ripple) == 1
    lo, hi = ripple[0].band_hz
    assert 35.0 < lo <= hi < 50.0  # V/(2 pi r2) at 5 m/s, r2 about 19 mm: 42 Hz
    assert not [g for g in d.gaps if g.quantity.startswith("ripple (reel 1")]


# --- issue 13: several effects at once, effects outside the library, a measurement delay, any operating point


@pytest.fixture(scope="module")
def g2_root(tmp_path_factory):
    return tmp_path_factory.mktemp("g2-issue13")


def _g2(root, name, effects, seed=7, **kw):
    path = root / name
    truth = make_dataset(path, effects, seed, steady=True, **kw)
    return truth, diagnose(load_dataset(path))


def test_load_cell_resonance_is_unexplained_and_placed_on_the_tension_path(g2_root):
    """A load-cell mounting mode at 80 Hz (no library effect): not `none` (the misfit was 38), but
    `unexplained`, with the remaining gap's band holding 80 Hz on the T channels and a hint naming
    the tension measurement path, not V."""
    _, d = _g2(g2_root, "load-cell", {"load_cell_resonance": {"f_hz": 80.0, "zeta": 0.1}})
    assert d.adequacy.ok
    assert d.best == "unexplained" and not d.explained and d.chain == ()
    assert d.result.baseline_assessment.misfit > 5
    j = d.to_json()
    check_report(j)
    assert j["best"] == "unexplained" and j["explained"] is False
    holding = [w for w in j["where"] if "->" in w["channel"] and w["band_hz"][0] <= 80.0 <= w["band_hz"][1]]
    assert holding and {w["channel"] for w in holding} <= {"u1->T", "u2->T"}
    assert all("T channels only" in w["hint"] for w in holding)
    assert any("peak near" in w["hint"] for w in holding)
    assert not [w for w in j["where"] if w["channel"] in ("u1->V", "u2->V")]
    assert d.summary().splitlines()[0].startswith(f"dataset {d.dataset}: UNEXPLAINED")


def test_idler_roller_mode_is_not_explained_and_placed_on_both_paths(g2_root):
    """A second mechanical mode (an idler roller between the reels, 100 Hz): explained false, a band
    holding 100 Hz, and the hint says V and T both miss (the plant, not the measurement)."""
    _, d = _g2(g2_root, "idler", {"idler_roller": {"f_hz": 100.0, "split": 0.5}})
    assert not d.explained and d.best in ("unexplained",) + tuple(d.chain[:1])
    j = d.to_json()
    check_report(j)
    holding = [w for w in j["where"] if "->" in w["channel"] and w["band_hz"][0] <= 100.0 <= w["band_hz"][1]]
    assert holding and all("both V and T" in w["hint"] for w in holding)


def test_measurement_delay_is_told_from_an_input_delay_by_the_V_channel(g2_root, delayed):
    """A delay on the tension measurement only (V not delayed) is `measurement_delay`, not a lag
    and not the input delay; the input delay of the other fixture is not a measurement delay."""
    _, d = _g2(g2_root, "mdelay", {"measurement_delay": {"tau": 0.005}})
    assert d.chain == ("measurement_delay",) and d.explained
    assert d.fitted("measurement_delay")["tau"] == pytest.approx(0.005, rel=0.05)
    assert d.result.final_assessment.misfit < 1.3
    check_report(d.to_json())
    _, other = delayed
    assert "measurement_delay" not in other.chain and other.explained


def test_three_effects_at_once_are_the_chain_and_close_the_gap(g2_root):
    """The paper's own situation: air entrainment, an amplifier lag and a measurement delay together.
    The chain is exactly those three (in any order), jointly refitted (K within 5 %, the time
    constants within 25 %), and the final misfit about 1 (it was 2.2 with a wrong member)."""
    truth, d = _g2(g2_root, "three", {"air_entrainment": {"K_eff": 800.0}, "amplifier_lag": {"tau": 0.004},
                                      "measurement_delay": {"tau": 0.004}})
    assert set(d.chain) == set(truth["effects"]) and len(d.chain) == 3
    assert d.explained and d.best == d.chain[0]
    assert d.fitted("air_entrainment")["K_eff"] == pytest.approx(800.0, rel=0.05)
    assert d.fitted("amplifier_lag")["tau"] == pytest.approx(0.004, rel=0.25)
    assert d.fitted("measurement_delay")["tau"] == pytest.approx(0.004, rel=0.25)
    assert d.result.final_assessment.misfit < 1.3
    j = d.to_json()
    check_report(j)
    assert j["chain"]["misfit_after"] < 1.3 and j["chain"]["params"]["air_entrainment"]["K_eff"] == pytest.approx(
        d.fitted("air_entrainment")["K_eff"])


def test_any_operating_point_and_tape_come_from_the_dataset(g2_root):
    """3.5 m/s, 0.22 N on a 15 um tape (K = 3000 N/m), nominal: `none` (a K fitted 0.2 % above the
    [plant] value is no air film); air entrainment at 3 m/s: K_eff, the spring constant at 3 m/s,
    within 5 % (it was 7.6 % off)."""
    _, d = _g2(g2_root, "nominal-15um", None, speed=3.5, tension=0.22, thickness=15e-6)
    assert d.best == "none" and d.explained and d.chain == ()
    j = d.to_json()
    check_report(j)
    assert j["operating_point"]["speed"] == pytest.approx(3.5) and j["operating_point"]["K"] == pytest.approx(3000.0)
    assert d.summary().splitlines()[0].startswith(f"dataset {d.dataset}: none")
    _, a = _g2(g2_root, "air-3ms", {"air_entrainment": {"K_eff": 800.0}}, speed=3.0)
    assert a.chain == ("air_entrainment",) and a.explained
    assert a.fitted("air_entrainment")["K_eff"] == pytest.approx(800.0, rel=0.05)


@pytest.mark.parametrize("op, words", [({"speed": 3.0, "tension": 0.28}, ["speed = 3 ", "measure 4.99"]),
                                       ({"tension": 0.28}, ["no speed", "measure 4.99"]),
                                       ({"speed": 5.0, "tension": 0.6}, ["tension = 0.6 ", "measure 0.2"])])
def test_an_operating_point_missing_or_contradicting_the_runs_is_an_error_naming_both(tmp_path, op, words, nominal_noise):
    ds = nominal_noise
    runs = [({"file": f"run-{k:02d}.csv", "kind": r.kind, "r1": r.r1, "r2": r.r2},
             {"t": np.asarray(r.t), **{c: np.asarray(v) for c, v in r.signals.items()}})
            for k, r in enumerate(ds.runs[:3])]
    path = write_dataset(tmp_path / "op", "op", ds.sample_rate_hz, runs, ds.plant_table, op)
    from tapeid.errors import DatasetError

    with pytest.raises(DatasetError) as err:
        diagnose(load_dataset(path))
    for w in words:
        assert w in str(err.value)


def test_mains_hum_is_no_effect_the_diagnosis_finds_what_it_finds_without(tmp_path):
    # a 4 ms transport delay (generator2, 8 runs), with and without 20 mN of 50 Hz hum (5 mN at 100
    # and 150 Hz) on the logged tension: the same chain; the hum bands are no evidence (left out of
    # the response), and the report says it saw the hum
    make_dataset(tmp_path / "delay", {"transport_delay": {"tau": 0.004}}, seed=31, runs=8)
    clean = load_dataset(tmp_path / "delay")
    rng = np.random.default_rng(4)
    runs = []
    for r in clean.runs:
        s = {k: np.array(v) for k, v in r.signals.items()}
        for f, a in ((50.0, 0.02), (100.0, 0.005), (150.0, 0.005)):
            s["T"] = s["T"] + a * np.sin(2 * np.pi * f * np.asarray(r.t) + rng.uniform(0, 2 * np.pi))
        runs.append(dataclasses.replace(r, signals=s))
    base, hummed = diagnose(clean), diagnose(dataclasses.replace(clean, runs=tuple(runs)))
    assert base.chain == hummed.chain == ("transport_delay",) and hummed.explained and base.explained
    bands = hummed.assessment.excluded_hz
    assert [round((lo + hi) / 2) for lo, hi in bands] == [50, 100, 150]
    for ev in (hummed.evidence.frf, hummed.evidence.frf_band):
        assert not any(np.any((ev.freqs_hz >= lo) & (ev.freqs_hz <= hi)) for lo, hi in bands)
    # where the nominal model misses (the delay's phase, over wide bands): the same places
    assert [(g.channel, g.quantity, g.model) for g in hummed.gaps] == [(g.channel, g.quantity, g.model)
                                                                        for g in base.gaps]
    assert all(np.allclose(g.band_hz, h.band_hz, atol=1.0) for g, h in zip(base.gaps, hummed.gaps))
    doc = hummed.to_json()
    assert any("mains hum" in n and "50 Hz 2" in n for n in doc["notes"])
