"""Logs that carry information without injection (issue 24, item 4): ``tapeid excite --steps``, the
lab's ``steps`` experiment and generator2 playing the schedule, and the time-domain fit of such a
log identifying the spring at the operating speed (the lab's Fig. 4 plant: K_eff 600 N/m at 5 m/s)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import tomllib
from conftest import PAPER_DESIGN, tool
from generator2_files import write_dataset as write_g2

from tapeid.cli import main
from tapeid.control import load_design
from tapeid.data import dataset_in_memory, load_dataset, write_dataset
from tapeid.generator2 import simulate_dataset
from tapeid.ident import identify
from tapeid.ident._fit_logs import Observed, operating_point_verdict
from tapeid.lab import PAPER_FIG4_EFFECTS, STEP_COLUMNS, Lab, design_steps, load_steps, startup, steady, steps
from tapeid.lab._experiments import DATASET_COLUMNS
from tapeid.model import OperatingPoint, PlantParameters

#: The lab's Fig. 4 plant: the spring with the air film at 5 m/s and 0.28 N.
K_EFF = 600.0
figures = tool("readme_figures")  # README.md quotes the springs these tests fit


def _excite(capsys, folder, *extra):
    code = main(["excite", "--steps", "--design", str(PAPER_DESIGN), "-o", str(folder), "--json", "-q", *extra])
    return code, json.loads(capsys.readouterr().out)


def test_excite_steps_writes_a_schedule_inside_the_limits(tmp_path, capsys):
    code, doc = _excite(capsys, tmp_path / "steps")
    assert code == 0
    assert [p.rsplit("/", 1)[-1] for p in doc["files"]] == ["steps.csv", "steps.mat", "dataset.toml"]
    # +-10 % speed and +-20 % tension around 5 m/s and 0.28 N, nine dwells of 0.5 s
    assert doc["speed_step"] == 0.1 and doc["tension_step"] == 0.2 and doc["samples_per_run"] == 9 * 250
    assert doc["runs"] == 2
    data = np.loadtxt(tmp_path / "steps" / "steps.csv", delimiter=",", skiprows=1)
    assert sorted(set(np.round(data[:, 2], 9))) == [4.5, 5.0, 5.5]
    assert sorted(set(np.round(data[:, 3], 9))) == [0.224, 0.28, 0.336]
    assert np.array_equal(data[:, 0], np.repeat([0, 1], 9 * 250)) and np.allclose(np.diff(data[:2250, 1]), 0.002)
    # the prediction on the calibrated plant: the tension within 20 % of 0.28 N beyond the lowest and
    # the highest set-point (0.2077 to 0.3519 N), every step settled in 0.1 s of its 0.5 s dwell
    pred = doc["prediction"]
    lo, hi = pred["tension_range_n"]
    assert 0.224 - 0.056 < lo < 0.224 and 0.336 < hi < 0.336 + 0.056
    assert len(pred["settling_s"]) == 8 and 0 < max(pred["settling_s"]) < 0.2
    assert 0 < pred["command_range_v"][0] < pred["command_range_v"][1] < 5.0
    # the stub holds the dataset format's fields only: two runs to log, of kind other, each from the
    # radii that put its middle at 13/19 mm (the reel packs of eqs. (1)-(2))
    stub = tomllib.loads((tmp_path / "steps" / "dataset.toml").read_text())
    assert set(stub) == {"format", "name", "sample_rate_hz", "notes", "operating_point", "run"}
    run, other = stub["run"]
    assert run["kind"] == "other" and set(run) == {"file", "kind", "r1", "r2"} and other["r1"] == run["r1"]
    assert 0.014 < run["r1"] < 0.0145 and 0.0178 < run["r2"] < 0.0182
    back = load_steps(tmp_path / "steps")
    assert back.runs == 2 and back.speed_step == pytest.approx(0.1) and back.dwell_s == pytest.approx(0.5)
    assert np.allclose(back.v_ref[1], data[2250:, 2]) and back.r1 == (run["r1"], run["r1"])


@pytest.mark.parametrize("extra, words", [
    (["--max-command", "2"], "beyond --max-command 2 V"),                 # 1.36 V at rest, 3.1 V at a step
    (["--dwell", "0.05"], "has not settled within its dwell of 0.05 s"),  # the loops settle in 0.09 s
    (["--tension-step", "0.5", "--tension-band", "0.05"], "outside the band"),
    (["--dwell", "5"], "the reels do not hold a run of 45 s (225 m of tape)"),
    (["--period", "256"], "--period belong to the multisine design"),
    (["--speed-step", "0"], "give a speed step of at least 0.02"),        # V must witness the delay and amplifier lag
])
def test_excite_steps_refuses_a_schedule_outside_the_limits(tmp_path, capsys, extra, words):
    code = main(["excite", "--steps", "--design", str(PAPER_DESIGN), "-o", str(tmp_path / "s"), "-q", *extra])
    err = capsys.readouterr().err
    assert code == 2 and words in err and err.startswith("tapeid excite: error: ")
    assert not (tmp_path / "s" / "steps.csv").exists()


def test_step_settings_belong_to_steps(tmp_path, capsys):
    code = main(["excite", "--design", str(PAPER_DESIGN), "-o", str(tmp_path / "m"), "-q", "--speed-step", "0.1"])
    assert code == 2 and "--speed-step belong to --steps" in capsys.readouterr().err


def test_a_lab_step_log_identifies_k_eff_at_the_operating_speed(tmp_path, capsys):
    """The schedule of ``excite --steps`` played by ``lab run --experiment steps``, one run of the
    default two (4.5 s, no injection: the shortest honest log): the plain spring fitted to it is the
    spring at 5 m/s, K_eff = 600 N/m, within 5 % (602.8 +- 12 N/m, seed 2, each sample counted once;
    601.5 +- 9.1 when the last window counted 750 samples twice), where two start-ups and a steady
    run bound it to 8 %."""
    assert _excite(capsys, tmp_path / "steps", "--runs", "1")[0] == 0
    assert main(["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "steps", "--excitation",
                 str(tmp_path / "steps"), "--seed", "2", "-o", str(tmp_path / "log"), "-q"]) == 0
    capsys.readouterr()
    ds = load_dataset(tmp_path / "log")
    assert [r.kind for r in ds.runs] == ["other"] and {"v_ref", "T_ref"} <= set(ds.runs[0].signals)
    ident = identify(ds)
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    spring = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
    assert abs(values[spring] - K_EFF) < 0.05 * K_EFF
    assert se[spring] < 0.025 * values[spring] and abs(values[spring] - K_EFF) < 3 * se[spring]
    assert ident.observed[spring].share_at_operating_speed > 0.9
    assert not any(v.name == "K_eff at 5 m/s" for v in ident.identifiability)  # identified there
    stale = figures.stale("tests/test_steps.py::test_a_lab_step_log_identifies_k_eff_at_the_operating_speed",
                          {"K": values[spring], "se": se[spring]})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)  # its paragraph on excite --steps
    json.dumps(ident.to_json(), allow_nan=False)


def test_generator2_playing_the_schedule_gives_its_k_eff(tmp_path, capsys):
    """A rig that is not tapeid's (generator2: its own plant, controller, air film and sensors) plays
    the file of ``excite --steps`` (one run of 4.5 s): the fit of its log gives the spring at 5 m/s,
    K_eff = 800 N/m, within 5 % (798.7 +- 15 N/m, seed 3; 806.6 +- 9.8 when the last window counted
    750 samples twice)."""
    assert _excite(capsys, tmp_path / "steps", "--runs", "1")[0] == 0
    schedule = load_steps(tmp_path / "steps")
    made = simulate_dataset({"air_entrainment": {"K_eff": 800.0}}, seed=3, runs=0,
                            steps={"v_ref": schedule.v_ref, "T_ref": schedule.T_ref})
    assert [r["kind"] for r in made["runs"]] == ["other"]
    assert np.array_equal(made["runs"][0]["columns"]["v_ref"], schedule.v_ref[0])
    path = write_g2(tmp_path / "g2", made["name"], made["sample_rate_hz"], made["plant"], made["operating_point"],
                    made["runs"])
    ident = identify(path)
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    spring = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
    assert abs(values[spring] - 800.0) < 0.05 * 800.0 and se[spring] < 0.025 * values[spring]
    assert ident.observed[spring].share_at_operating_speed > 0.9
    assert not any(v.name == "K_eff at 5 m/s" for v in ident.identifiability)
    stale = figures.stale("tests/test_steps.py::test_generator2_playing_the_schedule_gives_its_k_eff",
                          {"K": values[spring], "se": se[spring]})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)  # its paragraph on excite --steps


def test_fig4_startups_and_a_steady_run_with_a_step_log_added(tmp_path):
    """Issue 24's Fig. 4 check, second half: two start-ups and a steady run (K_eff 662 +- 52 N/m, not
    identifiable to 5 % at 5 m/s: tests/test_logs.py) with one run of the default schedule added
    (4.5 s): the air film's K_eff at 5 m/s within 5 % of 600 N/m (590.9 +- 17.5; 589.1 +- 13.7 when
    the step run's last window counted 750 of its samples twice), its error 3.0 % of its value, so
    called not identifiable to the 2.5 % aim, with the experiment that would (more step runs)."""
    lab = Lab.create(load_design(PAPER_DESIGN), PAPER_FIG4_EFFECTS)
    up = startup(lab, radii=((0.013, 0.019), (0.017, 0.015)), duration_s=2.0)
    run = steady(lab, duration_s=2.0, seed=1)
    logged = steps(lab, design_steps(lab, runs=1), seed=2)
    kinds = ["startup", "startup", "steady", "other"]
    columns = dict(DATASET_COLUMNS, other=STEP_COLUMNS)
    runs = [({"file": f"run-{i:02d}.csv", "kind": kind, "r1": float(res["r1_true"][0]), "r2": float(res["r2_true"][0])},
             {"t": res.t, **{c: res[c] for c in columns[kind]}})
            for i, (res, kind) in enumerate(zip(up.runs + run.runs + logged.runs, kinds))]
    path = write_dataset(tmp_path / "fig4-steps", "fig4-steps", 500.0, runs, plant=PlantParameters().as_dict(),
                         operating_point={"speed": 5.0, "tension": 0.28}, digits=9)
    ident = identify(path)
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    spring = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
    assert abs(values[spring] - K_EFF) < 0.05 * K_EFF and abs(values[spring] - K_EFF) < 3 * se[spring]
    assert 0.025 * values[spring] < se[spring] < 0.04 * values[spring]
    at_op = next(v for v in ident.identifiability if v.name == "K_eff at 5 m/s")
    assert not at_op.identifiable and "not identifiable to 5 %" in at_op.reason and "tapeid excite --steps" in at_op.reason
    stale = figures.stale("tests/test_steps.py::test_fig4_startups_and_a_steady_run_with_a_step_log_added",
                          {"K": values[spring], "se": se[spring]})
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)  # its paragraph on excite --steps


@pytest.mark.parametrize("extra, words", [
    ([], "--experiment steps the folder tapeid excite --steps wrote"),
    (["--excitation", "{steps}", "--speed", "3"], "--speed: a steps experiment runs at the speed"),
    (["--excitation", "{steps}", "--runs", "2"], "--runs 2: a steps experiment runs as many runs"),
])
def test_lab_steps_takes_its_runs_speed_and_radii_from_the_schedule(tmp_path, capsys, extra, words):
    argv = ["lab", "run", "--design", str(PAPER_DESIGN), "--experiment", "steps", "-o", str(tmp_path / "log"), "-q"]
    code = main(argv + [a.format(steps=tmp_path / "steps") for a in extra])
    assert code == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "log").exists()


@pytest.mark.parametrize("se, identified", [(9.1, True), (52.0, False)])
def test_the_spring_seen_at_the_operating_speed_is_identified_to_the_aim_only(se, identified):
    """Seen at 5 m/s (98 % of its information there), K_eff 662 N/m is an answer at 9.1 N/m (1.4 %),
    not at 52 N/m (7.9 %, the two start-ups and a steady run): then the step experiment is named."""
    verdict = operating_point_verdict("air_entrainment.K_eff", Observed(4.96, 0.98, 0.01), 662.0, se,
                                      OperatingPoint(0.013, 0.019, 5.0, 0.28), film=True)
    if identified:
        assert verdict is None
        return
    assert verdict.name == "K_eff at 5 m/s" and not verdict.identifiable and verdict.crlb == 52.0
    assert "7.85 % of its value, above the 2.5 %" in verdict.reason and "not identifiable to 5 %" in verdict.reason
    assert "`tapeid excite --steps --design design/paper.toml --speed 5 --tension 0.28 -o steps`" in verdict.reason


def test_a_log_of_tension_steps_alone_keeps_the_lags_it_cannot_identify_and_the_spring_right():
    """A user's log of tension set-point steps at 5 m/s and no speed step (the schedule
    `design_steps` refuses, played all the same): the runs do not tell the input delay and the
    amplifier lag from the sensor lag, and holding them at no lag pulled the spring to 441.8 +- 8.8
    N/m (seed 2; the user's 445 +- 6) against 600, called identifiable. The backward step's
    likelihood ratio (910 against a threshold of 34) refuses that drop: they stay in the fit, named
    not identifiable, and the spring comes out 592.5 +- 13 N/m."""
    lab = Lab.create(load_design(PAPER_DESIGN), PAPER_FIG4_EFFECTS)
    schedule = design_steps(lab, runs=1)
    tension_only = dataclasses.replace(schedule, v_ref=np.full_like(schedule.v_ref, schedule.speed), speed_step=0.0)
    logged = steps(lab, tension_only, seed=2).dataset.runs
    runs = [(dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **r.signals}) for i, r in enumerate(logged)]
    ds = dataset_in_memory("tension-steps", 500.0, runs, plant=PlantParameters().as_dict(),
                           operating_point={"speed": 5.0, "tension": 0.28})
    assert np.ptp(ds.runs[0].signals["v_ref"]) == 0 and np.ptp(ds.runs[0].signals["T_ref"]) > 0.1
    ident = identify(ds)
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    spring = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
    assert abs(values[spring] - K_EFF) < 0.05 * K_EFF and abs(values[spring] - K_EFF) < 3 * se[spring]
    refused = next(t for t in ident.selection if t.action == "drop" and t.decision == "rejected")
    assert refused.lr > 10 * refused.threshold and "refused" in refused.note
    verdict = {v.name: v for v in ident.identifiability}
    for name in ("tau", "amplifier_lag.tau"):
        assert not verdict[name].identifiable and "kept in the fit all the same" in verdict[name].reason
        assert name in ident.fit.names
    assert "measurement_delay.tau" not in ident.fit.names  # at no delay: holding it there moves nothing
