"""Files in and out. The one reader of input files (tapeid/files.py): every way a file can be
unreadable is refused with the caller's error, naming the file and what it should have been. The
output folders (tapeid/outputs.py): every file a command writes is in the folder's manifest,
whatever the spelling of ``-o``, and a rerun with ``--overwrite`` replaces it."""

import json
import os
import shutil
from pathlib import Path

import pytest
from conftest import NOMINAL_NOISE, PAPER_DESIGN

from tapeid import outputs
from tapeid.atomic import is_temporary
from tapeid.cli import main
from tapeid.commands._excite import OUTPUT_FILES as EXCITE_FILES
from tapeid.commands._export import OUTPUT_FILES as EXPORT_FILES
from tapeid.commands._identify import OUTPUT_FILES as IDENTIFY_FILES
from tapeid.errors import DatasetError, OutputError, ParameterError
from tapeid.files import read_excite_folder, read_json_object, read_toml
from tapeid.ident import load_excitation
from tapeid.lab import load_steps
from tapeid.report import BatchResult, discover, ignored_files


@pytest.mark.parametrize("read, syntax, invalid", [
    (read_toml, "a = [1,", "not a valid TOML"),
    (read_json_object, '{"a": ', "not a JSON"),
])
def test_every_unreadable_file_is_named_with_what_it_should_be(tmp_path, read, syntax, invalid):
    with pytest.raises(ParameterError, match=r"missing\.x: design file not found"):
        read(tmp_path / "missing.x", "design file", ParameterError)
    with pytest.raises(DatasetError, match=r": is a folder, expected a design file"):
        read(tmp_path, "design file", DatasetError)
    (tmp_path / "bytes.x").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ParameterError, match=rf"bytes\.x: {invalid} design file \(.*utf-8"):
        read(tmp_path / "bytes.x", "design file", ParameterError)
    (tmp_path / "broken.x").write_text(syntax)
    with pytest.raises(ParameterError, match=rf"--plant .*broken\.x: {invalid} design file \("):
        read(tmp_path / "broken.x", "design file", ParameterError, label=f"--plant {tmp_path / 'broken.x'}")


STEPS = ("steps.csv", ("run", "t", "v_ref", "T_ref"), "tapeid excite --steps")


def _excite_folder(folder: Path, csv_name: str, csv_text: str, stub: str = 'sample_rate_hz = 500.0\n') -> Path:
    folder.mkdir()
    (folder / "dataset.toml").write_text(stub, encoding="utf-8")
    (folder / csv_name).write_text(csv_text, encoding="utf-8")
    return folder


@pytest.mark.parametrize("csv_text, message", [
    ("run,t,v_ref\n0,0,5\n", r"steps\.csv: header 'run,t,v_ref'; expected run,t,v_ref,T_ref"),
    ("run,t,v_ref,T_ref\n", r"steps\.csv: no rows below the header; expected the run,t,v_ref,T_ref table tapeid excite --steps"),
    ("run,t,v_ref,T_ref\n0,0,5,x\n", r"steps\.csv: not a run,t,v_ref,T_ref table of numbers"),
    ("run,t,v_ref,T_ref\n0,0,5,0.28\n0,0.002,nan,0.28\n", r"steps\.csv: row 2, column v_ref = nan; expected a finite number"),
])
def test_an_excite_folder_is_read_in_one_place_naming_file_field_and_expectation(tmp_path, csv_text, message):
    """tapeid.files.read_excite_folder, the reader behind load_steps and load_excitation: each fault
    of the folder's CSV is refused naming the file, the column or header, and what was expected."""
    folder = _excite_folder(tmp_path / "steps", "steps.csv", csv_text)
    with pytest.raises(DatasetError, match=message):
        read_excite_folder(folder, *STEPS, DatasetError)
    with pytest.raises(DatasetError, match=message):
        load_steps(folder)


def test_an_excite_folder_without_its_files_names_the_command_that_writes_them(tmp_path):
    folder = _excite_folder(tmp_path / "ex", "steps.csv", "t,d1,d2\n0,0,0\n")
    with pytest.raises(DatasetError, match=r"excitation\.csv: missing; expected the folder tapeid excite wrote "
                                           r"\(dataset\.toml, excitation\.csv\)"):
        load_excitation(folder)
    (folder / "excitation.csv").write_text("t,d2,d1\n0,0,0\n", encoding="utf-8")
    with pytest.raises(DatasetError, match=r"excitation\.csv: header 't,d2,d1'; expected t,d1,d2"):
        load_excitation(folder)
    (folder / "excitation.csv").write_text("t,d1,d2\n0,0,0\n", encoding="utf-8")
    with pytest.raises(DatasetError, match=r"dataset\.toml: no complete \[multisine\] table"):
        load_excitation(folder)
    (folder / "dataset.toml").write_text("a = [1,", encoding="utf-8")
    with pytest.raises(DatasetError, match=r"dataset\.toml: not a valid TOML dataset stub of tapeid excite"):
        load_excitation(folder)
    doc, data = read_excite_folder(_excite_folder(tmp_path / "ok", "steps.csv", "run,t,v_ref,T_ref\n0,0,5,0.28\n"),
                                   *STEPS, DatasetError)
    assert doc == {"sample_rate_hz": 500.0} and data.tolist() == [[0.0, 0.0, 5.0, 0.28]]


