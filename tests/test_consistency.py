"""identify, diagnose and report are views of one analysis: on every dataset of the consistency
set (tests/consistency_set.py: the shipped datasets, lab and generator2 datasets, one of each
defect) they agree on the runs used and excluded and why, the operating point, every parameter's
value (to the printed digit), adequacy and the exit status class.

Slow (each dataset is identified, diagnosed and reported: minutes in all); the datasets are built
once for the module, and the commands run in this process, as a user's would on the command line.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from pathlib import Path

import consistency_set
import pytest
from conftest import in_workers, one_analysis_per_dataset
from test_summary import check_summary

from tapeid.cli import main
from tapeid.units import quantity_parts

pytestmark = pytest.mark.slow


LABELS = (list(consistency_set.SHIPPED) + [c[0] for c in consistency_set.LAB]
          + [c[0] for c in consistency_set.GENERATOR2 + consistency_set.SENSOR_GAIN] + list(consistency_set.DEFECTS))


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


#: Datasets whose four command runs each compute their own analysis, as four processes would (the
#: others share one analysis per dataset, `conftest.one_analysis_per_dataset`: what the commands
#: render of it is this module's point, and these show that computing it again gives the same).
COMPUTED_BY_EACH_COMMAND = ("paper-fig4", "g2-sensor-gain", "slack-run")


#: The order the datasets go to the two workers: the costliest first (the three above, then the
#: shipped ones of 20 runs), so that neither worker is left with a long one at the end.
ORDER = sorted(LABELS, key=lambda label: (label not in COMPUTED_BY_EACH_COMMAND, label not in consistency_set.SHIPPED))


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """Every dataset built once, and its three outputs: ``{label: {"identify", "identify_text",
    "diagnose", "report", ...}}``; the time it took is printed (pytest -s). Each dataset is built and
    run through the commands in one of two worker processes (`conftest.in_workers`), all of it in
    that process, as a user's would be on the command line."""
    root = tmp_path_factory.mktemp("consistency")
    t0 = time.perf_counter()
    out = dict(zip(ORDER, in_workers(built_and_run, [(label, root) for label in ORDER])))
    print(f"\nconsistency set: {len(out)} datasets built, and identify, diagnose and report of all of them, "
          f"in {time.perf_counter() - t0:.1f} s")
    return out


def built_and_run(job: tuple[str, Path]) -> dict:
    """The dataset ``label`` built under ``root / "data"`` and its three outputs (`_outputs`), in
    one worker process; the analysis shared by the commands unless `COMPUTED_BY_EACH_COMMAND`."""
    label, root = job
    folder = consistency_set.build(label, root / "data")
    with contextlib.nullcontext() if label in COMPUTED_BY_EACH_COMMAND else one_analysis_per_dataset():
        return _outputs(label, folder, root)


def _outputs(label: str, folder, root) -> dict:
    """The three commands' outputs on one dataset, as the command line gives them."""
    rc_i, text_i, err_i = _run(["identify", str(folder), "--json", "-q"])
    rc_t, text_t, _ = _run(["identify", str(folder), "-q"]) if rc_i == 0 else (rc_i, "", "")
    rc_d, text_d, err_d = _run(["diagnose", str(folder), "--json", "-q"])
    rc_r, _, err_r = _run(["report", str(folder), "-o", str(root / "reports" / label), "-q", "--format", "json"])
    doc = json.loads((root / "reports" / label / label / "report.json").read_text())
    return {"identify": json.loads(text_i) if rc_i == 0 else None, "rc_identify": rc_i, "err_identify": err_i,
            "identify_text": text_t, "diagnose": json.loads(text_d) if rc_d in (0, 3) else None,
            "rc_diagnose": rc_d, "err_diagnose": err_d, "report": doc, "rc_report": rc_r}


def test_the_set_holds_at_least_twenty_datasets_with_every_defect():
    assert len(LABELS) >= 20
    assert set(consistency_set.DEFECTS) == {"one-motor-at-a-time", "no-d", "slack-run", "nan-run", "resonance"}


def _status_class(o: dict) -> tuple[str, str, str]:
    ident = "refused" if o["rc_identify"] == 2 else "answered" if o["rc_identify"] == 0 else f"rc {o['rc_identify']}"
    # a refusal for too few usable runs is the diagnosis's one problem (exit 3 with its report);
    # one it cannot even place (a file the loader refuses) is its error (exit 2)
    refusal = (o["diagnose"] or {}).get("assessment", {}).get("refusal")
    diag = "refused" if o["rc_diagnose"] == 2 or (o["rc_diagnose"] == 3 and refusal) else \
        "answered" if o["rc_diagnose"] in (0, 3) else f"rc {o['rc_diagnose']}"
    rep = "answered" if o["report"]["status"] == "ok" else "refused"
    return ident, diag, rep


