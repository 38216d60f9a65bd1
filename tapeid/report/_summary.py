"""The summary of a report: the verdict first, one result object every file renders from.

`build_summary(doc, report_dir)` reads the stage sections of a report document and returns the
``summary`` section of report.json::

    {"status", "verdict": [line, ...],
     "plant": {"params": [{name, value, se, unit, at_bound, bound_side, text}], "adequate",
               "chi2_ratio", "limit", "reason", "tension_mode_hz", "text"},
     "gap": {"available", "best", "explained", "misfit_before", "misfit_after", "shrink",
             "chain": [...], "where": [...rows...], "text"},
     "data": {"problems": [...]}, "failures": [...],
     "next": [{"text", "command"}, ...]}

Every number the HTML, the PDF, the text output and the index show of the verdict is a value of
this object (quantities as ``{"value", "unit"}``), and every phrase about it comes from the
functions here (`param_text`, `where_rows`), so the files cannot contradict each other.
"""

from __future__ import annotations

__all__ = ["build_summary", "summary_text"]

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

#: A chain whose final misfit is at most this agrees with the data within their own uncertainty
#: (used only when the diagnosis does not say ``explained`` itself).
EXPLAINED_MISFIT = 1.5


def clean_message(text: str) -> str:
    """A message as a person reads it: numpy scalar reprs (``np.float64(nan)``) as plain numbers, one line."""
    text = re.sub(r"np\.(?:float|int|uint|complex|bool_)\d*\(([^()]*)\)", r"\1", str(text))
    return " ".join(text.split())


def fmt(value: Any) -> str:
    """A number as shown in every file: integers exactly, floats to 4 significant digits."""
    if isinstance(value, bool) or value is None:
        return "—"
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def plural(n: int, word: str, many: str | None = None) -> str:
    """``1 dataset``, ``2 datasets``."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


def qv(value: Any, unit: str) -> dict:
    v = None if value is None else float(value)
    return {"value": v if v is not None and math.isfinite(v) else None, "unit": unit}


def is_failure(w: Mapping[str, Any]) -> bool:
    """A warning that says a fit or a stage failed (shown in the summary, the index and the PDF)."""
    m = str(w.get("message", ""))
    return (m.startswith("the fit ") and " failed: " in m) or m.startswith(f"{w.get('stage')} failed:") \
        or (w.get("stage") == "export" and "not written" in m)


def param_text(name: str, p: Mapping[str, Any]) -> str:
    """``K = 590.6 ± 0.5106 N/m``; a parameter at a bound as the bound, never with an error bar."""
    unit = p.get("unit") or ""
    u = f" {unit}" if unit and unit != "1" else ""
    if p.get("at_bound"):
        return f"{name} = {fmt(p['value'])}{u} (at its {p.get('bound_side') or ''} bound; no error bar)".replace(
            "its  bound", "its bound")
    if p.get("se") is None:
        return f"{name} = {fmt(p['value'])}{u} (not identifiable: no finite error)"
    return f"{name} = {fmt(p['value'])} ± {fmt(p['se'])}{u}"


def wrap_phase(size: float) -> float:
    """A phase difference on (-180, 180] deg (a phase is only defined modulo one turn)."""
    w = math.fmod(size, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w


def _span(x: Any) -> str:
    if isinstance(x, (list, tuple)) and len(x) == 2:
        return f"{fmt(float(x[0]))}–{fmt(float(x[1]))}"
    return "—"


def where_rows(where: Sequence[Mapping[str, Any]]) -> list[dict]:
    """The places the nominal model misses, as shown: identical rows merged (with how many runs),
    time-domain gaps with their window and no frequency band, phase sizes on (-180, 180] deg (the
    accumulated phase kept as ``size_unwrapped``)."""
    rows: list[dict] = []
    index: dict[tuple, dict] = {}
    for w in where:
        timed = w.get("channel") == "time" or w.get("window_s") is not None
        band = None if timed else w.get("band_hz")
        window = w.get("window_s")
        size = float(w.get("size", 0.0))
        shown = wrap_phase(size) if w.get("unit") == "deg" and w.get("quantity") == "phase" else size
        key = (w.get("channel"), w.get("quantity"), w.get("unit"), w.get("hint"),
               None if band is None else tuple(round(float(x), 6) for x in band),
               None if timed else (None if window is None else tuple(window)))
        if key in index:
            r = index[key]
            r["count"] += 1
            if abs(shown) > abs(r["size"]["value"]):
                r["size"] = qv(shown, w.get("unit", ""))
            if window is not None:
                lo, hi = r["window_s"] or window
                r["window_s"] = [min(lo, window[0]), max(hi, window[1])]
            if w.get("run") and w["run"] not in r["runs"]:
                r["runs"].append(w["run"])
            continue
        r = {"channel": w.get("channel"), "quantity": w.get("quantity"), "band_hz": list(band) if band else None,
             "window_s": list(window) if window is not None else None, "size": qv(shown, w.get("unit", "")),
             "size_unwrapped": qv(size, w.get("unit", "")) if shown != size else None,
             "hint": w.get("hint"), "count": 1, "runs": [w["run"]] if w.get("run") else []}
        index[key] = r
        rows.append(r)
    for r in rows:
        r["band_text"] = _span(r["band_hz"])
        r["window_text"] = _span(r["window_s"])
    return rows


def _channels_text(rows: Sequence[Mapping[str, Any]]) -> str:
    chans = sorted({r["channel"] for r in rows if r["channel"] and r["channel"] != "time"})
    if not chans:
        return "in the time response" if rows else ""
    t_only = all(c.endswith("->T") for c in chans)
    v_only = all(c.endswith("->V") for c in chans)
    return ("on the T channels only (" if t_only else "on the V channels only (" if v_only else "on ") \
        + ", ".join(chans) + (")" if t_only or v_only else "")


def _rel(path: str | os.PathLike) -> str:
    """``path`` relative to the working directory when it lies below it, else as given."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


