"""The verdict and the next steps of ``tapeid identify`` and ``tapeid diagnose``: the report's own.

`analysis_summary` builds, from the analysis's objects (`tapeid.diagnose.analyse`), the same
identify and diagnose sections the report pipeline writes and gives them to the report's
`build_summary`, so that the three commands say the same verdict and the same next steps, in the
same order, for one dataset.
"""

from __future__ import annotations

__all__ = ["analysis_summary"]

import os
from typing import Any

from tapeid.report._pipeline import _chain_values, _fit_section, _params_section, failed_trial_message
from tapeid.report._summary import build_summary, headline


def analysis_summary(dataset: Any, identification: Any, diagnosis: Any = None,
                     out: str | os.PathLike | None = None, fit_written: bool = False) -> dict:
    """``{"fit_verdict", "headline", "verdict", "next"}`` of an analysis, as the report's summary
    computes them; ``out`` is the command's ``-o`` folder (None: none), ``fit_written`` whether a
    fit.json is in it."""
    notes: list[str] = []
    stages: dict[str, Any] = {}
    if identification is not None:
        fj = identification.to_json()
        params = _params_section(identification, fj, dataset, notes)
        section: dict[str, Any] = {"fit": _fit_section(fj, params, identification.fit.linear_model())}
        if identification.frf is None:
            section["method"] = "time"
        stages["identify"] = section
    assessment = getattr(identification, "assessment", None)
    warnings = [{"stage": "validate", "message": str(m)} for m in (assessment.notes if assessment is not None else ())]
    warnings += [{"stage": "identify", "message": m} for m in notes]
    if diagnosis is not None:
        d = diagnosis.to_json()
        d["values"] = _chain_values(d, identification)
        stages["diagnose"] = d
        warnings += [{"stage": "diagnose", "message": str(w)} for w in d.get("warnings", ())]
        warnings += [{"stage": "diagnose", "message": failed_trial_message(t)} for t in d.get("selection", [])
                     if t.get("decision") == "failed"]
    doc = {"dataset": dataset.name, "folder": str(dataset.path), "status": "ok", "settings": {},
           "stages": stages, "warnings": warnings}
    s = build_summary(doc, out, fit_written=fit_written)
    return {"fit_verdict": s["fit_verdict"], "headline": headline(s), "verdict": s["verdict"], "next": s["next"]}
