"""Issue 14: every misuse answered in one line, nothing a user owns destroyed.

Items: (1) output checks before any computing, no traceback ever; (2) ownership; (3) the lab's
default plant; (5) arguments checked against what they mean; (6) a lock per output folder and an
index that merges runs. Item 4 is tests/test_readme.py, item 7 tests/test_fuzz.py.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
import warnings

import pytest
from conftest import NOMINAL_NOISE, PAPER_DESIGN, PAPER_FIG4, PAPER_STARTUP, ROOT, TUNE_SPEC

from tapeid import outputs
from tapeid.cli import build_parser, main, plain_numbers
from tapeid.errors import OutputError

# the paths as the command line takes them
DESIGN, FIG4, STARTUP, SPEC = map(str, (PAPER_DESIGN, PAPER_FIG4, PAPER_STARTUP, TUNE_SPEC))


@pytest.fixture
def no_compute(monkeypatch):
    """Every long computation of the commands fails the test if it is reached."""
    def boom(*a, **k):
        raise AssertionError("computing started before the output was checked")

    import tapeid.diagnose
    import tapeid.ident
    import tapeid.lab
    import tapeid.report._batch
    import tapeid.tune

    # the package faces, where the commands look the jobs up; the batch's per-dataset step is internal
    for mod, name in ((tapeid.ident, "identify"), (tapeid.diagnose, "diagnose"),
                      (tapeid.diagnose, "run_blindcheck"), (tapeid.tune, "tune"),
                      (tapeid.tune, "plant_set_for"), (tapeid.report._batch, "process_item"),
                      (tapeid.lab, "startup"), (tapeid.lab, "noise_injection"),
                      (tapeid.lab, "fault")):
        monkeypatch.setattr(mod, name, boom)


def one_line_refusal(capsys, argv, *needles) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    return err


@pytest.fixture
def fit_json(tmp_path):
    """A file that looks like a fit to the argument checks (the tuner is never reached in these tests)."""
    p = tmp_path / "fit.json"
    p.write_text("{}")
    return str(p)


# ------------------------------------------------------------------------ 1: output checks first


def test_unwritable_outputs_are_refused_in_one_line_before_any_work(no_compute, capsys, tmp_path, fit_json):
    for argv in (["report", FIG4, "-o", "/proc/x"], ["identify", FIG4, "-o", "/proc/x"],
                 ["diagnose", FIG4, "-o", "/proc/x"], ["blindcheck", "--cases", "1", "-o", "/proc/x"],
                 ["tune", SPEC, "--plant", fit_json, "-o", "/proc/x.toml"],
                 ["lab", "run", "--design", DESIGN, "--experiment", "startup", "-o", "/proc/x"]):
        one_line_refusal(capsys, argv, "/proc")


def test_existing_files_and_datasets_in_the_way_are_refused_before_any_work(no_compute, capsys, tmp_path, fit_json):
    mine = tmp_path / "mine.txt"
    mine.write_text("my notes")
    for argv in (["identify", FIG4, "-o", str(mine)], ["diagnose", FIG4, "-o", str(mine)],
                 ["report", FIG4, "-o", str(mine)],
                 ["lab", "run", "--design", DESIGN, "--experiment", "startup", "-o", str(mine)]):
        one_line_refusal(capsys, argv, "mine.txt")
    # an output inside the dataset being read
    one_line_refusal(capsys, ["identify", FIG4, "-o", f"{FIG4}/fit"], "inside the dataset")
    one_line_refusal(capsys, ["report", FIG4, "-o", f"{FIG4}/r"], "inside the dataset")
    # an existing dataset without --overwrite; --overwrite onto a folder that is not a dataset
    one_line_refusal(capsys, ["lab", "run", "--design", DESIGN, "--experiment", "startup", "-o", STARTUP],
                     "--overwrite")
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"x")
    one_line_refusal(capsys, ["lab", "run", "--design", DESIGN, "--experiment", "startup", "--overwrite",
                              "-o", str(folder)], "not a dataset folder")
    assert (folder / "a.jpg").read_bytes() == b"x"


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    import tapeid.model

    def bug(*a, **k):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(tapeid.model, "describe", bug)
    err = one_line_refusal(capsys, ["model"], "ZeroDivisionError", "run with --debug for the traceback")
    assert "float division by zero" in err
    with pytest.raises(ZeroDivisionError):
        main(["model", "--debug"])


def test_numbers_are_printed_as_numbers():
    assert plain_numbers("T = np.float64(0.598) N, np.float64(nan), np.int64(3)") == "T = 0.598 N, nan, 3"


def test_help_imports_no_numerical_library_and_the_repeated_constants_agree():
    code = ("import sys, tapeid.cli; p = tapeid.cli.build_parser(); p.format_help(); "
            "heavy = [m for m in ('numpy', 'casadi', 'scipy', 'matplotlib') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout
    assert out.strip() == "[]"
    from tapeid.artefacts import DIAGNOSIS_FIGURES, IDENTIFICATION_FILES
    from tapeid.commands import _diagnose as diagnose_cmd
    from tapeid.commands import _identify as identify_cmd
    from tapeid.commands import _lab as lab_cmd
    from tapeid.commands import _report as report_cmd
    from tapeid.ident import DEFAULT_BAND_HZ
    from tapeid.lab import EXPERIMENTS, FAULTS

    assert identify_cmd.DEFAULT_BAND_HZ == DEFAULT_BAND_HZ and report_cmd.DEFAULT_FMAX_HZ == DEFAULT_BAND_HZ[1]
    assert lab_cmd.LAB_EXPERIMENTS == (*EXPERIMENTS, "arc", "fault")
    assert set(lab_cmd.FAULT_NAMES) == set(FAULTS)
    assert identify_cmd.OUTPUT_FILES == tuple(IDENTIFICATION_FILES.values())
    assert diagnose_cmd.OUTPUT_FILES == ("diagnosis.json", *(f"diagnosis-{n}.png" for n in DIAGNOSIS_FIGURES))
    from tapeid.commands._common import DEFAULT_OPERATING_POINT as cli_point
    from tapeid.model import DEFAULT_OPERATING_POINT

    assert dict(cli_point) == dataclasses.asdict(DEFAULT_OPERATING_POINT)


# ------------------------------------------------------------------------ 2: ownership


def _subparsers(parser):
    import argparse

    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_one_spelling_of_overwrite_quiet_and_json_on_every_writing_command():
    cmds = _subparsers(build_parser())
    writing = {"identify": cmds["identify"], "diagnose": cmds["diagnose"], "blindcheck": cmds["blindcheck"],
               "tune": cmds["tune"], "report": cmds["report"], "lab run": _subparsers(cmds["lab"])["run"]}
    for name, p in writing.items():
        flags = {s for a in p._actions for s in a.option_strings}
        assert {"--overwrite", "-q", "--quiet", "--json", "-o"} <= flags, name


def test_the_estimator_choices_of_the_commands_are_the_librarys():
    """The commands spell their choices out (their modules load no numerical library); these are
    the estimators of `tapeid.ident` and the report's settings."""
    from tapeid.ident import ESTIMATORS
    from tapeid.report._pipeline import ESTIMATOR_CHOICES

    cmds = _subparsers(build_parser())
    choices = {name: next(a.choices for a in cmds[name]._actions if "--estimator" in a.option_strings)
               for name in ("identify", "report")}
    # both commands choose the estimator by the one assessment ("auto") unless told
    assert set(choices["identify"]) == set(choices["report"]) == set(ESTIMATOR_CHOICES) == {"auto", *ESTIMATORS}


