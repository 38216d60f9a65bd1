"""`tapeid export`: the discrete controller as it runs (issue 17, item 4), and as C a drive runs (issue 26, item 3)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER_DESIGN, PAPER_FIG4, PAPER_STARTUP, tool

from tapeid.cli import main
from tapeid.control import (
    CONTROLLER_SCHEMA,
    ENCODER_COUNTS,
    ControllerRuntime,
    ReferenceController,
    c_header,
    export_design,
    json_text,
    load_design,
    settle_samples,
)
from tapeid.data import load_dataset
from tapeid.errors import ParameterError
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, encoder_counts, startup

figures = tool("readme_figures")  # README.md quotes the C step's differences (test_c_step_matches_runtime)


@pytest.fixture(scope="module")
def recorded():
    """A start-up run of the lab (schedule switching, radius estimation, friction bias all active)."""
    design = load_design(PAPER_DESIGN)
    lab = Lab.create(design, PAPER_FIG4_EFFECTS)
    r = startup(lab, radii=[(0.013, 0.019)], duration_s=0.6, seed=3).runs[0]
    x0, u0 = lab.trimmed_state(0.013, 0.019, 0.0, design.reference.tension_n)
    xc0 = lab.closed_loop.runtime.initial_state(u0, 0.013, 0.019, 0.0, 0.0, v_ref=0.0, settled=True)
    meas = np.column_stack([encoder_counts(r["theta1"]), encoder_counts(r["theta2"]), r["T"], r["r1_true"],
                            r["r2_true"]])
    ref = np.column_stack([r["v_ref"], r["T_ref"]])
    d = np.column_stack([r["d1"], r["d2"]])
    return design, lab, r, xc0, meas, ref, d


def test_reference_reproduces_runtime(recorded):
    design, lab, r, xc0, meas, ref, d = recorded
    doc = json.loads(json_text(export_design(design)))  # through the file format
    u_ref = ReferenceController(doc, 0.013, 0.019).run(xc0, meas, ref, d)
    rt = lab.closed_loop.runtime
    q = rt.parameters(0.013, 0.019)
    xc, u_rt = xc0, []
    for k in range(len(meas)):
        xc, uk, _ = rt.step(xc, meas[k], ref[k], d[k], q)
        u_rt.append(np.asarray(uk).ravel())
    u_rt = np.array(u_rt)
    assert np.ptp(r["g_v"]) > 0.5  # the schedule switched during the record
    assert np.max(np.abs(u_ref - u_rt)) < 1e-9
    assert np.max(np.abs(u_ref - np.column_stack([r["u1"], r["u2"]]))) < 1e-9  # the lab's logged command


def test_document_contents():
    design = load_design(PAPER_DESIGN)
    doc = export_design(design)
    assert doc["format"] == CONTROLLER_SCHEMA and doc["sample_rate_hz"] == 500.0
    assert [len(v["sections"]) for v in doc["loops"].values()] == [3, 1]
    for loop in doc["loops"].values():
        for s in loop["sections"]:
            assert len(s["sos"]) == 6 and s["sos"][3] == 1.0
    tab = doc["decoupling"]["radius_table"]
    assert tab["r_m"][0] == pytest.approx(9.75e-3) and tab["r_m"][-1] == pytest.approx(21.2e-3)
    assert np.all(np.diff(tab["J_kg_m2"]) > 0)
    pk = doc["decoupling"]["pack_table"]
    r1, r2 = np.array(pk["r1_m"]), np.array(pk["r2_m"])
    assert np.allclose(r1 ** 2 + r2 ** 2, 0.013 ** 2 + 0.019 ** 2)
    ctl = ReferenceController(doc, 0.013, 0.019)
    assert np.allclose(pk["a"], r2 * np.array([ctl.inertia(x) for x in r1]) / (r1 * np.array([ctl.inertia(x) for x in r2])))
    with pytest.raises(ParameterError, match="format"):
        ReferenceController({"format": "other"}, 0.013, 0.019)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_header_compiles(tmp_path):
    design = load_design(PAPER_DESIGN)
    (tmp_path / "controller.h").write_text(c_header(export_design(design)))
    (tmp_path / "use.c").write_text('#include "controller.h"\n'
                                    "float first(void) { return TAPEID_TENSION_SOS[0][0] * TAPEID_SAMPLE_RATE_HZ"
                                    " + TAPEID_VELOCITY_GAIN + TAPEID_RADIUS_TABLE_J[TAPEID_RADIUS_TABLE_N - 1]; }\n")
    out = subprocess.run(["cc", "-std=c89", "-Wall", "-Werror", "-Wno-unused-const-variable", "-c", "use.c",
                          "-o", "use.o"], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "TAPEID_VERSION" in (tmp_path / "controller.h").read_text()


def test_export_command(tmp_path, capsys, recorded):
    import importlib.util

    out = tmp_path / "ctl"
    assert main(["export", "--design", str(PAPER_DESIGN), "-o", str(out)]) == 0
    doc = json.loads((out / "controller.json").read_text())
    assert doc["format"] == CONTROLLER_SCHEMA
    # the standalone reference.py (numpy only) reproduces the lab's logged command from the files alone
    spec = importlib.util.spec_from_file_location("exported_reference", out / "reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    design, lab, r, xc0, meas, ref, d = recorded
    u = mod.ReferenceController(doc, 0.013, 0.019).run(xc0, meas, ref, d)
    assert np.max(np.abs(u - np.column_stack([r["u1"], r["u2"]]))) < 1e-9
    assert (out / "controller.h").read_text().startswith("/*")
    assert "def step" in (out / "reference.py").read_text()
    assert main(["export", "--design", str(PAPER_DESIGN), "-o", str(out)]) == 2  # tapeid's output: --overwrite
    assert "--overwrite" in capsys.readouterr().err
    assert main(["export", "--design", str(PAPER_DESIGN), "-o", str(out), "--overwrite"]) == 0


# --------------------------------------------------------------------------- the C step (issue 26, item 3)
#: The largest difference allowed between the C step's command and the Python runtime's [V].
C_TOLERANCE_V = 1e-4
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")


def logged_inputs(dataset: Path, run: int) -> dict:
    """A logged run's measured inputs as the controller reads them, and the start of the run.

    The encoder counts are rebuilt from the logged speeds (a count difference per sample,
    section II-A); the references are the run's columns or the dataset's operating point; the
    controller starts at the first logged command, radii and speeds, settled, with the loop gains
    the run was taken with (``truth.gain_scale``: Appendix B lowers them for noise injection).
    """
    ds = load_dataset(dataset)
    sig = ds.runs[run].signals
    n, dt = len(sig["T"]), 1.0 / ds.sample_rate_hz
    per_count = 2 * math.pi / (ENCODER_COUNTS * dt)  # [rad/s] per count and sample
    omega = np.column_stack([sig["omega1"], sig["omega2"]])
    steps = np.rint(omega / per_count)
    assert np.max(np.abs(steps * per_count - omega)) < 1e-5  # the logged speeds are whole counts
    counts = np.cumsum(steps, axis=0)  # the count before the first sample is 0
    op = ds.operating_point
    v_ref = np.asarray(sig["v_ref"]) if "v_ref" in sig else np.full(n, op["speed"])
    T_ref = np.asarray(sig["T_ref"]) if "T_ref" in sig else np.full(n, op["tension"])
    d = np.column_stack([sig["d1"], sig["d2"]]) if "d1" in sig else np.zeros((n, 2))
    meas = np.column_stack([counts, sig["T"], sig["r1"], sig["r2"]])
    start = {"r0": (float(sig["r1"][0]), float(sig["r2"][0])), "u0": (float(sig["u1"][0]), float(sig["u2"][0])),
             "omega0": (float(omega[0, 0]), float(omega[0, 1])), "v_ref": float(v_ref[0]),
             "gain_scale": tuple(float(g) for g in ds.truth.get("gain_scale", (1.0, 1.0)))}
    return {"meas": meas, "ref": np.column_stack([v_ref, T_ref]), "d": d, "start": start}


def runtime_commands(design, log: dict) -> tuple[np.ndarray, np.ndarray]:
    """The Python runtime's (`ControllerRuntime`, ARC and monitor off) commands [V] and signals on ``log``."""
    rt = ControllerRuntime(design)
    st = log["start"]
    xc = rt.initial_state(np.asarray(st["u0"]), *st["r0"], *st["omega0"], v_ref=st["v_ref"], settled=True,
                          gain_scale=st["gain_scale"])
    xc[rt.state_names.index("count1_prev")] = xc[rt.state_names.index("count2_prev")] = 0.0
    q = rt.parameters(*st["r0"], gain_scale=st["gain_scale"])
    u, signals = [], []
    for k in range(len(log["meas"])):
        xc, uk, sk = rt.step(xc, log["meas"][k], log["ref"][k], log["d"][k], q)
        u.append(np.asarray(uk).ravel())
        signals.append(np.asarray(sk).ravel())
    return np.array(u), np.array(signals)


