"""The batch report engine (issue 7): files, numbers, failures, skip/resume, pool and Dask, .mat, exports.

Datasets are written here with `tapeid.data.write_dataset` from a linear simulation (the CasADi
model linearised with a 4 ms transport delay, discretised with scipy's ZOH) driven by white noise
injected at both inputs, with sensor noise: 4 runs x 1024 samples each.
"""

from __future__ import annotations

import argparse
import html.parser
import io
import json
import multiprocessing as mp
import multiprocessing.forkserver
import os
import re
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import absent_tool, assert_labels_fit, in_ci

from tapeid.atomic import is_temporary
from tapeid.commands import _report as report_cmd
from tapeid.data import load_dataset, load_mat_dataset, write_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident import FitResult, assess_dataset, estimate_frf, tension_mode
from tapeid.model import EFFECTS, OperatingPoint, PlantParameters, TransportModel, linearise, make_effects
from tapeid.outputs import sha256_file
from tapeid.report import (
    STATE_FILE,
    Context,
    Progress,
    Settings,
    Stage,
    StageOutput,
    build_summary,
    check_outputs,
    discover,
    failed_trial_message,
    ignored_files,
    render_index,
    render_pdf,
    render_report,
    run_batch,
    validate_stage,
    with_summary,
)
from tapeid.report import _batch as batch_module
from tapeid.report import _export as export
from tapeid.report import _index as index
from tapeid.report._html import Page, resolve, tune_section
from tapeid.report._pipeline import FigureOut, count, q, tune_stage
from tapeid.report._summary import headline, param_text, show, where_rows
from tapeid.units import percent

FS = 500.0
TAU = 0.004
OP = OperatingPoint(0.013, 0.019, 5.0, 0.28)
FMAX = 60.0  # fit band 1..60 Hz (the tension mode is at 46 Hz): a third of the fit time of 100 Hz


def truth_model():
    return linearise(TransportModel(make_effects(["transport_delay"])), PlantParameters(K=2000.0), OP,
                     {"transport_delay.tau": TAU})


def simulate_columns(seed: int, n_runs: int = 4, n: int = 1024, excite: bool = True) -> list[dict]:
    """Columns of each run: u = u0 + d (d white, 0.05 V), ZOH linear response, sensor noise; omega
    from the reel angles differenced over one sample (as an encoder gives it)."""
    from scipy.signal import cont2discrete  # here, not at the top: the collection does not pay for it

    lin = truth_model()
    Ad, Bd, *_ = cont2discrete((lin.A, lin.B, lin.C, lin.D), 1 / FS, method="zoh")
    lag = int(round(TAU * FS))
    rng = np.random.default_rng(seed)
    th1, th2 = lin.state_names.index("theta1"), lin.state_names.index("theta2")
    out = []
    for _ in range(n_runs):
        m = n + 200  # 200 samples of warm-up are dropped
        d = rng.standard_normal((m, 2)) * 0.05 if excite else np.zeros((m, 2))
        ud = np.vstack([np.zeros((lag, 2)), d[:-lag]])
        x, X = np.zeros(len(lin.A)), np.empty((m, len(lin.A)))
        for k in range(m):
            X[k] = x
            x = Ad @ x + Bd @ ud[k]
        # velocities as the transport measures them: encoder angles differenced over one sample
        omega = np.diff(X[199:, [th1, th2]], axis=0) * FS
        X, d = X[200:], d[200:]
        out.append({"t": np.arange(n) / FS, "u1": lin.u0[0] + d[:, 0], "u2": lin.u0[1] + d[:, 1],
                    "omega1": lin.x0[lin.state_names.index("omega1")] + omega[:, 0] + 1e-3 * rng.standard_normal(n),
                    "omega2": lin.x0[lin.state_names.index("omega2")] + omega[:, 1] + 1e-3 * rng.standard_normal(n),
                    "T": OP.tension + X @ lin.C[1] + 2e-3 * rng.standard_normal(n),
                    "d1": d[:, 0], "d2": d[:, 1], "r1": np.full(n, OP.r1), "r2": np.full(n, OP.r2)})
    return out


def make_dataset(path: Path, seed: int, excite: bool = True, n_runs: int = 4, name: str | None = None) -> Path:
    # The linear simulation holds the radii at OP; the reader integrates them from the logged
    # velocities (eqs. (1)-(2)), so start each run where the radii pass OP at mid-run.
    lin = truth_model()
    half = 0.5 * 1024 / FS * PlantParameters().thickness / (2 * np.pi)
    r1 = OP.r1 + half * lin.x0[lin.state_names.index("omega1")]
    r2 = OP.r2 - half * lin.x0[lin.state_names.index("omega2")]
    runs = [({"file": f"run-{i:02d}.csv", "kind": "noise_injection", "r1": r1, "r2": r2}, cols)
            for i, cols in enumerate(simulate_columns(seed, n_runs, excite=excite))]
    return write_dataset(path, name or path.name, FS, runs, plant={"K": 2000.0},
                         operating_point={"speed": OP.speed, "tension": OP.tension}, overwrite=True)


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="tapeid")
    report_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """Two good datasets, one with a corrupt CSV cell, one folder that is no dataset, one unexcited."""
    root = tmp_path_factory.mktemp("datasets")
    good_a = make_dataset(root / "drive-a", seed=1)
    good_b = make_dataset(root / "drive-b", seed=2)
    corrupt = make_dataset(root / "drive-corrupt", seed=3)
    run = corrupt / "run-02.csv"
    lines = run.read_text().splitlines()
    cells = lines[7].split(",")
    cells[3] = "12.5.3"  # omega1 of data row 7
    lines[7] = ",".join(cells)
    run.write_text("\n".join(lines) + "\n")
    notes = root / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("not a dataset\n")
    unexcited = make_dataset(root / "drive-unexcited", seed=4, excite=False)
    return {"a": good_a, "b": good_b, "corrupt": corrupt, "notes": notes, "unexcited": unexcited}