def test_a_json_file_that_is_not_an_object_is_refused(tmp_path):
    (tmp_path / "fit.json").write_text("[1, 2]")
    with pytest.raises(ParameterError, match=r"fit\.json: expected a JSON object \(fit\), got a list"):
        read_json_object(tmp_path / "fit.json", "fit", ParameterError)
    (tmp_path / "ok.json").write_text('{"K": 600.0}')
    assert read_json_object(tmp_path / "ok.json", "fit", ParameterError) == {"K": 600.0}
    (tmp_path / "ok.toml").write_text('format = "tapeid-tune/1"\n[grid]\npoints = 200\n')
    assert read_toml(tmp_path / "ok.toml", "tuning spec", ParameterError) == {"format": "tapeid-tune/1",
                                                                             "grid": {"points": 200}}


# --------------------------------------------------------------- outputs that own their files (issue 25)

#: Spellings of one output folder ``ctl`` (``link`` is a symbolic link to it; ABS its absolute path).
SPELLINGS = ["ctl", "ctl/", "./ctl", "./ctl/", "sub/../ctl", "ABS", "ABS/", "link", "link/"]


def _spell(tmp_path: Path, spelling: str) -> str:
    (tmp_path / "ctl").mkdir(exist_ok=True)
    (tmp_path / "sub").mkdir(exist_ok=True)
    if not (tmp_path / "link").is_symlink():
        os.symlink("ctl", tmp_path / "link")
    return spelling.replace("ABS", str(tmp_path / "ctl"))


def _assert_owned(folder: Path, names) -> None:
    """The manifest lists exactly ``names``, each with the hash the file has (no pending entry)."""
    doc = json.loads((folder / outputs.MANIFEST).read_text())
    assert "pending" not in doc
    assert doc["files"] == {n: outputs.sha256_file(folder / n) for n in names}


@pytest.mark.parametrize("spelling", SPELLINGS)
def test_export_records_its_files_whatever_the_spelling_of_o(tmp_path, monkeypatch, capsys, spelling):
    monkeypatch.chdir(tmp_path)
    o = _spell(tmp_path, spelling)
    argv = ["export", "--design", str(PAPER_DESIGN), "-o", o, "-q"]
    assert main(argv) == 0
    _assert_owned(tmp_path / "ctl", EXPORT_FILES)
    (tmp_path / "ctl" / "controller.h").write_text("stale\n")  # tapeid's earlier output, then edited: refused
    assert main(argv + ["--overwrite"]) == 2
    assert "controller.h is in the way (changed since tapeid wrote it)" in capsys.readouterr().err
    (tmp_path / "ctl" / "controller.h").unlink()
    assert main(argv) == 2 and "pass --overwrite" in capsys.readouterr().err
    assert main(argv + ["--overwrite"]) == 0  # the rerun replaces tapeid's own files
    _assert_owned(tmp_path / "ctl", EXPORT_FILES)
    assert sorted(p.name for p in (tmp_path / "ctl").iterdir()) == sorted([*EXPORT_FILES, outputs.MANIFEST])


@pytest.mark.parametrize("spelling", ["ctl/", "link", "ABS/"])
def test_excite_records_its_files_whatever_the_spelling_of_o(tmp_path, monkeypatch, spelling):
    monkeypatch.chdir(tmp_path)
    argv = ["excite", "--design", str(PAPER_DESIGN), "--runs", "2", "--period", "128", "-q",
            "-o", _spell(tmp_path, spelling)]
    assert main(argv) == 0
    _assert_owned(tmp_path / "ctl", EXCITE_FILES)
    assert main(argv + ["--overwrite"]) == 0
    _assert_owned(tmp_path / "ctl", EXCITE_FILES)


def test_identify_with_a_trailing_slash_records_its_files_and_reruns_with_overwrite(tmp_path, monkeypatch):
    """The README's line ``tapeid identify DATASET -o fit/``, run twice (the second with --overwrite:
    the identification is reused, the files are written again)."""
    import tapeid.ident  # the command looks identify up there at each run

    done, real = [], tapeid.ident.identify

    def once(*args, **kwargs):
        if not done:
            done.append(real(*args, **kwargs))
        return done[0]

    monkeypatch.setattr(tapeid.ident, "identify", once)
    monkeypatch.chdir(tmp_path)
    argv = ["identify", str(NOMINAL_NOISE), "--fit", "K,D", "-q", "-o", "fit/"]
    assert main(argv) == 0
    _assert_owned(tmp_path / "fit", IDENTIFY_FILES)
    assert main(argv) == 2
    assert main(argv + ["--overwrite"]) == 0
    _assert_owned(tmp_path / "fit", IDENTIFY_FILES)


