"""Issue 25, items 2 and 3: the summary tells the truth first, in engineering units, alike in every output.

The shipped datasets are analysed once each (the report's pipeline, module fixture); every
renderer (the terminal text, the HTML, the PDF's text, report.json and the index) is checked on
that one analysis, and ``tapeid identify``'s and ``tapeid diagnose``'s verdict and next steps
(`tapeid.report.analysis_summary`) on the pipeline's own objects. One dataset (paper-startup)
goes through the whole ``tapeid report`` command, on that same analysis. The consistency set's datasets are checked the
same way in tests/test_consistency.py on the outputs that module computes anyway
(`check_summary` is shared).
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
from collections.abc import Mapping, Sequence

import pytest
from conftest import DATASETS, one_analysis_per_dataset

from tapeid.cli import main
from tapeid.report import (
    Settings,
    analysis_summary,
    headline,
    next_text,
    render_index,
    render_report,
    run_pipeline,
    summary_text,
    with_summary,
)
from tapeid.report import _index as index
from tapeid.report._pdf import summary_lines
from tapeid.report._summary import _rel, param_text, show, where_rows
from tapeid.units import quantity

SHIPPED = ("nominal-noise", "paper-fig4", "paper-startup")


def _flat(text: str) -> str:
    return " ".join(text.split())


def _in_order(text: str, parts: Sequence[str], what: str) -> None:
    """Each of ``parts`` in ``text``, in that order."""
    at = 0
    for part in parts:
        k = text.find(_flat(part), at)
        assert k >= 0, f"{what}: {part!r} missing (or out of order)"
        at = k + len(_flat(part))


def _page_text(page: str) -> str:
    return _flat(html.unescape(re.sub(r"<[^>]+>", " ", page)))


def check_summary(doc: Mapping, report_dir: str | None = None) -> None:
    """The truth first (issue 25, item 2) in ``doc``'s summary, and the same next steps, in the same
    order, in the terminal text, the HTML, the PDF's text, report.json and the index."""
    s = doc["summary"]
    steps = s["next"]
    kind = (s.get("fit_verdict") or {}).get("kind")
    gap = s.get("gap") or {}
    weak = kind in ("inadequate", "unidentifiable") or (gap.get("available") and gap.get("explained") is False)
    if doc["status"] == "ok" and s["plant"]["available"]:
        # the verdict line comes before any number
        assert s["verdict"][0].startswith("Fit ") and not re.search(r"\d", s["verdict"][0].split(":")[0])
    if weak:
        # never tune first: the first step is the diagnosis or the experiment that fixes it
        assert steps[0]["kind"] in ("diagnosis", "experiment"), steps
        assert not (steps[0]["command"] or "").startswith("tapeid tune")
        for st in steps:
            if "tune" in (st["command"] or "") or st["kind"].startswith("tune"):
                assert st["kind"] == "tune-warned" and "WARNING" in st["text"], st
    # every suggested command names its -o inside the report's folder
    if report_dir is not None:
        for st in steps:
            cmd = st["command"] or ""
            if cmd.startswith("tapeid ") and not cmd.startswith("tapeid report"):
                outs = re.findall(r"-o (\S+)", cmd)
                assert outs and all(o.startswith(report_dir + "/") for o in outs), (cmd, report_dir)
    lines = next_text(steps)
    # the terminal
    _in_order(_flat(" ".join(summary_text(doc))), lines, "terminal")
    # report.json: the summary is the list (and the verdict carries no second, shorter list)
    assert not any(v.startswith("Next step") for v in s["verdict"])
    # the HTML
    page = _page_text(render_report(doc, {}))
    _in_order(page, [st["text"] + (f" {st['command']}" if st["command"] else "") for st in steps], "HTML")
    assert headline(s) in page
    # the PDF's text (its blocks, in the PDF's order)
    _in_order(_flat(" ".join(summary_lines(doc))), lines, "PDF")
    # the index: every step, the same order
    entry = index.entry(doc, doc["dataset"])
    assert entry["next"] == steps
    idx = index.build([entry])
    _in_order(_page_text(render_index(idx)), [st["text"] for st in steps], "index")


@pytest.fixture(scope="module")
def one_analysis():
    """While this module runs, each shipped dataset's identification and diagnosis are computed once
    (`conftest.one_analysis_per_dataset`): the pipeline of `analyses` and the whole ``tapeid report``
    command of `test_the_report_command_on_paper_startup` render the same analysis, whichever runs
    first (only these two compute; every other test here renders what they computed)."""
    with one_analysis_per_dataset() as cache:
        yield cache


