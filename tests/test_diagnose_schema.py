"""The ``tapeid diagnose --json`` report against ``shared/spec/diagnosis.md`` (keys, types, names).

`check_report` is the schema; ``tests/test_diagnose.py`` applies it to the CLI's JSON on
nominal-noise and to the reports on paper-fig4 and the second generator's data (their diagnoses
are computed once there).
"""

from __future__ import annotations

import json
import math

import pytest

from tapeid.model import EFFECTS

REPORTED = {name: set(cls.reported) for name, cls in EFFECTS.items()}


def _walk_numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _walk_numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _walk_numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield x


def check_report(rep: dict) -> None:
    assert isinstance(rep["dataset"], str) and rep["dataset"]
    assert rep["best"] in ("none", "unexplained") or rep["best"] in EFFECTS
    assert isinstance(rep["explained"], bool)
    if rep["best"] == "none" and rep["adequate"]:
        assert rep["explained"] is True  # none: the nominal model agrees with the data, and only then
    if rep["best"] == "unexplained":
        assert rep["explained"] is False and rep["chain"]["effects"] == []
    assert isinstance(rep["where"], list)
    for w in rep["where"]:
        assert isinstance(w["channel"], str)
        assert w["channel"] in ("u1->V", "u2->V", "u1->T", "u2->T", "T", "time") or w["channel"].startswith("steady-input")
        lo, hi = w["band_hz"]
        assert 0.0 <= lo <= hi
        assert isinstance(w["quantity"], str) and isinstance(w["unit"], str)
        assert isinstance(w["size"], float)
        if w["quantity"] == "phase" and w["unit"] == "deg":
            # issue 25: one phase convention in every output, wrapped to (-180, 180] deg, the
            # accumulated phase beside it (the report's summary shows the same size)
            assert -180.0 < w["size"] <= 180.0
            assert "size_unwrapped" not in w or (isinstance(w["size_unwrapped"], float)
                                                 and w["size_unwrapped"] != w["size"])
        if w["channel"] == "time":
            a, b = w["window_s"]
            assert 0.0 <= a <= b
        if "hint" in w:
            assert isinstance(w["hint"], str) and w["hint"]
        if "model" in w:
            assert w["model"] in ("nominal", "final")
    assert isinstance(rep["ranking"], list)
    names = [e["effect"] for e in rep["ranking"]]
    assert len(set(names)) == len(names)
    assert set(names) | set(rep["untestable"]) == set(EFFECTS) or not rep["adequate"]
    # best first: the effects of the chain (significant), then the others, each group by its score
    keys = [(not e["significant"], -e["score"]) for e in rep["ranking"]]
    assert keys == sorted(keys)
    for e in rep["ranking"]:
        assert e["effect"] in EFFECTS
        assert set(e["params"]) == REPORTED[e["effect"]] or not e["params"]
        for k in ("misfit_before", "misfit_after", "shrink", "score"):
            assert isinstance(e[k], float)
        assert e["shrink"] == pytest.approx(1 - e["misfit_after"] / e["misfit_before"], abs=1e-12)
    if rep["best"] not in ("none", "unexplained"):
        assert rep["chain"]["effects"][0] == rep["best"]
        assert set(e["effect"] for e in rep["ranking"] if e["significant"]) <= set(rep["chain"]["effects"])
    if rep["adequate"]:
        for k in ("misfit_before", "misfit_after"):
            assert isinstance(rep["chain"][k], float)
        assert set(rep["chain"]["params"]) == set(rep["chain"]["effects"])
        assert isinstance(rep["verdict"]["explained"], bool) and rep["verdict"]["explained"] == rep["explained"]
    for key in ("chain", "misfit_measure", "testable", "untestable", "warnings", "adequate", "problems"):
        assert key in rep
    if "summary" in rep:  # the CLI's: the report's verdict and next steps (tapeid.report.analysis_summary)
        s = rep["summary"]
        assert s["verdict"][0].startswith(("Fit ", "No plant fitted")) and s["next"]
        assert all(set(n) == {"text", "command", "kind"} for n in s["next"])
    assert isinstance(rep["misfit_measure"], str) and "shrink" in rep["misfit_measure"]
    # extra key: the residual tests per model tested and channel
    for label, t in rep["residual_tests"].items():
        assert label in ("nominal", "final") and t["model"] == label
        for c in t["channels"]:
            assert c["channel"] in ("u1->V", "u2->V", "u1->T", "u2->T")
            for test in (c["whiteness"], c["independence"]):
                if test is None:
                    continue
                assert isinstance(test["statistic"], float) and isinstance(test["dof"], int) and test["dof"] > 0
                assert 0.0 <= test["p_value"] <= 1.0 and test["passed"] == (test["p_value"] >= test["alpha"])
            assert c["flagged"] == (not c["independence"]["passed"])
            assert c["channel"].endswith("->V") or c["whiteness"] is not None
    assert all(math.isfinite(v) for v in _walk_numbers(rep))
    assert "NaN" not in json.dumps(rep)


def test_inadequate_report_matches_the_spec(tmp_path, nominal_noise):
    import numpy as np

    from tapeid.data import load_dataset, write_dataset
    from tapeid.diagnose import diagnose

    ds = nominal_noise
    runs = [({"file": f"run-{k:02d}.csv", "kind": r.kind, "r1": r.r1, "r2": r.r2},
             {"t": np.asarray(r.t)[:100], **{c: np.asarray(v)[:100] for c, v in r.signals.items()}})
            for k, r in enumerate(ds.runs)]
    path = write_dataset(tmp_path / "short", "short", ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point)
    rep = diagnose(load_dataset(path)).to_json()
    check_report(rep)
    assert rep["adequate"] is False and rep["best"] == "none"
    assert any("too short" in p for p in rep["problems"])