def test_a_design_file_is_replaced_only_when_tapeid_wrote_it(tmp_path):
    from tapeid.artefacts import write_design
    from tapeid.control import load_design

    design = load_design(DESIGN)
    out = tmp_path / "tuned.toml"
    outputs.check_file("-o", out)                                   # absent: fine
    write_design(design, out, owner="tapeid tune")
    assert load_design(out).name == design.name                     # the marker is a TOML comment
    with pytest.raises(OutputError, match="--overwrite"):
        outputs.check_file("-o", out)
    outputs.check_file("-o", out, overwrite=True)
    out.write_text(out.read_text() + "# my edit\n")                  # edited by the user: no longer ours
    with pytest.raises(OutputError, match="changed since tapeid wrote it"):
        outputs.check_file("-o", out, overwrite=True)
    (tmp_path / "x.toml").write_text("a = 1\n")
    with pytest.raises(OutputError, match="not written by tapeid"):
        outputs.check_file("-o", tmp_path / "x.toml", overwrite=True)


def test_tune_refuses_to_overwrite_a_users_toml(no_compute, capsys, tmp_path, fit_json):
    mine = tmp_path / "x.toml"
    mine.write_text("my = 'design'\n")
    one_line_refusal(capsys, ["tune", SPEC, "--plant", fit_json, "-o", str(mine), "--overwrite"],
                     "not written by tapeid")
    assert mine.read_text() == "my = 'design'\n"