@pytest.fixture(scope="module")
def serial(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports") / "out"
    code = run_cli(["report", *map(str, inputs.values()), "-o", str(out), "--quiet", "--fmax", str(FMAX)])
    return out, code


def test_batch_writes_every_file_and_names_the_three_failures(inputs, serial):
    out, code = serial
    assert code == 3
    idx = json.loads((out / "index.json").read_text())
    assert (out / "index.html").is_file()
    by = {e["dataset"]: e for e in idx["datasets"]}
    assert list(by) == ["drive-a", "drive-b", "drive-corrupt", "notes", "drive-unexcited"]
    assert idx["summary"]["failed"]["value"] == 3 and idx["summary"]["ok"]["value"] == 2
    err = by["drive-corrupt"]["error"]
    assert "run-02.csv" in err and "row 7" in err and "'omega1'" in err and "12.5.3" in err
    assert "not a dataset" in by["notes"]["error"] and "dataset.toml" in by["notes"]["error"]
    assert "unexcited" in by["drive-unexcited"]["error"] and "u1" in by["drive-unexcited"]["error"]
    for name in ("drive-a", "drive-b"):
        d = out / name
        for f in ("report.html", "report.json", "report.pdf", "frf.csv", "frf.npz", "model.mat",
                  "figures/bode.png", "figures/coherence.png", "figures/residuals.png", STATE_FILE):
            assert (d / f).is_file() and (d / f).stat().st_size > 0, f"{name}/{f}"
        assert (d / "report.pdf").read_bytes()[:5] == b"%PDF-"
        assert (d / "figures/bode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        doc = json.loads((d / "report.json").read_text())
        assert set(doc["files"]) >= {"report.html", "report.pdf", "model.mat", "frf.csv"}
        assert doc["status"] == "ok" and by[name]["status"] == "ok"
        params = doc["stages"]["identify"]["fit"]["params"]
        # the synthetic plant: K = 2000 N/m, D = 2 N s/m, delay 4 ms (the fit models the ZOH itself)
        assert params["K"]["value"] == pytest.approx(2000.0, rel=0.03)
        assert params["D"]["value"] == pytest.approx(2.0, rel=0.10)
        assert params["tau"]["value"] == pytest.approx(TAU, abs=2e-4)
        assert doc["stages"]["identify"]["fit"]["hold"] == {"value": 1 / FS, "unit": "s"}
        assert params["K"]["unit"] == "N/m" and params["tau"]["unit"] == "s"
        # se is the larger of the Fisher and the between-runs error; the CRLB goes with the Fisher one
        assert 0 < params["K"]["se"] < 50 and params["K"]["crlb_sd"] == pytest.approx(params["K"]["se_fisher"], rel=0.2)
        assert params["K"]["se"] >= params["K"]["se_fisher"]
        f_true, _ = tension_mode(truth_model())
        assert doc["stages"]["identify"]["fit"]["tension_mode_hz"]["value"] == pytest.approx(f_true, rel=0.02)
        assert by[name]["params"]["K"] == params["K"]
        # the fitted model of the right structure lies inside the FRF's own 95% region at most
        # frequencies of the T channels, and its error is about one FRF standard deviation
        for ch in ("u1->T", "u2->T"):
            r = doc["stages"]["identify"]["residuals"][ch]
            assert r["inside_95"]["value"] > 0.6 and r["normalised_rms"]["value"] < 2.0, (ch, r)
        # the synthetic plant has a 4 ms delay that its [plant] table does not: the diagnosis finds it
        diag = doc["stages"]["diagnose"]
        assert diag["best"] == "transport_delay" and by[name]["best_effect"] == "transport_delay"
        assert diag["chain"]["steps"][0]["params"]["tau"] == pytest.approx(TAU, rel=0.05)
        assert by[name]["shrink"]["value"] > 0.8
        assert (d / "figures/diagnosis-channels.png").is_file()
    for name in ("drive-corrupt", "notes", "drive-unexcited"):
        doc = json.loads((out / name / "report.json").read_text())
        assert doc["status"] == "failed"
        assert index.relative_paths(doc["error"], doc["folder"], out) == by[name]["error"]
        assert "Traceback" not in (out / name / "report.html").read_text()


class _Spans(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.spans, self._cur = [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "span" and "data-path" in a:
            self._cur = [a["data-path"], a["data-unit"], "", a]

    def handle_data(self, data):
        if self._cur is not None:
            self._cur[2] += data

    def handle_endtag(self, tag):
        if tag == "span" and self._cur is not None:
            self.spans.append(tuple(self._cur))
            self._cur = None


def _check_page(page: Path, doc: dict) -> int:
    parser = _Spans()
    text = page.read_text()
    parser.feed(text)
    visible = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", text)
    assert not re.search(r"\b(nan|inf|-inf|infinity)\b", visible, re.IGNORECASE)
    for path, unit, shown, attrs in parser.spans:
        value = resolve(doc, path)
        parent = resolve(doc, path.rpartition("|")[0])
        assert unit == parent.get("unit", ""), path
        if value is None:
            assert shown == "—", path
        else:
            # shown in the unit an engineer reads (data-factor: shown / SI), to the digits its error
            # supports: the JSON's value within half the last digit shown, or 4 significant digits
            factor = float(attrs.get("data-factor", 1.0))
            last = 10.0 ** -len(shown.split(".")[1]) if "." in shown else 1.0
            assert abs(float(shown) - value * factor) <= max(0.5 * last * (1 + 1e-9), 6e-4 * abs(value * factor)), \
                (path, shown, value)
    return len(parser.spans)


def test_every_number_on_the_pages_equals_report_json(serial):
    out, _ = serial
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    n = _check_page(out / "drive-a" / "report.html", doc)
    assert n >= 50
    paths = {s[0] for s in (_collect(out / "drive-a" / "report.html"))}
    for needed in ("stages|identify|fit|params|K|value", "stages|identify|fit|params|tau|se",
                   "stages|identify|fit|tension_mode_hz|value", "stages|validate|excitation|d1_std|value"):
        assert needed in paths
    idx = json.loads((out / "index.json").read_text())
    assert _check_page(out / "index.html", idx) >= 3 + 2 * 5
    json.loads((out / "drive-a" / "report.json").read_text(), parse_constant=lambda c: pytest.fail(c))


def _collect(page: Path):
    p = _Spans()
    p.feed(page.read_text())
    return p.spans


def test_rerun_skips_up_to_date_reports_and_force_redoes(inputs, serial, tmp_path):
    out, _ = serial
    before = (out / "index.json").read_text()
    mtime = (out / "drive-a" / "report.json").stat().st_mtime_ns
    res = run_batch(list(inputs.values()), out, Settings(fmax_hz=FMAX))
    assert res.skipped == ("drive-a", "drive-b")
    assert set(res.computed) == {"drive-corrupt", "notes", "drive-unexcited"} and res.failures == 3
    assert (out / "drive-a" / "report.json").stat().st_mtime_ns == mtime
    assert (out / "index.json").read_text() == before


# --------------------------------------------------------------- resume (cheap stages, no fit)

INTERRUPT = {"at": None}


def _light(ctx) -> StageOutput:
    ds = ctx.need("validate", "dataset")
    T = np.concatenate([r.signals["T"] for r in ds.runs])
    return StageOutput({"tension_max": q(T.max(), "N"), "runs": count(len(ds.runs))})


def _interrupt(ctx) -> StageOutput:
    if INTERRUPT["at"] == ctx.path.name:
        raise KeyboardInterrupt
    return StageOutput({})


LIGHT = (Stage("validate", validate_stage), Stage("light", _light), Stage("interrupt", _interrupt))


def test_interrupted_batch_resumes_and_redoes_only_the_unfinished(inputs, tmp_path):
    paths = [inputs["a"], inputs["b"], inputs["corrupt"]]
    settings = Settings(formats=("json",))
    ref = tmp_path / "ref"
    run_batch(paths, ref, settings, stages=LIGHT)
    out = tmp_path / "out"
    INTERRUPT["at"] = "drive-b"
    try:
        with pytest.raises(KeyboardInterrupt):
            run_batch(paths, out, settings, stages=LIGHT)
    finally:
        INTERRUPT["at"] = None
    partial = json.loads((out / "index.json").read_text())
    assert [e["status"] for e in partial["datasets"]] == ["ok", "pending", "pending"]
    assert (out / "drive-a" / "report.json").is_file() and not (out / "drive-b" / "report.json").exists()
    assert not list(out.rglob("*.tmp"))
    res = run_batch(paths, out, settings, stages=LIGHT)
    assert res.skipped == ("drive-a",) and res.computed == ("drive-b", "drive-corrupt")
    # the same index, but for the output folder named in the next step's command
    assert (out / "index.json").read_text().replace(str(out), str(ref)) == (ref / "index.json").read_text()
    # a changed data file makes its report stale; the others stay up to date
    data = tmp_path / "drive-a"
    shutil.copytree(inputs["a"], data)
    paths2 = [data, inputs["b"]]
    run_batch(paths2, tmp_path / "o2", settings, stages=LIGHT)
    with open(data / "run-01.csv", "a") as fh:
        fh.write("")
    (data / "dataset.toml").write_text((data / "dataset.toml").read_text() + '\nnotes = "re-logged"\n')
    res = run_batch(paths2, tmp_path / "o2", settings, stages=LIGHT)
    assert res.computed == ("drive-a",) and res.skipped == ("drive-b",)
    res = run_batch(paths2, tmp_path / "o2", settings, stages=LIGHT, force=True)
    assert res.computed == ("drive-a", "drive-b")


def _die(ctx) -> StageOutput:
    if os.environ.get("TAPEID_TEST_DIE_AT") == ctx.path.name:
        os._exit(3)  # a worker killed mid-report (OOM killer, kill -9)
    return StageOutput({})


DYING = (Stage("validate", validate_stage), Stage("light", _light), Stage("die", _die))


def test_a_killed_worker_is_recorded_and_the_rerun_redoes_only_the_unfinished(inputs, tmp_path, monkeypatch):
    paths = [inputs["a"], inputs["b"], inputs["corrupt"], inputs["notes"]]
    settings = Settings(formats=("json",))
    run_batch(paths, tmp_path / "ref", settings, stages=DYING)
    out = tmp_path / "out"
    monkeypatch.setenv("TAPEID_TEST_DIE_AT", "drive-b")
    res = run_batch(paths, out, settings, jobs=2, stages=DYING)
    by = {e["dataset"]: e for e in res.index["datasets"]}
    assert by["drive-b"]["status"] == "failed" and "worker process died" in by["drive-b"]["error"]
    assert res.failures == sum(e["status"] != "ok" for e in by.values()) >= 2
    assert not (out / "drive-b" / "report.json").exists()
    finished = {n for n, e in by.items() if e["status"] == "ok"}
    monkeypatch.delenv("TAPEID_TEST_DIE_AT")
    res = run_batch(paths, out, settings, stages=DYING)
    assert set(res.skipped) == finished and "drive-b" in res.computed
    assert set(res.skipped) | set(res.computed) == {"drive-a", "drive-b", "drive-corrupt", "notes"}
    assert (out / "index.json").read_text().replace(str(out), str(tmp_path / "ref")) == \
        (tmp_path / "ref" / "index.json").read_text()


# --------------------------------------------------------------- a kill at any instant (issue 27)
#
# The batch process (1 job) or the worker (2 jobs) is SIGKILLed before each file-system call that
# writes (every write boundary) of the last dataset's report and the index after it, and at random
# instants; each rerun must resume, redo only the unfinished reports and end with the index of an
# uninterrupted run, every file of the output recorded in its folder's manifest. The trials start
# from a forkserver (one import of tapeid, then a fork per trial) and fork their pool's workers, so
# that a trial costs a fraction of a second.

#: The file-system calls that change a folder or complete a file; a kill before any of them is a write boundary.
FS_CALLS = ("open", "write", "fsync", "ftruncate", "chmod", "replace", "rename", "unlink", "rmdir", "mkdir")
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT
KILL_SPEC = "TAPEID_TEST_KILL_SPEC"


def _cheap(ctx) -> StageOutput:
    """A stage that reads nothing but the folder's name, with one small figure (a file in ``figures/``)."""
    import matplotlib.figure  # here, not at the top: the collection does not pay for it

    fig = matplotlib.figure.Figure(figsize=(0.5, 0.5))
    fig.text(0.5, 0.5, ctx.path.name[-1])
    return StageOutput({"name": ctx.path.name}, figures=(FigureOut("mark", "the dataset's letter", fig),))


def _arm_kill(spec: dict) -> None:
    real = {n: getattr(os, n) for n in FS_CALLS}
    log = real["open"](spec["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644) if spec.get("log") else None
    count, t0 = [0], time.perf_counter()

    def wrap(name):
        def call(*args, **kwargs):
            if name == "open" and not (args[1] if len(args) > 1 else kwargs.get("flags", 0)) & _WRITE_FLAGS \
                    or name == "mkdir" and os.path.isdir(args[0]):
                return real[name](*args, **kwargs)  # opening to read, or making a folder that exists, writes nothing
            count[0] += 1
            if count[0] == spec.get("k"):
                os.kill(os.getpid(), signal.SIGKILL)
            if log is not None:
                line = f"{count[0]} {time.perf_counter() - t0:.6f} {name} {args[0] if args else ''}\n"
                real["write"](log, line.encode())
            return real[name](*args, **kwargs)
        return call

    for name in FS_CALLS:
        setattr(os, name, wrap(name))
    if spec.get("delay") is not None:
        timer = threading.Timer(spec["delay"], os.kill, (os.getpid(), signal.SIGKILL))
        timer.daemon = True
        timer.start()


def _arm(ctx) -> StageOutput:
    """The last stage: in the dataset the kill spec names (the JSON file of $TAPEID_TEST_KILL_SPEC),
    count the writing file-system calls from here on and SIGKILL this process before call ``k`` or
    after ``delay`` s (``log``: write the calls down; ``once``: a marker file, only the first time)."""
    path = os.environ.get(KILL_SPEC)
    if not path or not os.path.isfile(path):
        return StageOutput({})
    spec = json.loads(Path(path).read_text())
    if spec["dataset"] == ctx.path.name and os.getpid() != spec["spare"] \
            and not (spec.get("once") and os.path.exists(spec["once"])):
        if spec.get("once"):
            Path(spec["once"]).touch()
        _arm_kill(spec)
    return StageOutput({})


KILLING = (Stage("mark", _cheap), Stage("arm", _arm))
#: An earlier run's stages: reports of other content, which a killed run is replacing.
OLD = (Stage("mark", _cheap),)
KILL_SETTINGS = Settings(formats=("json", "html"))


def _no_fsync(fd: int) -> None:
    """fsync makes a file last through a power cut, which a kill is not: the trials skip its 10 ms."""


def _kill_trial(paths: list, out: str, jobs: int, spec: dict, spec_path: str) -> None:
    os.setpgrp()  # a group of its own with its workers: a hung trial is ended whole
    Path(spec_path).write_text(json.dumps(spec))
    os.environ[KILL_SPEC] = spec_path
    os.fsync = _no_fsync  # still a write boundary (counted by _arm_kill), as cheap as the others
    batch_module.START_METHOD = "fork"  # this process is a fresh single-threaded fork of the forkserver
    run_batch(paths, out, KILL_SETTINGS, jobs=jobs, stages=KILLING)


@pytest.fixture(scope="module")
def kill_lab(tmp_path_factory):
    """Two small datasets, the forkserver the trials start from, a reference run and a stale output."""
    root = tmp_path_factory.mktemp("kill")
    paths = [make_dataset(root / "data" / f"k-{c}", seed=10 + i, n_runs=2) for i, c in enumerate("ab")]
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["matplotlib.figure", "tapeid.report", __name__])
    with pytest.MonkeyPatch.context() as mpatch:  # the forkserver ignores sys.path: it finds this module so
        mpatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(Path(__file__).parent),
                                                                    os.environ.get("PYTHONPATH")])))
        mp.forkserver.ensure_running()
    ref = run_batch(paths, root / "ref", KILL_SETTINGS, stages=KILLING)
    assert ref.failures == 0
    run_batch(paths, root / "old", KILL_SETTINGS, stages=OLD)
    lab = {"root": root, "paths": paths, "ctx": ctx, "n": 0,
           "names": [p.name for p in paths], "ref": root / "ref", "old": root / "old"}
    yield lab


def _run_trial(lab: dict, jobs: int, spec: dict, over_old: bool) -> tuple[Path, int]:
    """One killed batch into a fresh output (a copy of the stale one with ``over_old``); returns it and the exit code."""
    lab["n"] += 1
    out = lab["root"] / f"t{lab['n']:03d}"
    if over_old:
        shutil.copytree(lab["old"], out, symlinks=True)
    spec = {"spare": os.getpid(), **spec}
    p = lab["ctx"].Process(target=_kill_trial, args=(lab["paths"], str(out), jobs, spec, str(out) + ".spec.json"))
    p.start()
    p.join(120)
    if p.is_alive():
        os.killpg(p.pid, signal.SIGKILL)
        p.join()
        pytest.fail(f"a killed batch hung (jobs={jobs}, {spec}, over an earlier run: {over_old})")
    return out, p.exitcode


def _boundaries(lab: dict, jobs: int, target: str) -> tuple[int, int, float]:
    """Writing calls from the target's last stage to the end of the process doing it, how many of
    them write the target's report folder (they come first), and their duration [s]."""
    log = lab["root"] / f"calls-{jobs}.log"
    out, code = _run_trial(lab, jobs, {"dataset": target, "log": str(log)}, over_old=False)
    assert code == 0
    calls = [line.split(maxsplit=3) for line in log.read_text().splitlines()]
    own = max(int(c[0]) for c in calls if c[2] != "fsync" and str(out / target) in c[3])
    return len(calls), own, float(calls[-1][1])


def _finished(out: Path, ref: Path, name: str) -> bool:
    """True when ``out/name`` holds the reference's report, complete (its state file too)."""
    try:
        doc = (out / name / "report.json").read_text().replace(str(out), str(ref))
        state = json.loads((out / name / STATE_FILE).read_text())
    except FileNotFoundError:
        return False
    return doc == (ref / name / "report.json").read_text() and \
        state == json.loads((ref / name / STATE_FILE).read_text())


def _assert_resumes(lab: dict, out: Path) -> None:
    """The rerun into a killed batch's output: no refusal, only the unfinished redone, the reference's
    index, and every file recorded in its folder's manifest (no temporary file, no pending entry)."""
    names, ref = lab["names"], lab["ref"]
    done = {n for n in names if _finished(out, ref, n)}
    res = run_batch(lab["paths"], out, KILL_SETTINGS, stages=KILLING)
    assert set(res.skipped) == done and set(res.computed) == set(names) - done and res.failures == 0
    assert (out / "index.json").read_text().replace(str(out), str(ref)) == (ref / "index.json").read_text()
    assert not [p for p in out.rglob("*") if is_temporary(p.name) or p.name == ".tapeid-lock"]
    for folder in [out, *(out / n for n in names)]:
        files = [out / "index.json", out / "index.html"] if folder == out else \
            [p for p in folder.rglob("*") if p.is_file() and p.name != ".tapeid-manifest.json"]
        doc = json.loads((folder / ".tapeid-manifest.json").read_text())
        assert "pending" not in doc
        assert doc["files"] == {str(p.relative_to(folder).as_posix()): sha256_file(p) for p in files}
    # and the output is tapeid's own for the next run too
    check_outputs(discover(lab["paths"], out), out, lab["paths"])


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_kill_at_every_write_boundary_resumes(kill_lab, jobs, monkeypatch):
    """Before every writing call of the last dataset's report (its figure, report.html, report.json,
    state file, the manifest before and after the renames, the lock) and, with 1 job, of the index
    after it; each also over an earlier run's reports of other content (with 1 job: each of the
    report's calls, where the files replaced are the report's own)."""
    monkeypatch.setattr(os, "fsync", _no_fsync)
    target = kill_lab["names"][-1]
    n_calls, n_report, _ = _boundaries(kill_lab, jobs, target)
    assert n_report >= 20 and n_calls >= n_report + (20 if jobs == 1 else 0)  # 4 files, 2 manifests, lock; the index
    for k in range(1, n_calls + 2):
        for over_old in (False, True) if jobs == 1 and k <= n_report + 1 else (False,):
            out, code = _run_trial(kill_lab, jobs, {"dataset": target, "k": k}, over_old)
            assert code == (-signal.SIGKILL if jobs == 1 and k <= n_calls else 0), (k, over_old)
            _assert_resumes(kill_lab, out)


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_kill_at_random_instants_resumes(kill_lab, jobs, monkeypatch):
    """At a random instant of either dataset's writing (26 trials per number of jobs, 52 in all;
    $TAPEID_KILL_TRIALS asks for more), half of them over an earlier run's reports."""
    monkeypatch.setattr(os, "fsync", _no_fsync)
    rng = np.random.default_rng(27 + jobs)
    *_, span = _boundaries(kill_lab, jobs, kill_lab["names"][-1])
    for trial in range(int(os.environ.get("TAPEID_KILL_TRIALS", 26))):
        target = kill_lab["names"][rng.integers(2)]
        out, _ = _run_trial(kill_lab, jobs, {"dataset": target, "delay": float(rng.uniform(0, 1.5 * span))},
                            over_old=bool(trial % 2))
        _assert_resumes(kill_lab, out)


def test_a_dask_worker_lost_between_two_writes_is_replaced_and_the_batch_completes(kill_lab, monkeypatch):
    """Under the Dask scheduler a worker killed before a writing call of a report (the first, the
    middle one, the last) is restarted by its nanny and the task retried: the retry
    is not refused by what the dead worker left, the batch ends with the reference's index, and a
    rerun redoes nothing."""
    from distributed import LocalCluster  # optional: dask.distributed

    monkeypatch.setattr(os, "fsync", _no_fsync)
    target = kill_lab["names"][-1]
    n_calls, _, _ = _boundaries(kill_lab, 2, target)
    spec_path = kill_lab["root"] / "dask-spec.json"
    monkeypatch.setenv(KILL_SPEC, str(spec_path))  # the workers inherit it when they start
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        for k in sorted({1, n_calls // 2, n_calls}):
            kill_lab["n"] += 1
            out = kill_lab["root"] / f"t{kill_lab['n']:03d}"
            once = kill_lab["root"] / f"dask-killed-{k}"
            spec_path.write_text(json.dumps({"dataset": target, "k": k, "once": str(once), "spare": os.getpid()}))
            res = run_batch(kill_lab["paths"], out, KILL_SETTINGS, scheduler=cluster.scheduler_address,
                            stages=KILLING)
            assert once.exists(), k  # the worker was armed (and killed before call k)
            # the retry redid the report, or found it finished (a kill before the lock's release)
            assert res.failures == 0 and set(res.computed) | set(res.skipped) == set(kill_lab["names"]), k
            assert (out / "index.json").read_text().replace(str(out), str(kill_lab["ref"])) == \
                (kill_lab["ref"] / "index.json").read_text()
            _assert_resumes(kill_lab, out)


def _numbers(out: Path, names) -> dict:
    return {n: json.loads((out / n / "report.json").read_text())["stages"] for n in names}


def _entries(out: Path, names=None) -> list:
    """The index's entries with the paths they name relative to the index made absolute again and
    the output folder in the next step's command replaced by OUT (so folders can be compared)."""
    rows = []
    for e in json.loads((out / "index.json").read_text())["datasets"]:
        if names is not None and e["dataset"] not in names:
            continue
        e = {k: v for k, v in e.items() if k != "report"}
        if e.get("folder"):
            absolute = os.path.normpath(out / e["folder"])
            if e.get("error"):
                e["error"] = e["error"].replace(e["folder"], absolute)
            e["failures"] = [m.replace(e["folder"], absolute) for m in e.get("failures", [])]
            e["folder"] = absolute
        e["next"] = [{**n, "command": n["command"].replace(str(out), "OUT") if n.get("command") else None}
                     for n in e.get("next") or []]
        rows.append(e)
    return rows


#: One dataset to fit and the three failures: the parallel runs do the same work as the serial one.
PARALLEL = ("a", "corrupt", "notes", "unexcited")
PARALLEL_NAMES = ("drive-a", "drive-corrupt", "notes", "drive-unexcited")


def test_process_pool_equals_serial(inputs, serial, tmp_path):
    out, _ = serial
    res = run_batch([inputs[k] for k in PARALLEL], tmp_path / "pool", Settings(fmax_hz=FMAX, formats=("json",)),
                    jobs=2)
    assert res.failures == 3
    assert len({o["pid"] for o in res.outcomes}) == 2  # two worker processes did the work
    assert _entries(tmp_path / "pool") == _entries(out, PARALLEL_NAMES)
    assert _numbers(tmp_path / "pool", ["drive-a"]) == _numbers(out, ["drive-a"])
    assert all(o["peak_rss_mb"] < 1024 for o in res.outcomes)


def test_dask_local_cluster_equals_serial(inputs, serial, tmp_path):
    from distributed import LocalCluster

    out, _ = serial
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = run_batch([inputs[k] for k in PARALLEL], tmp_path / "dask", Settings(fmax_hz=FMAX, formats=("json",)),
                        scheduler=cluster.scheduler_address)
    assert res.failures == 3
    assert _entries(tmp_path / "dask") == _entries(out, PARALLEL_NAMES)
    assert _numbers(tmp_path / "dask", ["drive-a"]) == _numbers(out, ["drive-a"])


# --------------------------------------------------------------- arguments, progress


def test_bad_arguments_are_refused_before_any_work(inputs, tmp_path, capsys):
    out = tmp_path / "never"
    with pytest.raises(ParameterError, match="do not exist: .*missing-drive"):
        run_cli(["report", str(inputs["a"]), str(tmp_path / "missing-drive"), "-o", str(out)])
    assert not out.exists()
    afile = tmp_path / "a-file"
    afile.write_text("x")
    with pytest.raises(ParameterError, match="output folder is a file"):
        run_batch([inputs["a"]], afile)
    with pytest.raises(ParameterError, match="--tune .*no such file"):
        run_cli(["report", str(inputs["a"]), "-o", str(out), "--tune", str(tmp_path / "spec.toml")])
    with pytest.raises(ParameterError, match="--fit K,Q: unknown parameter 'Q'"):
        run_cli(["report", str(inputs["a"]), "-o", str(out), "--fit", "K,Q"])
    with pytest.raises(ParameterError, match="unknown format"):
        run_cli(["report", str(inputs["a"]), "-o", str(out), "--format", "html,docx"])
    assert not out.exists()
    # a folder of datasets stands for its subfolders; names stay unique
    items = discover([inputs["a"].parent, inputs["a"]], tmp_path / "o")
    names = [i.name for i in items]
    assert names[:5] == sorted(["drive-a", "drive-b", "drive-corrupt", "drive-unexcited", "notes"])
    assert names[5] == "drive-a-2"
    # `datasets/*` also expands to the README and scripts beside the datasets: left out and named
    readme = tmp_path / "README.md"
    readme.write_text("the datasets\n")
    items = discover([readme, inputs["a"]], tmp_path / "o")
    assert [i.name for i in items] == ["drive-a"] and ignored_files([readme, inputs["a"]]) == [str(readme)]
    with pytest.raises(ParameterError, match="no dataset among the paths given .*README.md.*expected dataset folders"):
        discover([readme], tmp_path / "o")


def test_progress_bars_on_a_terminal_and_lines_elsewhere():
    buf = io.StringIO()
    p = Progress(2, stream=buf, verbosity=1, tty=True)
    p.stage("drive-a", "identify", 1, 3)
    p.done("drive-a", "ok", seconds=1.0)
    p.done("drive-b", "failed", error="validate: bad")
    text = buf.getvalue()
    assert "\x1b[" in text and "[######" in text and "identify" in text
    assert "[2/2] drive-b: FAILED: validate: bad" in text
    buf = io.StringIO()
    p = Progress(2, stream=buf, verbosity=0, tty=False)
    p.stage("drive-a", "identify", 1, 3)
    p.done("drive-a", "ok", seconds=1.0)
    p.done("drive-b", "failed", error="validate: bad")
    assert buf.getvalue() == "[2/2] drive-b: FAILED: validate: bad\n"
    buf = io.StringIO()
    p = Progress(1, stream=buf, verbosity=2, tty=False)
    p.stage("drive-a", "identify", 1, 3)
    assert re.fullmatch(r"\[1/1\] drive-a: identify \(2/3\), \d+ s elapsed, (about \d+ s left|estimating the rest)\n",
                        buf.getvalue()), buf.getvalue()


# --------------------------------------------------------------- MATLAB logs, exports


def test_mat_reader_with_a_column_mapping_matches_the_csv_dataset(inputs, tmp_path):
    import scipy.io  # here, not at the top: the collection does not pay for it

    csv_ds = load_dataset(inputs["a"])
    folder = tmp_path / "mat-drive"
    folder.mkdir()
    names = {"t": "time", "u1": "cmd1", "u2": "cmd2", "omega1": "w1", "omega2": "w2", "T": "tension",
             "d1": "n1", "d2": "n2", "r1": "radius1", "r2": "radius2"}
    log = {"time": csv_ds.runs[0].t, "bench": {}}
    for col, var in names.items():
        if col != "t":
            log["bench"][var] = np.column_stack([r.signals[col] for r in csv_ds.runs])
    scipy.io.savemat(folder / "log.mat", log)
    cols = ", ".join(f'{c} = "bench.{v}"' if c != "t" else f'{c} = "{v}"' for c, v in names.items())
    runs = "".join(f'\n[[run]]\nkind = "noise_injection"\nr1 = {r.r1!r}\nr2 = {r.r2!r}\n' for r in csv_ds.runs)
    (folder / "dataset.toml").write_text(
        f'format = "tapeid-dataset/1"\nname = "from-matlab"\nsample_rate_hz = {FS}\n'
        f'[plant]\nK = 2000.0\n[operating_point]\nspeed = 5.0\ntension = 0.28\n'
        f'[mat]\nfile = "log.mat"\ncolumns = {{ {cols} }}\n{runs}')
    ds = load_mat_dataset(folder)
    assert ds.name == "from-matlab" and len(ds.runs) == 4 and ds.runs[0].file == folder / "log.mat"
    for r_mat, r_csv in zip(ds.runs, csv_ds.runs):
        np.testing.assert_array_equal(r_mat.t, r_csv.t)
        for col in ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "r1", "r2"):
            np.testing.assert_array_equal(r_mat.signals[col], r_csv.signals[col])
    np.testing.assert_allclose(estimate_frf(ds).response, estimate_frf(csv_ds).response, rtol=1e-6, atol=1e-9)
    # the pipeline's validate stage reads it too
    from tapeid.report import Context

    out = validate_stage(Context(folder, Settings(), {}))
    assert out.section["format"] == "mat" and out.section["noise_runs"]["value"] == 4
    # errors name the file and the variable
    toml = (folder / "dataset.toml").read_text()
    (folder / "dataset.toml").write_text(toml.replace('"bench.w2"', '"bench.omega_2"'))
    with pytest.raises(DatasetError, match=r"log\.mat: variable 'bench\.omega_2' \(mapped to column 'omega2'\) not found"):
        load_mat_dataset(folder)
    (folder / "dataset.toml").write_text(toml.replace('T = "bench.tension", ', ""))
    with pytest.raises(DatasetError, match=r"\[mat.columns\] does not map the required column\(s\) T"):
        load_mat_dataset(folder)
    bad = dict(log)
    # a NaN signal sample excludes its run (issue 22: the assessment's, as the CSV reader's runs); a NaN
    # time stamp cannot be read
    nan_w1 = np.array(log["bench"]["w1"], float)
    nan_w1[9, 0] = np.nan
    bad["bench"] = dict(log["bench"], w1=nan_w1)
    scipy.io.savemat(folder / "log.mat", bad)
    (folder / "dataset.toml").write_text(toml)
    a = assess_dataset(load_mat_dataset(folder))
    assert len(a.excluded) == 1 and len(a.used) == 3 and "non-finite samples in omega1" in a.excluded[0].reason
    bad_t = np.array(log["time"], float)
    bad_t[9] = np.nan
    scipy.io.savemat(folder / "log.mat", dict(log, time=bad_t))
    with pytest.raises(DatasetError, match=r"log\.mat, run 1, column 't' \(variable 'time'\), sample 10"):
        load_mat_dataset(folder)
    # the same clock rules as the CSV reader (tapeid.data._clock): a dropped sample splits the runs, strict refuses it
    late = dict(log, time=np.where(np.arange(1024) >= 500, log["time"] + 1.0 / FS, log["time"]))
    scipy.io.savemat(folder / "log.mat", late)
    with pytest.raises(DatasetError, match=r"log\.mat, run 1: sample 501, column 't': step .* the clock must be uniform"):
        load_mat_dataset(folder, strict_clock=True)
    split = load_mat_dataset(folder)
    gaps = split.findings_of_kind("gap")
    assert [(f.run, f.count, round(f.time_s * FS)) for f in gaps] == [(i, 1, 499) for i in range(4)]
    # every run split at sample 500 of 1025: both segments kept whole (500 and 524 samples, at least half the
    # longest), the frequency response on the 524-sample lines
    assert sorted((r.source_run, r.segment, r.n_samples) for r in split.runs) == [(i, s, n) for i in range(4)
                                                                                for s, n in ((0, 500), (1, 524))]
    assert not split.findings_of_kind("segment_unused")
    section = validate_stage(Context(folder, Settings(), {})).section       # the report reads segments alike
    assert section["noise_runs"]["value"] == 8 and section["samples_per_run"]["value"] == 524


def test_exports_python_control_matlab_and_csv(serial):
    import scipy.io  # here, not at the top: the collection does not pay for it

    out, _ = serial
    import control

    from tapeid.ident import FitResult, FrequencyResponse

    d = out / "drive-a"
    doc = json.loads((d / "report.json").read_text())
    fit_doc = {"params": {n: {k: p[k] for k in ("value", "se", "unit")}
                          for n, p in doc["stages"]["identify"]["fit"]["params"].items()},
               "model": doc["stages"]["identify"]["fit"]["model"], "cost": 0.0, "solver_status": "Solve_Succeeded"}
    fit = FitResult.from_json(fit_doc)
    lin = fit.linear_model()
    m = scipy.io.loadmat(d / "model.mat", simplify_cells=True)
    for k in "ABCD":
        np.testing.assert_allclose(m[k], getattr(lin, k), rtol=1e-12, atol=1e-12 * np.abs(getattr(lin, k)).max())
    assert m["delay"] == pytest.approx(doc["stages"]["identify"]["fit"]["params"]["tau"]["value"], rel=1e-12)
    assert m["delay"] == pytest.approx(doc["stages"]["identify"]["fit"]["delay"]["value"], rel=1e-12)
    f = np.array([5.0, 30.0, 80.0])
    ss, delay = export.to_statespace(fit)
    assert isinstance(ss, control.StateSpace) and delay == pytest.approx(lin.delay)
    g_ss = np.moveaxis(ss(2j * np.pi * f), -1, 0) * np.exp(-2j * np.pi * f * delay)[:, None, None]
    np.testing.assert_allclose(g_ss, lin.response(f), rtol=1e-8)
    tf, delay_tf = export.to_transfer_function(fit)
    assert isinstance(tf, control.TransferFunction) and delay_tf == delay
    np.testing.assert_allclose(np.moveaxis(tf(2j * np.pi * f), -1, 0) * np.exp(-2j * np.pi * f * delay)[:, None, None],
                               lin.response(f), rtol=1e-5)
    tfp, zero = export.to_transfer_function(fit, pade_order=6)
    assert zero == 0.0
    np.testing.assert_allclose(np.moveaxis(tfp(2j * np.pi * f), -1, 0), lin.response(f), rtol=1e-3)
    frf = FrequencyResponse.load_npz(d / "frf.npz")
    table = np.loadtxt(d / "frf.csv", delimiter=",", skiprows=1)
    header = (d / "frf.csv").read_text().splitlines()[0].split(",")
    # the one frf.csv (as tapeid identify -o writes it): per channel magnitude, phase and their 95 %
    # bounds, then the coherence per output and the condition number
    assert header[:6] == ["f_hz", "u1->V_mag_db", "u1->V_phase_deg", "u1->V_mag_lo_db", "u1->V_mag_hi_db",
                          "u1->V_phase_ci_deg"]
    assert header[-3:] == ["coherence_V", "coherence_T", "condition_number"] and len(header) == 1 + 4 * 5 + 3
    np.testing.assert_allclose(table[:, 0], frf.freqs_hz, rtol=1e-9)
    np.testing.assert_allclose(table[:, header.index("u2->T_mag_db")], frf.magnitude_db("u2->T"), rtol=1e-8)
    np.testing.assert_allclose(table[:, header.index("u1->T_phase_deg")], frf.phase_deg("u1->T"), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(table[:, header.index("coherence_T")], frf.coherence[:, 1], rtol=1e-8)
    lo = np.array([header.index(h) for h in header if h.endswith("_mag_lo_db")])  # -inf: no lower bound
    assert np.isfinite(np.delete(table, lo, axis=1)).all()
    assert (table[:, header.index("u2->T_mag_lo_db")] < table[:, header.index("u2->T_mag_db")]).all()


def test_tune_stage_tunes_the_fitted_plant_and_the_page_shows_its_margins():
    """The --tune stage on the fit of paper-fig4 (tests/data/fit-paper-fig4.json): the tuned
    design's verified crossover beats the starting design's, and its margins reach the page."""
    root = Path(__file__).resolve().parent
    fit = FitResult.from_json(json.loads((root / "data" / "fit-paper-fig4.json").read_text()))
    spec = root.parent / "design" / "tune.toml"
    ctx = Context(root, Settings(tune_spec=str(spec), tune_spec_text=spec.read_text()),
                  {"identify": StageOutput({}, {"fit": fit})})
    out = tune_stage(ctx)
    sec = out.section
    assert sec["stable"] is True and sec["solver_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert sec["crossover_rad_s"] >= sec["start_crossover_rad_s"]["tension_loop"]
    nominal = [m for m in sec["margins"] if m["loop"] == "tension_loop" and m["case"] in ("nominal", "", None)]
    assert nominal and all(m["pm_deg"] >= 45.0 - 0.5 and m["gm_db"] >= 6.0 - 0.1 for m in nominal)
    doc = {"stages": {"tune": sec}}
    html = tune_section(Page(doc, "t"), sec, "stages|tune|")
    assert "Tuned design" in html and f'{sec["crossover_rad_s"]:.4g}' in html


# --------------------------------------------------------------- issue 15: one truth, summary first


def _pdf_text(pdf: bytes, tmp_path: Path) -> str:
    """The PDF's text layer (poppler's pdftotext; without it, the text the typesetter placed)."""
    import subprocess

    exe = shutil.which("pdftotext")
    if exe is None:
        return _LAST_LAYOUT_TEXT.get(len(pdf), "")
    f = tmp_path / "r.pdf"
    f.write_bytes(pdf)
    return subprocess.run([exe, "-layout", str(f), "-"], capture_output=True, text=True, check=True).stdout


#: pdf size -> the text the layout placed (the fallback of `_pdf_text` where poppler is missing)
_LAST_LAYOUT_TEXT: dict[int, str] = {}


def _render_pdf(doc: dict, pngs: dict) -> bytes:
    from tapeid.report._pdf import layout

    pdf = render_pdf(doc, (), pngs)
    _LAST_LAYOUT_TEXT[len(pdf)] = " ".join(o[3] for page in layout(doc, pngs).pages for o in page if o[0] == "text")
    return pdf


def _flat(text: str) -> str:
    return " ".join(text.split())


def _tricky_doc(out: Path) -> dict:
    """drive-a's report with a failed trial (sensor_lag alone hit IPOPT's iteration limit), tau
    at its lower bound and its chain: every file must say the same about all three."""
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    doc.pop("summary", None)
    tau = doc["stages"]["identify"]["fit"]["params"]["tau"]
    tau.update(value=0.0, se=1.149e-06, at_bound=True, bound_side="lower")
    d = doc["stages"]["diagnose"]
    trial = {"step": 1, "action": "add", "effect": "sensor_lag", "structure": ["sensor_lag"], "values": {},
             "cost": None, "dof": 0, "solver_status": "Maximum_Iterations_Exceeded", "lr": None, "threshold": 10.8,
             "decision": "failed", "note": "", "parent_cost": 1.0}
    d["selection"] = list(d.get("selection", [])) + [trial]
    d["ranking"] = [r for r in d["ranking"] if r["effect"] != "sensor_lag"] + [
        {"effect": "sensor_lag", "params": {}, "misfit_before": 1.0, "misfit_after": 1.0, "shrink": 0.0, "score": 0.0,
         "significant": False}]  # what a failed trial leaves in the ranking: no parameters, shrink 0
    doc["warnings"] = list(doc["warnings"]) + [{"stage": "diagnose", "message": failed_trial_message(trial)}]
    return with_summary(doc, out / "drive-a")


def test_one_truth_html_pdf_json_and_index_agree(serial, tmp_path):
    """Issue 15, "one truth": a failed trial, a bounded parameter and a chain, said alike everywhere."""
    out, _ = serial
    doc = _tricky_doc(out)
    pngs = {f["name"]: (out / "drive-a" / f["file"]).read_bytes() for f in doc["figures"]}
    page = _flat(html.unescape(re.sub(r"<[^>]+>", " ", render_report(doc, pngs))))
    pdf = _flat(_pdf_text(_render_pdf(doc, pngs), tmp_path))
    idx = index.build([index.entry(doc, "drive-a")], out)
    idx_page = _flat(html.unescape(re.sub(r"<[^>]+>", " ", render_index(idx))))
    s = doc["summary"]
    # the failed fit is a warning in the summary, the warnings, the PDF and the index
    failure = failed_trial_message(doc["stages"]["diagnose"]["selection"][-1])
    assert s["failures"] == [failure] and idx["datasets"][0]["failures"] == [failure]
    for text in (page, pdf, idx_page):
        assert "Maximum_Iterations_Exceeded" in text and "1 failed fit" in text
    assert "None." not in page.split("Warnings")[-1][:20]
    assert "fit failed (Maximum_Iterations_Exceeded)" in page and "fit failed" in pdf  # a table cell, not shrink 0
    # the bounded parameter is a bound, never an error bar
    bound = param_text("tau", doc["stages"]["identify"]["fit"]["params"]["tau"])
    assert bound == "tau = 0 ms (at its lower bound; no error bar)"
    assert [p["text"] for p in s["plant"]["params"] if p["name"] == "tau"] == [bound]
    for text in (page, pdf, idx_page):
        assert bound in text and "0 ± 1.149e-06" not in text
    # best and the chain follow the ranking; the chain's shrink everywhere
    d = doc["stages"]["diagnose"]
    assert s["gap"]["best"] == d["ranking"][0]["effect"] == d["chain"]["effects"][0]
    shrink = d["chain"]["shrink"]
    assert s["gap"]["shrink"]["value"] == shrink and idx["datasets"][0]["shrink"]["value"] == shrink
    assert idx["datasets"][0]["shrink"]["value"] != d["ranking"][0]["shrink"] or len(d["chain"]["effects"]) == 1
    for text in (page, pdf):
        assert f"shrink {percent(shrink)}" in text and s["gap"]["text"] in text
    assert percent(shrink) in idx_page
    # the same verdict and next step in HTML, PDF and the text output
    for line in s["verdict"]:
        assert _flat(line) in page and _flat(line) in pdf
    cmd = s["next"][0]["command"]
    assert cmd and cmd in page and cmd in pdf
    assert idx["datasets"][0]["next"] == s["next"]


def test_summary_first_with_verdict_and_next_step(serial):
    """Issue 15, item 1: the summary block comes first in report.json, the HTML and the PDF."""
    out, _ = serial
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    keys = list(doc)
    assert keys.index("summary") < keys.index("stages")
    s = doc["summary"]
    assert s["plant"]["params"] and all(p["text"] for p in s["plant"]["params"])
    assert s["gap"]["chain"] == doc["stages"]["diagnose"]["chain"]["effects"]
    # this generator holds the radii fixed while the reader integrates them (1.2 mm per run), so the
    # replayed speed residual follows the injection and the diagnosis calls the gap unexplained: the
    # first step is then to look at the gap, and the tuning command waits for an explained gap
    # (issue 25: tuning comes second, with a warning, each command with its -o in the report's folder)
    rdir = str(out / "drive-a")
    if s["gap"].get("explained") is False:
        assert s["next"][0]["command"].startswith("tapeid diagnose ") and "drive-a" in s["next"][0]["command"]
        assert s["next"][0]["command"].endswith(f"-o {rdir}/diagnosis")
        assert not any((n["command"] or "").startswith("tapeid tune") for n in s["next"][:1])
        assert all("WARNING" in n["text"] for n in s["next"] if (n["command"] or "").startswith("tapeid tune"))
    else:
        assert s["next"][0]["command"] == (f"tapeid tune design/tune.toml --plant {rdir}/fit.json "
                                           f"-o {rdir}/tuned.toml")
    assert (out / "drive-a" / "fit.json").is_file()  # the file a tuning step would name exists
    # the text output of `tapeid report`: the same verdict, first
    lines = report_cmd.summaries(out, json.loads((out / "index.json").read_text()))
    k = lines.index(f"Summary of drive-a: {headline(s)}")
    assert lines[k + 1:k + 1 + len(s["verdict"])] == [f"- {v}" for v in s["verdict"]]
    page = (out / "drive-a" / "report.html").read_text()
    body = page[page.index("<body"):]
    assert body.index('id="summary"') < body.index("<table") and body.index('id="summary"') < body.index("<h2>Data")


def test_where_rows_merge_duplicates_split_band_and_window_and_wrap_phase():
    """Issue 15: four identical `time 0-250 tension` rows, one band/window column, 367.9 deg phases."""
    t = {"channel": "time", "band_hz": [0.0, 250.0], "quantity": "tension", "size": 0.17, "unit": "N",
         "window_s": [0.0, 1.0], "run": "run-00.csv"}
    rows = where_rows([t, {**t, "run": "run-01.csv", "size": 0.2}, {**t, "run": "run-02.csv"},
                       {**t, "run": "run-03.csv"},
                       {"channel": "u1->T", "band_hz": [2.0, 99.6], "quantity": "phase", "size": 367.9, "unit": "deg",
                        "hint": "a phase slope: a delay"}])
    assert len(rows) == 2
    assert rows[0]["count"] == 4 and rows[0]["band_hz"] is None and rows[0]["window_text"] == "0–1"
    assert rows[0]["size"]["value"] == 0.2 and rows[0]["band_text"] == "—"
    assert rows[1]["size"]["value"] == pytest.approx(7.9) and rows[1]["size_unwrapped"]["value"] == 367.9
    assert rows[1]["band_text"] == "2–99.6" and rows[1]["hint"] == "a phase slope: a delay"


def test_chain_table_shows_final_parameters_and_a_nominal_row(serial):
    """Issue 15: the chain table's rows show the jointly refitted parameters, not only those when added."""
    out, _ = serial
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    page = (out / "drive-a" / "report.html").read_text()
    table = page[page.index("The chain of effects"):]
    table = table[:table.index("</table>")]
    assert "parameters in the final joint fit" in table and "<td>nominal</td>" in table and "whole chain" in table
    final = doc["stages"]["diagnose"]["chain"]["params"]
    for effect, ps in final.items():
        units = {q.name: q.unit for q in EFFECTS[effect]().parameters}
        for k, v in ps.items():
            assert html.escape(f"{k} = {show(v, units.get(k, ''))}") in table


def test_summary_of_an_unexplained_gap_names_where_and_a_check():
    doc = {"dataset": "x", "status": "ok", "folder": "datasets/x", "settings": {}, "warnings": [],
           "stages": {"diagnose": {"best": "unexplained", "explained": False, "adequate": True,
                                   "chain": {"effects": [], "misfit_before": 9.0, "misfit_after": 9.0, "shrink": 0.0},
                                   "ranking": [], "where": [{"channel": "u1->T", "band_hz": [70.0, 90.0],
                                                             "quantity": "magnitude", "size": 6.0, "unit": "dB"},
                                                            {"channel": "u2->T", "band_hz": [70.0, 90.0],
                                                             "quantity": "magnitude", "size": 5.0, "unit": "dB"}]}}}
    s = build_summary(doc)
    assert s["gap"]["explained"] is False and "unexplained" in s["gap"]["text"] and "T channels only" in s["gap"]["text"]
    assert "check the tension sensor" in s["next"][0]["text"]
    doc["stages"]["diagnose"]["where"][0]["hint"] = "a peak near 80 Hz on the T channels only: the tension path"
    assert "a peak near 80 Hz" in build_summary(doc)["next"][0]["text"]


def test_index_fits_paths_relative_plurals_sortable(tmp_path):
    """Issue 15, item 5: relative paths, no numpy reprs, "1 dataset", sortable status and misfit."""
    folder = tmp_path / "data" / "broken"
    e = index.failure_entry("broken", str(folder), f"validate: {folder}/run-00.csv: value np.float64(nan) in column T")
    doc = index.build([e], tmp_path / "out")
    err = doc["datasets"][0]["error"]
    assert str(tmp_path) not in err and "../data/broken/run-00.csv" in err and "np.float64" not in err
    assert "value nan in column T" in err and doc["datasets"][0]["folder"] == "../data/broken"
    page = render_index(doc)
    assert "1 dataset:" in page and "1 datasets" not in page
    heads = re.findall(r"<th( data-sort)?>(.+?)</th>", page)
    sortable = {h.replace("<br>", " ") for flag, h in heads if flag}
    assert {"status", "misfit nominal", "misfit final", "chain shrink"} <= sortable
    assert 'class="err"' in page and "overflow-wrap:anywhere" in page


def test_figures_have_captions_that_say_how_to_read_them(serial):
    """Issue 15, item 3: every figure has a caption of what it shows and how to read it."""
    out, _ = serial
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    assert {f["name"] for f in doc["figures"]} >= {"bode", "coherence", "residuals", "diagnosis-channels",
                                                   "diagnosis-shrink", "diagnosis-spectrum"}
    for f in doc["figures"]:
        how = (":", ";", "mean", "below", "above", "against")
        assert len(f["caption"]) > 80 and any(h in f["caption"] for h in how), f


class _FakeFRF:
    """Just enough of a FrequencyResponse for `tapeid.plotting.bode`: one clean channel whose
    points above 100 Hz are noise (coherence 0.1) at -100 dB and -600 deg."""

    channels = ("u1->T",)
    outputs, inputs = ("T",), ("u1",)
    output_units, input_units = ("N",), ("V",)

    def __init__(self):
        self.freqs_hz = np.geomspace(1, 200, 200)
        self.coherence = np.where(self.freqs_hz > 100, 0.1, 0.95)[:, None]

    def magnitude_db(self, ch):
        return np.where(self.freqs_hz > 100, -100.0, -20.0 - 5 * np.log10(self.freqs_hz))

    def phase_deg(self, ch):
        return np.where(self.freqs_hz > 100, -600.0, -self.freqs_hz)

    def bounds95(self, ch):
        m = self.magnitude_db(ch)
        return m - 1, m + 1, np.full(m.shape, 2.0)


def test_bode_titles_every_panel_and_limits_follow_the_coherent_band():
    from tapeid import plotting

    fig = plotting.bode(_FakeFRF())
    mag, ph = fig.axes[:2]
    assert mag.get_title() == "u1->T: magnitude" and ph.get_title() == "u1->T: phase"
    assert mag.get_ylim()[0] > -60 and ph.get_ylim()[0] > -200  # the incoherent -100 dB, -600 deg do not set them
    leg = mag.get_legend()
    assert leg is not None and leg.get_texts()[0].get_fontsize() >= 9


def test_progress_a_line_per_stage_with_elapsed_and_eta_quiet_with_q():
    buf = io.StringIO()
    p = Progress(2, stream=buf, verbosity=1, tty=False)
    for k, st in enumerate(("validate", "identify", "diagnose")):
        p.stage("a", st, k, 3)
    p.done("a", "ok", seconds=10.0)
    p.stage("b", "validate", 0, 3)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("[1/2] a: validate (1/3), ") and "elapsed" in lines[0]
    assert "estimating the rest" in lines[1]  # within the first second nothing is estimated
    assert lines[3].startswith("[1/2] a: ok")
    assert lines[4].startswith("[2/2] b: validate (1/3)") and "about 10 s left" in lines[4]
    assert "\x1b[" not in buf.getvalue()
    buf = io.StringIO()
    p = Progress(1, stream=buf, verbosity=0, tty=False)
    p.stage("a", "identify", 1, 3)
    p.done("a", "ok", seconds=1.0)
    assert buf.getvalue() == ""
    buf = io.StringIO()
    p = Progress(2, stream=buf, verbosity=1, tty=True)
    p.stage("a", "identify", 1, 3)
    assert "elapsed" in buf.getvalue() and "identify (2/3)" in buf.getvalue()


def test_pdf_pages_are_typeset_not_blank_and_carry_the_tables(serial, tmp_path):
    """Issue 15, item 4: each page rendered (pdftoppm); none more than 80 % blank; the summary and
    the chain table in the text layer; page numbers."""
    import subprocess

    from tapeid.report._pdf import PAGE_H, layout

    out, _ = serial
    doc = json.loads((out / "drive-a" / "report.json").read_text())
    pngs = {f["name"]: (out / "drive-a" / f["file"]).read_bytes() for f in doc["figures"]}
    pdf = tmp_path / "report.pdf"
    pdf.write_bytes(_render_pdf(doc, pngs))
    assert pdf.read_bytes() == (out / "drive-a" / "report.pdf").read_bytes()  # what the batch wrote
    exe = shutil.which("pdftoppm")
    if exe is None and in_ci():  # .ci/run installs poppler: there the pages are drawn, not only laid out
        pytest.fail(absent_tool("pdftoppm", "Debian's poppler-utils")[1])
    if exe is not None:  # each page as poppler draws it: the share of 50 horizontal bands with no ink
        from PIL import Image

        subprocess.run([exe, "-r", "30", "-png", str(pdf), str(tmp_path / "page")], check=True)
        pages = sorted(tmp_path.glob("page-*.png"))
        for png in pages:
            im = np.asarray(Image.open(png).convert("L"), dtype=float)
            blank = np.mean([b.min() > 245 for b in np.array_split(im, 50, axis=0)])
            assert blank <= 0.8, f"{png.name}: {blank:.0%} blank"
    else:  # the same measure on the typesetter's own placements
        pages = layout(doc, pngs).pages
        for k, ops in enumerate(pages):
            ink = np.zeros(50, bool)
            for o in ops:
                top = o[2] if o[0] in ("text", "image", "rect") else o[3]
                bottom = top + (o[4] if o[0] == "image" else 0.15)
                ink[int(top / PAGE_H * 50):int(np.ceil(bottom / PAGE_H * 50))] = True
            assert 1 - ink.mean() <= 0.8, f"page {k + 1}: {1 - ink.mean():.0%} blank"
    assert len(pages) >= 3
    text = _flat(_pdf_text(pdf.read_bytes(), tmp_path))
    assert text.index("Summary") < text.index("Data")
    assert _flat(doc["summary"]["gap"]["text"]) in text
    assert "The chain of effects" in text and "whole chain" in text and "parameters when" in text
    assert "Where the nominal model misses" in text or not doc["stages"]["diagnose"]["where"]
    assert "Warnings" in text and f"page 1 of {len(pages)}" in text


def _fake_diagnosis(with_frf: bool = True):
    """Enough of a `tapeid.diagnose.Diagnosis` for its figures: a 2x2 FRF from the nominal model
    whose points above 100 Hz are noise (coherence 0.1, -100 dB), and a ranking whose second
    effect shrinks more than the first (ranked by score)."""
    from types import SimpleNamespace

    from tapeid.diagnose import ModelSpec
    from tapeid.diagnose._compare import response

    plant = PlantParameters()
    f = np.geomspace(1.0, 150.0, 120)
    G = response(ModelSpec(plant), OP, f, 1 / FS)
    noisy = f > 100
    G = np.where(noisy[:, None, None], 1e-5 * np.exp(1j * 3 * f)[:, None, None], G)
    frf = SimpleNamespace(freqs_hz=f, response=G, coherence=np.where(noisy, 0.1, 0.95)[:, None].repeat(2, 1),
                          inputs=("u1", "u2"), outputs=("V", "T"))
    ranking = (SimpleNamespace(effect="air_entrainment", shrink=0.572, significant=True),
               SimpleNamespace(effect="sensor_lag", shrink=0.5935, significant=True),
               SimpleNamespace(effect="torque_mismatch", shrink=0.1, significant=False))
    result = SimpleNamespace(ranking=ranking, baseline_assessment=SimpleNamespace(misfit=100.0),
                             final_assessment=SimpleNamespace(misfit=0.8))
    ev = SimpleNamespace(frf=frf if with_frf else None, plant=plant, operating_point=OP, fs=FS, lines=())
    return SimpleNamespace(evidence=ev, result=result, gaps=(), chain=("air_entrainment", "sensor_lag"),
                           best="air_entrainment", dataset="fake")


def test_diagnosis_channels_titles_every_panel_limits_from_the_coherent_band():
    """Issue 15: "which is u1->V?", -100 dB limits set by noisy lines above 100 Hz, a tiny legend."""
    from tapeid.diagnose import _plots as plots

    d = _fake_diagnosis()
    d.result = None  # the nominal model only: no fit needed for the figure
    fig = plots.plot_channels(d)
    titles = [ax.get_title() for ax in fig.axes]
    for ch in ("u1->V", "u2->V", "u1->T", "u2->T"):
        assert f"{ch}: magnitude" in titles and f"{ch}: phase" in titles
    for ax in fig.axes[:4]:
        assert ax.get_ylim()[0] > -95, (ax.get_title(), ax.get_ylim())  # the -100 dB noise does not set it
    assert fig.legends and min(t.get_fontsize() for t in fig.legends[0].get_texts()) >= 10
    assert_labels_fit(fig)  # placed by fixed margins: every label inside the figure, none overlapping


def test_diagnosis_channels_legend_of_a_long_chain_wraps_inside_the_figure():
    """A chain of four effects is one long legend label: the legend below the panels was one row
    wider than the figure (paper-fig4's "... + sensor_lag + amplifier_lag" cut off at the right);
    now it takes the columns that fit and the rows it needs, below the axes' labels."""
    from types import SimpleNamespace

    from tapeid.diagnose import ModelSpec
    from tapeid.diagnose import _plots as plots

    d = _fake_diagnosis()
    spec = ModelSpec(PlantParameters())
    chain = ("air_entrainment", "transport_delay", "sensor_lag", "amplifier_lag")
    d.chain = chain
    d.result = SimpleNamespace(baseline=spec, chain=tuple(SimpleNamespace(effect=e, spec=spec) for e in chain),
                               final=spec)
    fig = plots.plot_channels(d)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[-1] == "nominal + " + " + ".join(chain) and len(labels) == 5
    assert fig.legends[0]._ncols < 5  # not one row
    assert_labels_fit(fig)  # the legend inside the figure, clear of the frequency axes' labels


def test_shrink_chart_follows_the_ranking_and_says_so():
    """Issue 15: "best = air_entrainment" over a chart whose tallest bar is sensor_lag."""
    from tapeid.diagnose import _plots as plots

    fig = plots.plot_shrink(_fake_diagnosis())
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["1. air_entrainment", "2. sensor_lag", "3. torque_mismatch"]
    assert "ranked by score" in ax.get_title() and "best = air_entrainment" in ax.get_title()
    bars = ax.patches
    assert bars[0].get_facecolor() != bars[1].get_facecolor()  # the best (first ranked) is highlighted
    assert any("whole chain" in t.get_text() and "0.992" in t.get_text() for t in ax.get_legend().get_texts())


def test_shrink_chart_of_an_effect_that_made_the_fit_worse_draws_with_no_warning():
    """A nominal 40-run lab dataset (noise_injection seed 500) ranked sensor_lag alone at a shrink of
    -1.80: its value, written at the bar's end far below the axes, made constrained layout collapse
    them ("axes sizes collapsed to zero", the layout not applied). Now drawn with no warning: the
    negative bars below a zero line, cut at the floor, every value written inside the axes."""
    import warnings
    from types import SimpleNamespace

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from tapeid.artefacts import REPORT_FIGURE_DPI, figure_png
    from tapeid.diagnose import _plots as plots

    d = _fake_diagnosis()
    d.result.ranking = (SimpleNamespace(effect="torque_mismatch", shrink=-0.00467, significant=False),
                        SimpleNamespace(effect="measurement_delay", shrink=1.05e-05, significant=False),
                        SimpleNamespace(effect="sensor_lag", shrink=-1.805, significant=False),
                        SimpleNamespace(effect="amplifier_lag", shrink=-0.0361, significant=False))
    d.best, d.chain = "none", ()
    fig = plots.plot_shrink(d)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        png = figure_png(fig, REPORT_FIGURE_DPI)
    assert png.startswith(b"\x89PNG")
    ax = fig.axes[0]
    assert ax.get_ylim() == pytest.approx((-0.55, 1.12))
    renderer = FigureCanvasAgg(fig).get_renderer()
    box = ax.get_window_extent(renderer)
    assert box.height > 0.5 * fig.bbox.height  # the axes kept their height
    values = [t for t in ax.texts]
    assert [t.get_text() for t in values] == ["-0.00467", "1.05e-05", "-1.8", "-0.0361"]
    for t in values:
        b = t.get_window_extent(renderer)
        assert box.y0 <= b.y0 and b.y1 <= box.y1, (t.get_text(), b, box)
    assert_labels_fit(fig)


def test_a_batch_of_more_failures_than_an_exit_status_holds_exits_125_not_their_count_mod_256(tmp_path, monkeypatch):
    """The exit status counts the failed datasets up to 125: a status is one byte, so 256 failures
    would exit 0 ("all well"), and 130 is a shell's Ctrl-C. Three real failures, then the batch's
    count made 256 (a batch of 256 failed datasets takes minutes: each one's report is typeset too)."""
    import dataclasses

    import tapeid.report
    from tapeid.cli import main
    from tapeid.commands._common import exit_count

    folders = []
    for i in range(3):
        f = tmp_path / "in" / f"notes-{i}"
        f.mkdir(parents=True)
        (f / "readme.txt").write_text("not a dataset\n")
        folders.append(str(f))
    assert main(["report", *folders, "-o", str(tmp_path / "out"), "-q"]) == 3
    batch = tapeid.report.run_batch
    monkeypatch.setattr(tapeid.report, "run_batch", lambda *a, **k: dataclasses.replace(batch(*a, **k), failures=256))
    assert main(["report", *folders, "-o", str(tmp_path / "out2"), "-q"]) == 125
    assert [exit_count(n) for n in (0, 3, 125, 126, 256)] == [0, 3, 125, 125, 125]
