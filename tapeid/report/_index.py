"""The batch index: one entry per dataset (from its report.json), written as index.json and index.html.

An entry holds only what the report holds (no timings), so an interrupted and resumed batch gives
the same index as an uninterrupted one.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tapeid import __version__, outputs
from tapeid.report._html import render_index
from tapeid.report._summary import build_summary, clean_message, headline

SCHEMA = "tapeid-index/1"


def entry(doc: Mapping[str, Any], report_dir: str) -> dict:
    """The index entry of one report document; ``report_dir`` is the report's folder relative to the index.

    Its numbers are those of the report's ``summary`` (the chain's shrink, parameters at a bound
    as bounds), so the index and the report say the same."""
    st = doc.get("stages", {})
    summ = doc.get("summary") or build_summary(doc)
    e: dict[str, Any] = {"dataset": doc["dataset"], "folder": doc.get("folder"), "status": doc["status"],
                         "error": doc.get("error"),
                         "report": f"{report_dir}/report.html" if "html" in doc.get("settings", {}).get("formats", [])
                         else f"{report_dir}/report.json",
                         "warnings": {"value": len(doc.get("warnings", [])), "unit": "1"},
                         "failures": list(summ.get("failures", []))}
    fit = st.get("identify", {}).get("fit")
    if fit:
        e["params"] = {n: dict(p) for n, p in fit["params"].items()}
        e["param_text"] = {p["name"]: p["text"] for p in summ["plant"].get("params", [])}
        e["tension_mode_hz"] = dict(fit["tension_mode_hz"])
        if fit.get("adequate") is not None:
            e["adequate"] = bool(fit["adequate"])
    gap = summ.get("gap") or {}
    if gap.get("available"):
        e["best_effect"] = gap["best"]
        e["chain"] = list(gap.get("chain") or [])
        e["explained"] = gap.get("explained")
        if gap.get("shrink", {}).get("value") is not None:
            e["shrink"] = dict(gap["shrink"])
        if gap.get("misfit_before", {}).get("value") is not None:
            e["misfit_before"] = dict(gap["misfit_before"])
        if gap.get("misfit_after", {}).get("value") is not None:
            e["misfit_after"] = dict(gap["misfit_after"])
    nxt = summ.get("next") or []
    if nxt:
        e["next"] = [dict(n) for n in nxt]  # every step, in the report's order
    e["verdict"] = headline(summ)
    tune = st.get("tune", {})
    if tune.get("crossover_rad_s") is not None:
        e["crossover_rad_s"] = {"value": float(tune["crossover_rad_s"]), "unit": "rad/s"}
        pms = [m["pm_deg"] for m in tune.get("margins", []) if m.get("pm_deg") is not None]
        if pms:
            e["min_pm_deg"] = {"value": float(min(pms)), "unit": "deg"}
    return e


def relative_paths(text: str | None, folder: str | None, base: Path) -> str | None:
    """``text`` with the dataset's absolute ``folder`` written relative to ``base`` (the index's folder)."""
    if not text or not folder:
        return text
    try:
        rel = os.path.relpath(folder, base)
    except ValueError:
        return text
    return text.replace(str(folder).rstrip("/") + "/", rel + "/").replace(str(folder), rel)


def failure_entry(dataset: str, folder: str, error: str) -> dict:
    """The entry of a dataset whose processing never produced a report (e.g. a worker that died)."""
    return {"dataset": dataset, "folder": folder, "status": "failed", "error": error, "report": None,
            "warnings": {"value": 0, "unit": "1"}}


def build(entries: Sequence[Mapping[str, Any]], base: Path | None = None) -> dict:
    """The index document; with ``base`` (the index's folder) folders and messages name paths relative to it."""
    failed = sum(e["status"] == "failed" for e in entries)
    pending = sum(e["status"] == "pending" for e in entries)
    out = []
    for e in entries:
        e = dict(e)
        if base is not None and e.get("folder") and os.path.isabs(str(e["folder"])):
            folder = str(e["folder"])
            e["error"] = relative_paths(clean_message(e["error"]) if e.get("error") else e.get("error"), folder, base)
            e["failures"] = [relative_paths(m, folder, base) for m in e.get("failures", [])]
            e["folder"] = os.path.relpath(folder, base)
        out.append(e)
    return {"schema": SCHEMA, "tapeid_version": __version__,
            "summary": {"datasets": {"value": len(entries), "unit": "1"},
                        "ok": {"value": len(entries) - failed - pending, "unit": "1"},
                        "failed": {"value": failed, "unit": "1"},
                        "pending": {"value": pending, "unit": "1"}},
            "datasets": out}


def write(out_dir: Path, entries: Sequence[Mapping[str, Any]]) -> dict:
    """Write index.json and index.html (recorded in the folder's manifest before they are in place);
    returns the index document."""
    doc = build(entries, Path(out_dir))
    with outputs.publish(out_dir) as pub:
        pub.write_json("index.json", doc)
        pub.write_text("index.html", render_index(doc))
    return doc