def test_report_never_replaces_a_hand_written_index_or_report(no_compute, capsys, tmp_path):
    out = tmp_path / "reports"
    out.mkdir()
    (out / "index.html").write_text("<p>mine</p>")
    one_line_refusal(capsys, ["report", FIG4, "-o", str(out), "--overwrite"], "index.html", "not written by tapeid")
    (out / "index.html").unlink()
    (out / "paper-fig4").mkdir()
    (out / "paper-fig4" / "report.html").write_text("<p>mine</p>")
    one_line_refusal(capsys, ["report", FIG4, "-o", str(out), "--overwrite"], "report.html")
    assert (out / "paper-fig4" / "report.html").read_text() == "<p>mine</p>"


def test_lab_overwrite_replaces_its_own_dataset_and_never_deletes_a_users_file(capsys, tmp_path):
    argv = ["lab", "run", "--design", DESIGN, "--experiment", "startup", "--duration", "0.2", "-q",
            "-o", str(tmp_path / "su")]
    assert main(argv) == 0
    assert (tmp_path / "su" / outputs.MANIFEST).is_file()
    assert main(argv + ["--overwrite", "--seed", "3"]) == 0        # its own: replaced
    (tmp_path / "su" / "my-notes.txt").write_text("keep me")
    capsys.readouterr()
    one_line_refusal(capsys, argv + ["--overwrite"], "my-notes.txt")
    assert (tmp_path / "su" / "my-notes.txt").read_text() == "keep me"
    assert not list(tmp_path.glob(".*lock"))                     # the lock is gone with the run


def test_output_modes_follow_the_umask(tmp_path):
    import numpy as np

    from tapeid.artefacts import write_design
    from tapeid.control import load_design
    from tapeid.data import write_dataset

    t = np.arange(64) / 500.0
    cols = {"t": t, "u1": 0 * t, "u2": 0 * t, "omega1": 0 * t + 1, "omega2": 0 * t - 1, "T": 0 * t + 0.28}
    old = os.umask(0o027)
    try:
        ds = write_dataset(tmp_path / "ds", "ds", 500.0, [({"file": "a.csv", "kind": "steady", "r1": 0.013,
                                                            "r2": 0.019}, cols)])
        design = write_design(load_design(DESIGN), tmp_path / "tuned.toml", owner="tapeid tune")
    finally:
        os.umask(old)
    assert ds.stat().st_mode & 0o777 == 0o750
    assert (ds / "a.csv").stat().st_mode & 0o777 == 0o640
    assert design.stat().st_mode & 0o777 == 0o640


# ------------------------------------------------------------------------ 3: the lab's default plant