def _chain_param(name: str, chain_value: Any, link: Mapping[str, Any] | None) -> str:
    """A chain parameter as the summary shows it: the fit's value of the same quantity (one value per
    parameter in the report), and the chain's own refit only where it differs in the shown digits,
    saying what it is for."""
    fit = (link or {}).get("fit")
    if fit is None:
        return f"{name} = {fmt(chain_value)}"
    text = f"{name} = {fmt(fit)} (the fit's {link.get('fit_name')})"
    if fmt(fit) != fmt(chain_value):
        text += f"; the diagnosis's joint refit gives {fmt(chain_value)}, used only for its misfit"
    return text


def build_summary(doc: Mapping[str, Any], report_dir: str | os.PathLike | None = None) -> dict:
    """The summary section of ``doc`` (see the module docstring); ``report_dir`` is where the
    report is written (for the next step's command)."""
    st = doc.get("stages", {})
    out: dict[str, Any] = {"status": doc.get("status")}
    verdict: list[str] = []
    next_steps: list[dict] = []
    failures = [w["message"] for w in doc.get("warnings", []) if is_failure(w)]
    out["failures"] = failures
    rdir = _rel(report_dir) if report_dir is not None else None
    folder = _rel(doc.get("folder") or doc.get("dataset", "DATASET"))

    if doc.get("status") != "ok":
        verdict.append(f"The report could not be completed: {doc.get('error')}")
        next_steps.append({"text": "fix what the error names, then rerun the report",
                           "command": f"tapeid report {folder} -o {_rel(Path(rdir).parent) if rdir else 'reports/'}"})

    # ---- the fitted plant
    ident = st.get("identify") or {}
    fit = ident.get("fit") if ident.get("available") is not False else None
    plant: dict[str, Any] = {"available": fit is not None}
    if fit:
        params = [{"name": n, "value": p["value"], "se": p.get("se"), "unit": p.get("unit", ""),
                   "at_bound": bool(p.get("at_bound")), "bound_side": p.get("bound_side"),
                   "text": param_text(n, p)} for n, p in fit["params"].items()]
        adequacy = fit.get("adequacy") or {}
        plant.update(params=params, adequate=fit.get("adequate"),
                     chi2_ratio=qv(adequacy.get("chi2_ratio", fit.get("chi2_per_dof", {}).get("value")), "1"),
                     limit=qv(adequacy.get("limit"), "1"), reason=adequacy.get("reason"),
                     tension_mode_hz=dict(fit["tension_mode_hz"]), solver_status=fit.get("solver_status"),
                     structure=list(fit.get("structure") or []))
        ok = fit.get("adequate")
        adeq = ("adequate" if ok else "NOT adequate" if ok is False else "adequacy not assessed")
        ratio = plant["chi2_ratio"]["value"]
        plant["text"] = (f"Fitted plant ({' + '.join(plant['structure']) or 'nominal structure'}): "
                         + "; ".join(p["text"] for p in params)
                         + f". Fit {adeq}: chi-square ratio {fmt(ratio)}"
                         + (f" (limit {fmt(plant['limit']['value'])})" if plant["limit"]["value"] is not None else "")
                         + (f"; {plant['reason']}" if plant.get("reason") else "") + ".")
        verdict.append(plant["text"])
    elif ident.get("available") is False:
        plant["reason"] = ident.get("reason")
        plant["text"] = f"No plant fitted: {ident.get('reason')}"
        verdict.append(plant["text"])
    out["plant"] = plant

    # ---- the sim-to-real gap
    diag = st.get("diagnose") or {}
    gap: dict[str, Any] = {"available": bool(diag) and diag.get("available") is not False and "best" in diag}
    problems: list[str] = []
    if gap["available"]:
        chain = diag.get("chain") or {}
        effects = list(chain.get("effects") or [])
        ranking = diag.get("ranking") or []
        rows = where_rows(diag.get("where") or [])
        m0, m1 = chain.get("misfit_before"), chain.get("misfit_after")
        explained = diag.get("explained")
        if explained is None and m1 is not None and diag.get("adequate", True):
            explained = bool(m1 <= EXPLAINED_MISFIT) if (effects or diag.get("best") == "none") else False
        best = diag.get("best")
        gap.update(best=best, explained=explained, chain=effects, where=rows,
                   misfit_before=qv(m0, "1"), misfit_after=qv(m1, "1"), shrink=qv(chain.get("shrink"), "1"),
                   ranked_first=ranking[0]["effect"] if ranking else None,
                   params={e: dict(v) for e, v in (chain.get("params") or {}).items()},
                   adequate=diag.get("adequate", True))
        problems += [str(p) for p in diag.get("problems") or []]
        where_txt = _channels_text(rows)
        if diag.get("adequate") is False:
            gap["text"] = "Sim-to-real gap: the data cannot support a conclusion (see data quality)."
        elif best == "none" and not rows:
            gap["text"] = (f"Sim-to-real gap: none; the nominal model agrees with the data "
                           f"(misfit {fmt(m0)}, 1 = within the data's own uncertainty).")
        else:
            head = f"Sim-to-real gap: nominal misfit {fmt(m0)} (1 = within the data's own uncertainty)"
            if effects:
                ps = "; ".join(f"{e}: " + ", ".join(_chain_param(k, v, (diag.get("values") or {}).get(e, {}).get(k))
                                                    for k, v in p.items())
                               for e, p in gap["params"].items())
                head += (f"; explained by {' + '.join(effects)} ({ps}): misfit {fmt(m0)} -> {fmt(m1)}, "
                         f"shrink {fmt(gap['shrink']['value'])}")
                if not explained:
                    head += "; the chain does not close the gap (unexplained remainder)"
            elif explained:
                head += "; within the data's uncertainty overall, no effect needed"
            else:
                head += "; unexplained: no effect of the library explains it"
            if rows and (not effects or not explained):
                head += f"; {'local misses' if explained else 'where'}: {where_txt}"
                hints = [r["hint"] for r in rows if r.get("hint")]
                if hints:
                    head += f" ({hints[0]})"
            gap["text"] = head + "."
        verdict.append(gap["text"])
        untestable = diag.get("untestable") or {}
        gap["untestable"] = dict(untestable)
    elif diag:
        gap["text"] = f"Sim-to-real gap: not assessed ({diag.get('reason', 'diagnosis not run')})."
        verdict.append(gap["text"])
    out["gap"] = gap

    # ---- data quality
    val = st.get("validate") or {}
    for w in doc.get("warnings", []):
        m = w.get("message", "")
        if w.get("stage") == "validate" or "slack" in m or "unexcited" in m:
            problems.append(m)
    problems = list(dict.fromkeys(problems))
    out["data"] = {"problems": problems}
    if problems:
        verdict.append("Data quality: " + "; ".join(problems) + ".")
    elif val:
        verdict.append("Data quality: no problems found.")
    if failures:
        verdict.append(f"{plural(len(failures), 'failed fit')} (see warnings): " + "; ".join(failures) + ".")

    # ---- the next step
    spec = _rel(doc.get("settings", {}).get("tune_spec") or "design/tune.toml")
    fit_json = f"{rdir}/fit.json" if rdir else "fit.json"
    if doc.get("status") == "ok":
        hints = [r.get("hint") for r in gap.get("where", []) if r.get("hint")]
        if gap.get("available") and gap.get("adequate") is False:
            next_steps.append({"text": "record data that can answer: " + "; ".join(problems or ["see data quality"]),
                               "command": None})
        elif gap.get("available") and gap.get("explained") is False:
            rows = gap.get("where", [])
            chans = {r["channel"] for r in rows}
            if hints:
                text = f"the remaining gap is {_channels_text(rows)}: {hints[0]}"
            elif chans and all(str(c).endswith("->T") for c in chans):
                text = "the gap is on the T channels only: check the tension sensor and its amplifier"
            elif chans == {"time"}:
                text = ("the gap is in the time response only: record a noise-injection run (Appendix B) "
                        "to test the effects a frequency response reveals")
            else:
                text = (f"the gap is {_channels_text(rows) or 'not located'} and no effect of the library closes "
                        "it: look for an effect outside the library (a resonance, backlash) before tuning")
            next_steps.append({"text": text, "command": f"tapeid diagnose {folder}"})
        elif fit and fit.get("adequate") is False and not (gap.get("available") and gap.get("explained")):
            next_steps.append({"text": "the fitted plant does not match the frequency response within its "
                               "uncertainty: look at the gap before tuning on it", "command": f"tapeid diagnose {folder}"})
        if fit and not any(s["command"] and s["command"].startswith("tapeid tune") for s in next_steps) \
                and not (gap.get("available") and (gap.get("explained") is False or gap.get("adequate") is False)):
            tuned = st.get("tune") or {}
            if tuned and tuned.get("available") is not False and tuned.get("crossover_rad_s") is not None:
                next_steps.append({"text": f"try the tuned controller of this report on the transport (closed loops "
                                   f"{'stable' if tuned.get('stable') else 'NOT stable'}, tension-loop crossover "
                                   f"{fmt(tuned['crossover_rad_s'])} rad/s; see Tuned controller)", "command": None})
            else:
                next_steps.append({"text": "tune the controller against the fitted plant",
                                   "command": f"tapeid tune {spec} --plant {fit_json}"})
        if "coulomb_friction" in gap.get("untestable", {}):
            next_steps.append({"text": "record a steady run to test friction", "command": None})
        if not fit and ident.get("available") is False:
            next_steps.append({"text": "record noise-injection runs (both inputs excited, d1, d2 logged) to fit "
                               "the plant", "command": None})
        if failures:
            next_steps.append({"text": "a trial fit failed: rerun with more data or a narrower band "
                               "(--fmax) and check the warnings", "command": None})
    if not next_steps:
        next_steps.append({"text": "nothing to do: the report is complete", "command": None})
    out["next"] = next_steps
    verdict.append("Next step: " + next_steps[0]["text"]
                   + (f": {next_steps[0]['command']}" if next_steps[0]["command"] else ""))
    out["verdict"] = verdict
    return out


def summary_text(doc: Mapping[str, Any]) -> list[str]:
    """The summary as plain lines (the PDF's text layer and ``tapeid report`` on a terminal)."""
    s = doc.get("summary") or build_summary(doc)
    lines = [f"Summary of {doc.get('dataset')}: {s['status']}"]
    lines += [f"- {v}" for v in s["verdict"]]
    return lines