def test_an_output_folder_beside_the_datasets_is_left_out_of_a_batch(tmp_path, monkeypatch, capsys):
    """``-o datasets/out`` is tapeid's output, not a dataset: ``tapeid report datasets/*`` leaves it
    out (and names it) instead of failing on it."""
    datasets = tmp_path / "datasets"
    shutil.copytree(NOMINAL_NOISE, datasets / "nominal-noise")
    assert main(["export", "--design", str(PAPER_DESIGN), "-o", str(datasets / "out"), "-q"]) == 0
    globbed = sorted(str(p) for p in datasets.iterdir())
    assert [it.name for it in discover(globbed, tmp_path / "reports")] == ["nominal-noise"]
    assert [it.name for it in discover([datasets], tmp_path / "reports")] == ["nominal-noise"]
    assert ignored_files(globbed) == [str(datasets / "out")]
    with pytest.raises(ParameterError, match="no dataset among the paths given .*output folders"):
        discover([str(datasets / "out")], tmp_path / "reports")
    import tapeid.report  # the command looks run_batch up there: no reports computed here

    seen = []
    monkeypatch.setattr(tapeid.report, "run_batch", lambda paths, *a, **k: seen.append(paths) or
                        BatchResult({"datasets": []}, 0, (), (), (), 0.0))
    assert main(["report", *globbed, "-o", str(tmp_path / "reports"), "-q"]) == 0
    assert f"left out {datasets / 'out'}: an output folder of tapeid's" in capsys.readouterr().err


def test_a_folder_written_whole_inside_an_output_is_tapeids_own_without_the_outer_manifest(tmp_path):
    """``blindcheck -o`` killed before it recorded its cases: each case folder has its own manifest
    (and a dataset's temporary folder is tapeid's too), so the rerun with --overwrite may replace
    them; a user's file among them is still refused."""
    out = tmp_path / "bc"
    case = out / "cases" / "case-000"
    case.mkdir(parents=True)
    (case / "run-00.csv").write_text("t,u1\n0,1\n")
    outputs.record(case)
    (out / "cases" / ".case-001.tmp-ab12cd34").mkdir()
    (out / "cases" / ".case-001.tmp-ab12cd34" / "run-00.csv").write_text("t\n")
    outputs.check_folder("-o", out, ["blindcheck.json"], prefixes=["cases"], overwrite=True)
    (case / "run-00.csv").write_text("t,u1\n0,2\n")
    with pytest.raises(OutputError, match=r"run-00\.csv is in the way"):
        outputs.check_folder("-o", out, ["blindcheck.json"], prefixes=["cases"], overwrite=True)
    outputs.record(case)
    (out / "cases" / "notes.txt").write_text("mine\n")
    with pytest.raises(OutputError, match=r"notes\.txt is in the way \(not written by tapeid\)"):
        outputs.check_folder("-o", out, ["blindcheck.json"], prefixes=["cases"], overwrite=True)


def test_settle_removes_tapeids_temporaries_and_resolves_pending_entries(tmp_path):
    """What a publication killed after its manifest's ``pending`` write leaves: one file renamed, one
    still temporary; settling records the first, drops the second and removes its temporary file."""
    out = tmp_path / "o"
    with outputs.publish(out) as pub:
        pub.write_text("a.txt", "old a\n")
    pub = outputs.Publication(out)
    pub.write_text("a.txt", "new a\n")
    pub.write_text("figures/b.png", "b\n")
    staged = {rel: tmp for rel, (tmp, _) in pub._staged.items()}
    files = outputs.read_manifest(out)
    pending = {rel: h for rel, (_, h) in pub._staged.items()}
    outputs._write_manifest(out, files, pending)  # the publication's first step, then the kill after one rename
    os.replace(staged["a.txt"], out / "a.txt")
    assert outputs.is_owned(out, "a.txt") and (out / "a.txt").read_text() == "new a\n"
    assert is_temporary(staged["figures/b.png"].name)
    outputs.check_folder("-o", out, ["a.txt"], prefixes=["figures"], overwrite=True)
    outputs.settle(out, ["figures"])
    assert not staged["figures/b.png"].exists() and not (out / "figures" / "b.png").exists()
    doc = json.loads((out / outputs.MANIFEST).read_text())
    assert doc == {"schema": outputs.MANIFEST_SCHEMA, "files": {"a.txt": outputs.sha256_file(out / "a.txt")}}