@pytest.fixture(scope="module")
def analyses(tmp_path_factory, one_analysis):
    """Each shipped dataset through the report's pipeline once: ``{name: (doc, objects, report_dir)}``."""
    out = tmp_path_factory.mktemp("summary")
    res = {}
    for name in SHIPPED:
        r = run_pipeline(DATASETS / name, Settings(formats=("json",)))
        rdir = out / name
        res[name] = (with_summary(dict(r.document), rdir), r.objects, rdir)
    return res


@pytest.mark.parametrize("name", SHIPPED)
def test_the_truth_first_and_the_same_steps_in_every_output(analyses, name):
    doc, _, rdir = analyses[name]
    check_summary(doc, _rel(rdir))


@pytest.mark.parametrize("name", SHIPPED)
def test_identify_and_diagnose_say_the_reports_verdict_and_steps(analyses, name):
    """`tapeid identify` and `tapeid diagnose` render the same analysis: the same verdict line and,
    for diagnose, the report's next steps (their commands in the command's own -o folder)."""
    doc, objects, rdir = analyses[name]
    s = doc["summary"]
    ds, ident, diag = objects["dataset"], objects["identification"], objects.get("diagnosis")
    d = analysis_summary(ds, ident, diag, rdir, fit_written=True)
    assert d["verdict"] == s["verdict"][:len(d["verdict"])] and d["verdict"][0] == s["verdict"][0]
    assert [(n["text"], n["command"], n["kind"]) for n in d["next"]] == \
        [(n["text"], n["command"], n["kind"]) for n in s["next"]]
    i = analysis_summary(ds, ident, None, rdir, fit_written=True)
    assert i["verdict"][0] == s["verdict"][0] and i["fit_verdict"] == s["fit_verdict"]


def test_paper_startup_is_not_sent_to_tuning(analyses):
    """The issue's case: an adequate time-domain fit of start-ups, which do not excite the air film
    (its trial is rejected: its spring's error above 10 %, `film_weakness`) nor the spring at the
    operating speed: the plain spring they see (K 1800 +- 78 N/m, D 2.31 +- 0.14 N s/m: errors above
    half the 5 % an identifiable parameter promises, so not identifiable either), and "K_eff at 5.08
    m/s" not identifiable."""
    doc, _, rdir = analyses["paper-startup"]
    s = doc["summary"]
    assert s["fit_verdict"]["kind"] == "unidentifiable"
    # the spring at the operating speed (the start-ups' 5.08 m/s: issue 24), and K and D to 5 %
    assert s["fit_verdict"]["weak"] == ["K", "D", "K_eff at 5.08 m/s"]
    assert s["verdict"][0].startswith("Fit ADEQUATE, BUT NOT IDENTIFIABLE from these data: K, D, K_eff at 5.08 m/s")
    # the experiment that identifies it: set-point steps at that speed, written inside the report's folder
    assert s["next"][0]["kind"] == "experiment" and s["next"][0]["command"] == \
        f"tapeid excite --steps --design design/paper.toml --speed 5.08 --tension 0.28 -o {rdir}/steps"
    assert s["next"][1]["kind"] == "tune-warned" and s["next"][1]["command"] == \
        f"tapeid tune design/tune.toml --plant {rdir}/fit.json -o {rdir}/tuned.toml"
    assert headline(s) == "report complete; fit adequate, parameters NOT IDENTIFIABLE"


def test_the_report_command_on_paper_startup(tmp_path, one_analysis):
    """The whole `tapeid report`: its terminal text, report.json, the HTML, the PDF and the index agree
    (on the analysis `analyses` computed for paper-startup: what is checked is what the command
    renders and writes)."""
    out = tmp_path / "reports"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        assert main(["report", str(DATASETS / "paper-startup"), "-o", str(out)]) == 0
    doc = json.loads((out / "paper-startup" / "report.json").read_text())
    s = doc["summary"]
    text = _flat(buf.getvalue())
    assert text.startswith(f"Summary of paper-startup: {headline(s)} - {s['verdict'][0]}")
    _in_order(text, next_text(s["next"]), "tapeid report's terminal")
    _in_order(_page_text((out / "paper-startup" / "report.html").read_text()),
              [n["text"] for n in s["next"]], "report.html")
    idx = json.loads((out / "index.json").read_text())
    assert idx["datasets"][0]["next"] == s["next"]
    _in_order(_page_text((out / "index.html").read_text()), [n["text"] for n in s["next"]], "index.html")
    check_summary(doc, _rel(out / "paper-startup"))


# ------------------------------------------------------------------ item 3: golden formatted values