@pytest.mark.parametrize("label", LABELS)
def test_the_commands_agree(outputs, label):
    o = outputs[label]
    ident, diag, rep = _status_class(o)
    assert ident == diag == rep, (label, ident, diag, rep, o["err_identify"], o["err_diagnose"], o["report"]["error"])
    if ident == "refused":
        # one refusal, the same words: the message of identify's error line is in the others
        why = o["err_identify"].split("error: ", 1)[1].strip()
        said = o["err_diagnose"] if o["rc_diagnose"] == 2 else " ".join(o["diagnose"]["problems"])
        assert why[:60] in said
        assert why[:60] in o["report"]["error"]
        return
    i, d, r = o["identify"], o["diagnose"], o["report"]
    # the runs used and excluded, and why
    runs_i = (i["assessment"]["used"], i["assessment"]["excluded"])
    runs_d = (d["assessment"]["used"], d["assessment"]["excluded"])
    runs_r = (r["stages"]["validate"]["assessment"]["used"], r["stages"]["validate"]["assessment"]["excluded"])
    assert runs_i == runs_d == runs_r
    # the operating point
    op_i = i["operating_point"]
    op_d = d["operating_point"]
    op_r = {k: v["value"] for k, v in r["stages"]["validate"]["operating_point"].items()}
    for k in ("r1", "r2", "speed", "tension"):
        assert op_i[k] == op_d[k] == op_r[k], (k, op_i[k], op_d[k], op_r[k])
    # every parameter's value, to the digit identify prints (6 significant), and adequacy
    fit_i = {n: p["value"] for n, p in i["params"].items()}
    fit_d = d["fit"]["params"]
    fit_r = {n: p["value"] for n, p in r["stages"]["identify"]["fit"]["params"].items()}
    assert list(fit_i) == list(fit_d) == list(fit_r)
    for n, v in fit_i.items():
        assert f"{v:.6g}" == f"{fit_d[n]:.6g}" == f"{fit_r[n]:.6g}", (n, v, fit_d[n], fit_r[n])
        # identify prints it in the unit an engineer reads, to the digits its error supports: the
        # JSON's value, so formatted (`tapeid.units.quantity_parts`), is the printed one
        p = i["params"][n]
        row = next(line.split() for line in o["identify_text"].splitlines() if line.split() and line.split()[0] == n)
        se = p["se"] if p["se"] is not None else math.inf
        shown, _, unit = quantity_parts(v, se, p["unit"], bool(p.get("at_bound")))
        assert (row[1], " ".join(row[-len(unit.split()):])) == (shown, unit), (n, v, row, shown, unit)
    assert i.get("adequate") == d["fit"]["adequate"] == r["stages"]["identify"]["fit"]["adequate"]
    # the diagnosis's chain shows the fit's value where it has the same quantity (one value each)
    values = r["stages"]["diagnose"].get("values", {})
    for effect, params in values.items():
        for k, link in params.items():
            if link["fit"] is not None and "air_entrainment" in d["chain"]["effects"]:
                assert f"{link['chain']:.6g}" == f"{link['fit']:.6g}", (effect, k, link)


@pytest.mark.parametrize("label", LABELS)
def test_the_summary_tells_the_truth_first_alike_in_every_output(outputs, label):
    """Issue 25, item 2, on the set: no inadequate or partly unidentifiable fit recommends tuning
    first; the report's five outputs list the same next steps (`test_summary.check_summary`, on
    the report.json computed above: no analysis more); identify and diagnose say the same verdict
    and, diagnose, the same steps."""
    o = outputs[label]
    r = o["report"]
    if r["status"] != "ok":
        return
    check_summary(r, None)
    s = r["summary"]
    if o["identify"] is not None:
        assert o["identify"]["summary"]["verdict"][0] == s["verdict"][0]
    d = (o["diagnose"] or {}).get("summary")
    if d is not None:
        assert d["verdict"][0] == s["verdict"][0]
        assert [(n["text"], n["kind"]) for n in d["next"]] == [(n["text"], n["kind"]) for n in s["next"]]


def test_the_defects_are_handled_run_by_run(outputs):
    """One motor at a time is as usable as both; without d the direct estimator answers; a slack run
    is left out (the dataset is not), and so is a run with a NaN sample, with a note in every output."""
    one = outputs["one-motor-at-a-time"]
    assert one["diagnose"]["best"] != "none" and one["diagnose"]["assessment"]["excluded"] == []
    assert one["identify"]["structure"] == ["transport_delay"]
    assert abs(one["identify"]["params"]["tau"]["value"] - 0.004) < 0.5e-3
    nod = outputs["no-d"]
    assert nod["identify"]["estimator"] == "direct"
    assert nod["report"]["status"] == "ok" and "direct_bias_bound" in nod["identify"]
    slack = outputs["slack-run"]
    assert [e["run"] for e in slack["diagnose"]["assessment"]["excluded"]] == ["run-03.csv"]
    assert "slack" in slack["diagnose"]["assessment"]["excluded"][0]["reason"]
    assert slack["diagnose"]["best"] == "unexplained"
    assert any("run-03.csv excluded" in n for n in slack["diagnose"]["notes"])
    assert any("run-03.csv excluded" in w["message"] for w in slack["report"]["warnings"])
    nan = outputs["nan-run"]
    assert _status_class(nan) == ("answered",) * 3
    for runs in (nan["identify"]["assessment"], nan["diagnose"]["assessment"],
                 nan["report"]["stages"]["validate"]["assessment"]):
        assert [e["run"] for e in runs["excluded"]] == ["run-02.csv"] and len(runs["used"]) == 7
        assert "non-finite samples in T" in runs["excluded"][0]["reason"]
    assert any("run-02.csv excluded: non-finite samples in T" in n for n in nan["diagnose"]["notes"])
    assert any("run-02.csv excluded: non-finite samples in T" in w["message"] for w in nan["report"]["warnings"])
    assert "run-02.csv excluded: non-finite samples in T" in nan["identify_text"]
    assert outputs["resonance"]["diagnose"]["best"] == "unexplained"
