"""`tapeid export`: the discrete controller as it runs (issue 17, item 4)."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import PAPER_DESIGN

from tapeid.cli import main
from tapeid.control import CONTROLLER_SCHEMA, ReferenceController, c_header, export_design, json_text, load_design
from tapeid.errors import ParameterError
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, encoder_counts, startup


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