def test_lab_runs_on_the_calibrated_fig4_plant_by_default_and_says_so(capsys, tmp_path):
    from tapeid.data import load_dataset

    assert main(["lab", "run", "--design", DESIGN, "--experiment", "startup", "--duration", "0.3",
                 "-o", str(tmp_path / "su"), "--json", "-q"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] and "calibrated Fig. 4 plant" in doc["plant"]
    ds = load_dataset(tmp_path / "su")
    assert sorted(ds.truth["effect_names"]) == ["air_entrainment", "amplifier_lag", "sensor_lag", "transport_delay"]
    assert "Plant: the calibrated Fig. 4 plant" in ds.notes
    run = _subparsers(_subparsers(build_parser())["lab"])["run"]
    assert "calibrated Fig. 4 plant" in " ".join(run.format_help().split())
    # --nominal: the bare model; --fault none: a nominal fault run
    assert main(["lab", "run", "--design", DESIGN, "--experiment", "noise_injection", "--nominal", "--runs", "2",
                 "--samples", "128", "-q", "-o", str(tmp_path / "nom")]) == 0
    ds = load_dataset(tmp_path / "nom")
    assert ds.truth["effect_names"] == [] and "nominal model of section II" in ds.notes
    assert main(["lab", "run", "--design", DESIGN, "--experiment", "fault", "--fault", "none", "--duration", "0.6",
                 "-q", "-o", str(tmp_path / "none")]) == 0


def test_a_diverging_run_names_its_plant_and_what_to_change(capsys, tmp_path):
    err = one_line_refusal(capsys, ["lab", "run", "--design", DESIGN, "--experiment", "noise_injection", "--runs", "2",
                                    "--samples", "256", "-q", "--effect", "air_entrainment:K_eff=600",
                                    "--effect", "transport_delay:tau=0.004", "-o", str(tmp_path / "x")],
                           "diverged", "the model of section II with air_entrainment", "drop --effect")
    assert "np.float64" not in err
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------------ 5: arguments checked


def test_counts_bands_and_numbers_are_checked_against_what_they_mean(no_compute, capsys, tmp_path, fit_json):
    for argv, needle in ((["blindcheck", "--cases", "0"], ">= 1"), (["report", FIG4, "-o", "r", "--jobs", "0"], ">= 1"),
                         (["lab", "run", "--design", DESIGN, "--experiment", "noise_injection", "--runs", "0",
                           "-o", "x"], ">= 1"),
                         (["model", "--tension", "inf"], "finite")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert needle in capsys.readouterr().err
    one_line_refusal(capsys, ["report", FIG4, "-o", str(tmp_path / "r"), "--fmax", "1000"],
                     "Nyquist frequency 250 Hz", "sample_rate_hz = 500")
    assert not (tmp_path / "r").exists()


def test_dataset_reader_refuses_unknown_tables_header_only_csvs_and_prints_numbers(tmp_path):
    from tapeid.data import load_dataset
    from tapeid.errors import DatasetError

    ds = tmp_path / "ds"
    shutil.copytree(STARTUP, ds)
    toml = (ds / "dataset.toml").read_text()
    (ds / "dataset.toml").write_text(toml.replace("[plant]", "[plantx]"))
    with pytest.raises(DatasetError, match=r"unknown table 'plantx' \(did you mean 'plant'\?\); valid keys and "
                                           r"tables are format, name"):
        load_dataset(ds)
    (ds / "dataset.toml").write_text(toml)
    lines = (ds / "run-01.csv").read_text().splitlines()
    cells = lines[3].split(",")
    cells[0] = "nan"  # a time stamp (a NaN signal sample only excludes its run)
    (ds / "run-01.csv").write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    with pytest.raises(DatasetError, match="sample is nan, expected a finite number") as exc:
        load_dataset(ds)
    assert "np." not in str(exc.value)
    (ds / "run-01.csv").write_text(lines[0] + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")                              # no numpy UserWarning on the way
        with pytest.raises(DatasetError, match="no data rows after the header"):
            load_dataset(ds)


def test_tune_inputs_are_named(no_compute, capsys, tmp_path):
    not_a_fit = tmp_path / "design.json"
    not_a_fit.write_text(json.dumps({"format": "something else"}))
    err = one_line_refusal(capsys, ["tune", SPEC, "--plant", str(not_a_fit), "-o", str(tmp_path / "t.toml")],
                           "missing params")
    assert "KeyError" not in err
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(SPEC, elsewhere / "tune.toml")
    one_line_refusal(capsys, ["tune", str(elsewhere / "tune.toml"), "--plant", str(not_a_fit)],
                     "start", "resolved against the spec's own folder", str(elsewhere))


# ------------------------------------------------------------------------ 6: a lock per output, merged index


def test_a_second_run_into_a_locked_output_is_refused_with_a_clear_message(no_compute, capsys, tmp_path):
    out = tmp_path / "reports"
    with outputs.lock("-o", out):
        one_line_refusal(capsys, ["report", FIG4, "-o", str(out)], "another tapeid run", f"pid {os.getpid()}")
    assert not (out / outputs.LOCK).exists()
    # two threads at once: exactly one holds the lock
    got, ready = [], threading.Barrier(2)

    def take():
        ready.wait()
        try:
            with outputs.lock("-o", out):
                got.append("held")
                threading.Event().wait(0.3)
        except OutputError:
            got.append("refused")

    threads = [threading.Thread(target=take) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == ["held", "refused"]


def test_the_index_merges_the_datasets_of_every_run_into_the_folder(tmp_path):
    from tapeid.report import Settings, Stage, run_batch, validate_stage

    stages = (Stage("validate", validate_stage),)
    settings = Settings(formats=("json",))
    out = tmp_path / "reports"
    run_batch([STARTUP], out, settings, stages=stages)
    res = run_batch([str(NOMINAL_NOISE)], out, settings, stages=stages)
    names = [e["dataset"] for e in json.loads((out / "index.json").read_text())["datasets"]]
    assert names == ["paper-startup", "nominal-noise"] and res.index["summary"]["datasets"]["value"] == 2
    manifest = outputs.read_manifest(out)
    assert {"index.json", "index.html"} <= set(manifest)
    assert "report.json" in outputs.read_manifest(out / "paper-startup")


def test_an_output_folder_holds_a_manifest_and_only_its_files_are_replaced(tmp_path):
    out = tmp_path / "fit"
    outputs.check_folder("-o", out, ["fit.json"])                    # absent: fine, nothing created
    assert not out.exists()
    out.mkdir()
    (out / "fit.json").write_text("{}")
    with pytest.raises(OutputError, match="fit.json is in the way"):  # a file tapeid did not write
        outputs.check_folder("-o", out, ["fit.json"], overwrite=True)
    outputs.record(out, ["fit.json"])
    with pytest.raises(OutputError, match="--overwrite"):             # tapeid's own: only when asked
        outputs.check_folder("-o", out, ["fit.json"])
    outputs.check_folder("-o", out, ["fit.json"], overwrite=True)
    outputs.check_folder("-o", out, ["fit.json"], resumable=True)
    (out / "fit.json").write_text('{"edited": true}')
    with pytest.raises(OutputError, match="changed since tapeid wrote it"):
        outputs.check_folder("-o", out, ["fit.json"], overwrite=True)
    (out / "figures").mkdir()
    (out / "figures" / "mine.png").write_bytes(b"png")
    with pytest.raises(OutputError, match="mine.png"):
        outputs.check_folder("-o", out, [], prefixes=["figures"], overwrite=True)


def test_report_prints_the_index_as_json(monkeypatch, capsys, tmp_path):
    import tapeid.report
    from tapeid.report import BatchResult

    index = {"schema": "tapeid-index/1", "datasets": []}
    monkeypatch.setattr(tapeid.report, "run_batch",
                        lambda *a, **k: BatchResult(index, 0, (), (), (), 0.0))
    assert main(["report", FIG4, "-o", str(tmp_path / "r"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == index


def test_an_arc_search_without_a_ripple_says_what_to_change(capsys, tmp_path):
    from tapeid.lab import PAPER_FIG4_EFFECTS

    effects = [a for e in PAPER_FIG4_EFFECTS for a in ("--effect", e)]
    one_line_refusal(capsys, ["lab", "run", "--design", DESIGN, "--experiment", "arc", "--arc", "search", "-q",
                              "--r1", "0.0114", "--r2", "0.02", "--speed=-5.08", *effects, "-o", str(tmp_path / "a")],
                     "instability boundaries", "add --effect reel_eccentricity")


def test_lab_run_into_an_empty_existing_folder_needs_no_overwrite(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    assert main(["lab", "run", "--design", DESIGN, "--experiment", "startup", "--duration", "0.2", "-q",
                 "-o", str(tmp_path / "empty")]) == 0
    assert (tmp_path / "empty" / "dataset.toml").is_file()