def build_replay(folder: Path) -> Path:
    """``tapeid export``'s controller.c and replay.c compiled with the system's cc (warnings are errors)."""
    exe = folder / "replay"
    out = subprocess.run(["cc", *C_FLAGS, "controller.c", "replay.c", "-lm", "-o", str(exe)], cwd=folder,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return exe


def c_commands(exe: Path, log: dict) -> np.ndarray:
    """The C step's commands [V] on ``log``, through replay.c (text in, text out)."""
    st = log["start"]
    head = [*st["r0"], *st["gain_scale"], *st["u0"], *st["omega0"]]
    lines = [" ".join(f"{x:.17g}" for x in head) + f" 0 0 {st['v_ref']:.17g} 1"]
    for m, r, d in zip(log["meas"], log["ref"], log["d"]):
        lines.append(f"{int(m[0])} {int(m[1])} " + " ".join(f"{x:.17g}" for x in (*m[2:], *r, *d)))
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    return np.loadtxt(out.stdout.splitlines(), ndmin=2)


#: The logged runs the C is compared on: the three start-ups of Table I and two noise-injection runs of Fig. 4.
C_RUNS = ((PAPER_STARTUP, 0), (PAPER_STARTUP, 1), (PAPER_STARTUP, 2), (PAPER_FIG4, 0), (PAPER_FIG4, 1))


def c_against_runtime(folder: Path) -> list[dict]:
    """Per logged run of `C_RUNS`: the C step's and the runtime's commands and signals (``folder``: the export)."""
    design = load_design(PAPER_DESIGN)
    exe = build_replay(folder)
    rows = []
    for dataset, run in C_RUNS:
        log = logged_inputs(dataset, run)
        u_py, signals = runtime_commands(design, log)
        u_c = c_commands(exe, log)
        rows.append({"run": f"{dataset.name} run {run}", "u_c": u_c, "u_py": u_py, "signals": signals,
                     "largest_v": float(np.max(np.abs(u_c - u_py)))})
    return rows


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "ctl"
    assert main(["export", "--design", str(PAPER_DESIGN), "-o", str(out)]) == 0
    return out


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_step_matches_runtime(exported):
    from tapeid.control import SIGNAL_NAMES

    rows = c_against_runtime(exported)
    for row in rows:
        print(f"{row['run']}: {len(row['u_c'])} samples, largest |u_C - u_runtime| = {row['largest_v']:.3g} V")
        assert row["u_c"].shape == row["u_py"].shape
        assert row["largest_v"] <= C_TOLERANCE_V, row["run"]
        assert np.max(np.abs(row["u_py"])) > 0.5  # real commands, not a quiet loop
    sig = {name: np.concatenate([r["signals"][:, i] for r in rows[:3]]) for i, name in enumerate(SIGNAL_NAMES)}
    # the start-ups pass every branch: the schedule switches, the radius estimate moves (eq. (34)),
    # the friction bias takes both its static and Coulomb values (eq. (30))
    assert np.ptp(sig["g_v"]) > 0.9 and np.ptp(sig["g_t"]) > 0.7
    assert np.ptp(sig["r1_hat"]) > 1e-5
    assert np.any(np.abs(sig["omega1"]) < 7.12) and np.any(np.abs(sig["omega1"]) > 7.12)
    noise = rows[3]
    assert np.std(noise["u_py"][:, 0]) > 0.05  # the injection drives the command
    # README.md quotes these differences (the export's paragraph and bench_export.py's row)
    emitted = {"largest_v": max(r["largest_v"] for r in rows), **{f"run_{i}_v": r["largest_v"] for i, r in enumerate(rows)}}
    stale = figures.stale("tests/test_export.py", emitted)
    assert not stale, "stale figures in README.md:\n" + "\n".join(stale)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_files_compile_strict_and_alone(exported):
    """controller.c builds on its own with -pedantic and needs only libm; the header stays C89."""
    out = subprocess.run(["cc", *C_FLAGS, "-pedantic", "-c", "controller.c", "-o", "controller.o"], cwd=exported,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    src = (exported / "controller.c").read_text()
    assert [line for line in src.splitlines() if line.startswith("#include")] == ["#include <math.h>",
                                                                                    '#include "controller.h"']
    assert "malloc" not in src and "double" not in src
    (exported / "use.c").write_text('#include "controller.h"\n'
                                    "int size(void) { return (int)sizeof(tapeid_state); }\n")
    out = subprocess.run(["cc", "-std=c89", "-pedantic", "-Wall", "-Werror", "-c", "use.c", "-o", "use.o"],
                         cwd=exported, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_settle_samples_count_the_runtime_timer():
    # the runtime adds T = 2 ms per sample to a double timer: 0.1 s is reached after 50 additions
    assert settle_samples(0.1, 0.002) == 50
    assert settle_samples(0.0, 0.002) == 0
    # ten additions of 0.1 give 0.9999999999999999 in double: the runtime's timer needs an eleventh
    assert settle_samples(1.0, 0.1) == 11
    assert settle_samples(0.3, 0.1) == 3  # 0.1 + 0.1 + 0.1 = 0.30000000000000004
