"""The batch index: one entry per dataset (from its report.json), written as index.json and index.html.

An entry holds only what the report holds (no timings), so an interrupted and resumed batch gives
the same index as an uninterrupted one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from tapeid import __version__
from tapeid import atomic, outputs
from tapeid.report.html import render_index

SCHEMA = "tapeid-index/1"


def entry(doc: Mapping[str, Any], report_dir: str) -> dict:
    """The index entry of one report document; ``report_dir`` is the report's folder relative to the index."""
    st = doc.get("stages", {})
    e: dict[str, Any] = {"dataset": doc["dataset"], "folder": doc.get("folder"), "status": doc["status"],
                         "error": doc.get("error"),
                         "report": f"{report_dir}/report.html" if "html" in doc.get("settings", {}).get("formats", [])
                         else f"{report_dir}/report.json",
                         "warnings": {"value": len(doc.get("warnings", [])), "unit": "1"}}
    fit = st.get("identify", {}).get("fit")
    if fit:
        e["params"] = {n: dict(p) for n, p in fit["params"].items()}
        e["tension_mode_hz"] = dict(fit["tension_mode_hz"])
    diag = st.get("diagnose", {})
    if diag.get("best") is not None:
        e["best_effect"] = diag["best"]
        ranking = diag.get("ranking") or []
        if ranking and ranking[0].get("shrink") is not None:
            e["shrink"] = {"value": float(ranking[0]["shrink"]), "unit": "1"}
    tune = st.get("tune", {})
    if tune.get("crossover_rad_s") is not None:
        e["crossover_rad_s"] = {"value": float(tune["crossover_rad_s"]), "unit": "rad/s"}
        pms = [m["pm_deg"] for m in tune.get("margins", []) if m.get("pm_deg") is not None]
        if pms:
            e["min_pm_deg"] = {"value": float(min(pms)), "unit": "deg"}
    return e


def failure_entry(dataset: str, folder: str, error: str) -> dict:
    """The entry of a dataset whose processing never produced a report (e.g. a worker that died)."""
    return {"dataset": dataset, "folder": folder, "status": "failed", "error": error, "report": None,
            "warnings": {"value": 0, "unit": "1"}}


def build(entries: Sequence[Mapping[str, Any]]) -> dict:
    """The index document."""
    failed = sum(e["status"] != "ok" for e in entries)
    return {"schema": SCHEMA, "tapeid_version": __version__,
            "summary": {"datasets": {"value": len(entries), "unit": "1"},
                        "ok": {"value": len(entries) - failed, "unit": "1"},
                        "failed": {"value": failed, "unit": "1"}},
            "datasets": [dict(e) for e in entries]}


def write(out_dir: Path, entries: Sequence[Mapping[str, Any]]) -> dict:
    """Write index.json and index.html atomically; returns the index document."""
    doc = build(entries)
    atomic.write_json(out_dir / "index.json", doc)
    atomic.write_text(out_dir / "index.html", render_index(doc))
    outputs.record(out_dir, ["index.json", "index.html"])
    return doc