def test_golden_parameter_texts_in_engineering_units():
    assert param_text("tau", {"value": 0.002017, "se": 7.011e-06, "unit": "s"}) == "tau = 2.017 ± 0.007 ms"
    assert param_text("K", {"value": 590.566, "se": 0.5106, "unit": "N/m"}) == "K = 590.6 ± 0.5 N/m"
    assert param_text("torque_mismatch.ratio", {"value": 0.9925, "se": 0.0021, "unit": "-"}) == \
        "torque_mismatch.ratio = 99.25 ± 0.21 %"
    assert param_text("tau", {"value": 0.0, "se": 1e-6, "unit": "s", "at_bound": True, "bound_side": "lower"}) == \
        "tau = 0 ms (at its lower bound; no error bar)"
    assert param_text("K_eff", {"value": 661.0, "se": None, "unit": "N/m"}) == \
        "K_eff = 661.0 N/m (not identifiable: no finite error)"
    assert show(0.9925, "1") == "0.9925" and show(176.7, "deg") == "176.7°" and show(-183.3, "deg") == "176.7°"
    assert show(22.06, "Hz") == "22.06 Hz" and show(0.00599, "s") == "5.990 ms"
    # the air film's build-up is a time constant of tenths of a second: in s, not 420 ± 130 ms
    assert param_text("air_entrainment.tau_air", {"value": 0.4213, "se": 0.1312, "unit": "s"}) == \
        "air_entrainment.tau_air = 0.42 ± 0.13 s"
    # radii in mm, a tape's thickness in µm (the report's operating point and [plant] table)
    assert show(0.013, "m") == "13.00 mm" and show(0.0114, "m") == "11.40 mm" and show(10e-6, "m") == "10.00 µm"
    assert quantity(0.00201696, 7.011e-6, "s") == "2.017 ± 0.007 ms"


def test_golden_where_rows_one_phase_convention():
    """A phase miss is shown wrapped to (-180, 180]° (the accumulated phase in the JSON only)."""
    rows = where_rows([{"channel": "u1->T", "band_hz": [2.0, 99.6], "quantity": "phase", "size": -78.38,
                        "size_unwrapped": 281.62, "unit": "deg"},
                       {"channel": "u2->T", "band_hz": [2.0, 99.6], "quantity": "phase", "size": 367.9, "unit": "deg"}])
    assert [r["size_text"] for r in rows] == ["-78.4°", "7.9°"]
    assert rows[0]["size_unwrapped"]["value"] == 281.62 and rows[1]["size_unwrapped"]["value"] == 367.9


def test_golden_values_in_the_rendered_report(analyses):
    """paper-fig4's report: its parameters in the HTML and the PDF's text as `param_text` gives them
    (ms, N/m, the digits the error supports); no solver-style number of a time in seconds."""
    doc, _, _ = analyses["paper-fig4"]
    page = _page_text(render_report(doc, {}))
    pdf = _flat(" ".join(summary_lines(doc)))
    for p in doc["summary"]["plant"]["params"]:
        assert p["text"] in page and p["text"] in pdf
    tau = doc["stages"]["identify"]["fit"]["params"]["tau"]
    assert param_text("tau", tau).endswith(" ms") and "e-0" not in param_text("tau", tau)
    assert not re.search(r"\d\.\d+e-0\d s\b", page) and not re.search(r"\d\.\d+e-0\d s\b", pdf)
    # the operating point's radii in mm and the tape's thickness in µm, in both
    r1 = doc["stages"]["validate"]["operating_point"]["r1"]["value"]
    assert 0.005 < r1 < 0.03
    assert f"operating point r1 {1e3 * r1:.4g} mm" in page, "the HTML's radius is not in mm"
    assert f"operating point r1 | {show(r1, 'm')}" in " ".join(summary_lines(doc)), "the PDF's radius is not in mm"
    assert "thickness = 10 µm" in page and "thickness = 10.00 µm" in pdf
    assert not re.search(r"operating point r[12] 0\.0\d+ m\b", page)


def test_every_2x4_figure_has_one_panel_order(analyses):
    """The Bode figure and the diagnosis figure: u1->V, u1->T, u2->V, u2->T, left to right."""
    from tapeid import plotting  # matplotlib only in this test
    from tapeid.diagnose import plot_channels  # (idem)

    _, objects, _ = analyses["paper-fig4"]
    bode = plotting.bode(objects["frf"])
    diag = plot_channels(objects["diagnosis"])
    order = ["u1->V", "u1->T", "u2->V", "u2->T"]

    def columns(fig):
        titles = [a.get_title() for a in fig.axes if a.get_title()]
        seen = []
        for t in titles:
            ch = t.split(":")[0].split()[0]
            if ch in order and ch not in seen:
                seen.append(ch)
        return seen

    assert columns(bode) == order and columns(diag) == order
