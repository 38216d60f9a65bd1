"""The summary of a report: the verdict first, one result object every file renders from.

`build_summary(doc, report_dir)` reads the stage sections of a report document and returns the
``summary`` section of report.json::

    {"status", "fit_verdict": {"kind", "weak", "reason"}, "verdict": [line, ...],
     "plant": {"params": [{name, value, se, unit, at_bound, bound_side, text}], "adequate",
               "chi2_ratio", "limit", "reason", "tension_mode_hz", "text"},
     "gap": {"available", "best", "explained", "misfit_before", "misfit_after", "shrink",
             "chain": [...], "where": [...rows...], "text"},
     "data": {"problems": [...]}, "failures": [...],
     "next": [{"text", "command", "kind"}, ...]}

The first verdict line is the fit's verdict, before any number (`tapeid.ident.verdict_of`:
adequate, INADEQUATE, or adequate with parameters NOT IDENTIFIABLE); ``next`` is the one ordered
list of next steps (`next_steps`), rendered whole by the terminal text, the HTML, the PDF and the
index. Every number the files show of the verdict is a value of this object (quantities as
``{"value", "unit"}``, shown in engineering units with the digits their errors support by
`tapeid.units`: ms, %, N/m, phases wrapped to (-180, 180]°), and every phrase about it comes
from the functions here (`param_text`, `where_rows`, `show`), so the files cannot contradict
each other.
"""

from __future__ import annotations

__all__ = ["build_summary", "fit_verdict_line", "headline", "next_steps", "next_text", "summary_text"]

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tapeid.ident import verdict_of, verdict_text
from tapeid.model import EFFECTS
from tapeid.units import percent, phase, quantity, significant, wrap_phase

#: A chain whose final misfit is at most this agrees with the data within their own uncertainty
#: (used only when the diagnosis does not say ``explained`` itself).
EXPLAINED_MISFIT = 1.5


def clean_message(text: str) -> str:
    """A message as a person reads it: numpy scalar reprs (``np.float64(nan)``) as plain numbers, one line."""
    text = re.sub(r"np\.(?:float|int|uint|complex|bool_)\d*\(([^()]*)\)", r"\1", str(text))
    return " ".join(text.split())


def fmt(value: Any) -> str:
    """A plain number as shown in every file: integers exactly, floats to 4 significant digits
    (`tapeid.units.significant`); a quantity with a unit goes through `show` instead."""
    if isinstance(value, bool) or value is None:
        return "—"
    if isinstance(value, int):
        return str(value)
    text = significant(float(value))
    if "." in text and "e" not in text:  # a bare number claims no more digits than it has: 1.5, not 1.500
        text = text.rstrip("0").rstrip(".")
    return text


def show(value: Any, unit: str = "", se: Any = None) -> str:
    """A quantity in SI ``unit`` as an engineer reads it (`tapeid.units.quantity`): delays in ms,
    ratios in %, phases wrapped to (-180, 180]°, the digits its error supports."""
    if isinstance(value, bool) or value is None:
        return "—"
    v = float(value)
    if not math.isfinite(v):
        return "—"
    if unit in ("deg", "°"):
        return phase(v)
    if unit == "1":  # a count or a plain ratio of the report (misfits, chi-square): no unit shown
        return fmt(value)
    return quantity(v, se, unit).replace(" (no error)", "")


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
    """``K = 590.6 ± 0.5 N/m``, ``tau = 2.017 ± 0.007 ms``; a parameter at a bound as the bound,
    never with an error bar (`tapeid.units`)."""
    unit = p.get("unit") or ""
    if p.get("at_bound"):
        return (f"{name} = {show(p['value'], unit)} (at its {p.get('bound_side') or ''} bound; no error bar)"
                .replace("its  bound", "its bound"))
    if p.get("se") is None:
        return f"{name} = {show(p['value'], unit)} (not identifiable: no finite error)"
    return f"{name} = {show(p['value'], unit, p['se'])}"


def _span(x: Any) -> str:
    if isinstance(x, (list, tuple)) and len(x) == 2:
        return f"{fmt(float(x[0]))}–{fmt(float(x[1]))}"
    return "—"


def where_rows(where: Sequence[Mapping[str, Any]]) -> list[dict]:
    """The places the nominal model misses, as shown: identical rows merged (with how many runs),
    time-domain gaps with their window and no frequency band, phase sizes on (-180, 180] deg (the
    one phase convention; the accumulated phase kept as ``size_unwrapped``, in the JSON only)."""
    rows: list[dict] = []
    index: dict[tuple, dict] = {}
    for w in where:
        timed = w.get("channel") == "time" or w.get("window_s") is not None
        band = None if timed else w.get("band_hz")
        window = w.get("window_s")
        shown = float(w.get("size", 0.0))
        size = float(w.get("size_unwrapped", shown))  # the accumulated phase, as the diagnosis gives it
        if w.get("unit") == "deg" and w.get("quantity") == "phase":
            shown = wrap_phase(shown)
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
        r["size_text"] = show(r["size"]["value"], r["size"]["unit"])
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


def _effect_units(effect: str) -> dict[str, str]:
    """The SI unit of each parameter of ``effect`` (its spec in `tapeid.model.EFFECTS`)."""
    if effect not in EFFECTS:
        return {}
    return {q.name: q.unit for q in EFFECTS[effect]().parameters}


def _chain_param(name: str, chain_value: Any, link: Mapping[str, Any] | None, unit: str = "") -> str:
    """A chain parameter as the summary shows it: the fit's value of the same quantity (one value per
    parameter in the report), and the chain's own refit only where it differs in the shown digits,
    saying what it is for."""
    fit = (link or {}).get("fit")
    if fit is None:
        return f"{name} = {show(chain_value, unit)}"
    text = f"{name} = {show(fit, unit)} (the fit's {link.get('fit_name')})"
    if show(fit, unit) != show(chain_value, unit):
        text += f"; the diagnosis's joint refit gives {show(chain_value, unit)}, used only for its misfit"
    return text


def fit_verdict_line(fit: Mapping[str, Any] | None, ident: Mapping[str, Any] | None = None) -> str:
    """The first line of every output: the fit's verdict before any number (`tapeid.ident.verdict_of`)."""
    if fit:
        return "Fit " + verdict_text(verdict_of(fit))
    reason = (ident or {}).get("reason")
    return "No plant fitted" + (f": {reason}" if reason else "")


def _step(text: str, command: str | None = None, kind: str = "act") -> dict:
    return {"text": text, "command": command, "kind": kind}


#: The step experiment's command in a fit's identifiability reasons (`tapeid.ident._step_advice`).
_STEPS_COMMAND = re.compile(r"`(tapeid excite --steps [^`]*?) -o \S+`")


def _steps_command(fit: Mapping[str, Any] | None, out: str) -> str | None:
    """The ``tapeid excite --steps`` command a fit's reasons name, writing into ``out`` (None: none named)."""
    for entry in (fit or {}).get("identifiability") or ():
        m = _STEPS_COMMAND.search(str(entry.get("reason") or ""))
        if m and not entry.get("identifiable", True):
            return f"{m.group(1)} -o {out}"
    return None


def next_steps(*, fit: Mapping[str, Any] | None, gap: Mapping[str, Any] | None, problems: Sequence[str] = (),
               failures: Sequence[str] = (), tuned: Mapping[str, Any] | None = None, folder: str = "DATASET",
               out: str | None = None, spec: str = "design/tune.toml", fit_file: str | None = None,
               no_fit_reason: str | None = None, method: str | None = None) -> list[dict]:
    """The next steps, in order, of every output (the report's terminal text, HTML, PDF,
    report.json and index; ``tapeid identify`` and ``tapeid diagnose``): one list, computed here.

    A fit that is inadequate, or has a parameter that is not identifiable, never leads to tuning:
    the first step is the diagnosis or the experiment that fixes it, and tuning comes after it
    with a warning (``kind`` ``"tune-warned"``). A gap the diagnosis cannot explain, or data that
    cannot support a conclusion, come first in the same way. Every command names its ``-o`` inside
    ``out`` (the report's folder; ``tapeid-out/<dataset>`` when the command wrote none).

    ``fit`` is the fit's JSON (`tapeid.ident.verdict_of` reads it), ``gap`` the summary's gap
    (``available``, ``adequate``, ``explained``, ``where`` rows, ``untestable``), ``tuned`` the
    report's tune stage, ``fit_file`` the fit.json a tuning command reads (None: none written).
    """
    base = out or f"tapeid-out/{Path(str(folder)).name}"
    steps: list[dict] = []
    gap = gap or {}
    weak: list[str] = []
    kind = None
    if fit:
        v = verdict_of(fit)
        kind, weak = v["kind"], v["weak"]
    at_bound = [n for n, p in ((fit or {}).get("params") or {}).items() if p.get("at_bound")]
    unexcited = [n for n in weak if n not in at_bound]
    diag_cmd = f"tapeid diagnose {folder} -o {base}/diagnosis"
    excite_cmd = f"tapeid excite --design design/paper.toml -o {base}/excitation"
    gap_open = bool(gap.get("available")) and gap.get("explained") is False and gap.get("adequate") is not False
    if gap.get("available") and gap.get("adequate") is False:
        steps.append(_step("record data that can answer: " + "; ".join(problems or ["see data quality"])
                           + "; a multisine injection designed on the model", excite_cmd, "experiment"))
    elif gap_open:
        rows = gap.get("where") or []
        hints = [r.get("hint") for r in rows if r.get("hint")]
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
        steps.append(_step(text, diag_cmd, "diagnosis"))
    if kind == "inadequate" and not gap_open:
        steps.append(_step("the fitted plant misses the data beyond their uncertainty: find what the model lacks "
                           "(the diagnosis names where and which effect) before tuning on it", diag_cmd, "diagnosis"))
    if unexcited:
        what = ("these runs do not excite " + ", ".join(unexcited) + ": record noise-injection runs (both inputs "
                "excited, d1, d2 logged; Appendix B) or a multisine designed on the model, then identify again")
        command = excite_cmd
        if method != "time":
            what = (", ".join(unexcited) + " not identifiable from these data (no finite error): record longer or "
                    "stronger excitation (a multisine designed on the model), then identify again")
        else:
            # logs without injection: the fit names the step experiment that identifies the spring at
            # the operating speed (tapeid.ident._step_advice); its command, with -o in this folder
            steps_cmd = _steps_command(fit, f"{base}/steps")
            if steps_cmd is not None:
                what = ("these runs do not excite " + ", ".join(unexcited) + ": log set-point steps at the "
                        "operating speed (ordinary operation with small speed and tension steps; or noise-injection "
                        "runs, Appendix B), add the runs to the dataset, then identify again")
                command = steps_cmd
        steps.append(_step(what, command, "experiment"))
    if at_bound:
        keep = [n for n in (fit or {}).get("params", {}) if n not in at_bound]
        steps.append(_step(f"{', '.join(at_bound)} at {'its' if len(at_bound) == 1 else 'their'} bound: the data do "
                           "not ask for it; refit without it", f"tapeid identify {folder} --fit {','.join(keep)} "
                           f"-o {base}/refit", "diagnosis"))
    if fit:
        warned = bool(steps)
        warning = ""
        if warned:
            why = ("the fit misses the data" if kind == "inadequate" else
                   f"{', '.join(weak)} {'is' if len(weak) == 1 else 'are'} not identified" if weak else
                   "the gap is not explained" if gap_open else "the data cannot support a conclusion")
            warning = f"only after that: WARNING, tuning now would tune on a plant that is not trustworthy ({why}); "
        if tuned and tuned.get("available") is not False and tuned.get("crossover_rad_s") is not None:
            text = (f"{warning}try the tuned controller of this report on the transport (closed loops "
                    f"{'stable' if tuned.get('stable') else 'NOT stable'}, tension-loop crossover "
                    f"{fmt(tuned['crossover_rad_s'])} rad/s; see Tuned controller)")
            steps.append(_step(text, None, "tune-warned" if warned else "tune"))
        else:
            plant = fit_file or f"{base}/fit.json"
            command = f"tapeid tune {spec} --plant {plant} -o {base}/tuned.toml"
            if fit_file is None:  # no fit.json written yet: write it first
                command = f"tapeid identify {folder} -o {base}/fit && " + command.replace(plant, f"{base}/fit/fit.json")
            steps.append(_step(f"{warning}tune the controller against the fitted plant", command,
                               "tune-warned" if warned else "tune"))
    if "coulomb_friction" in (gap.get("untestable") or {}):
        steps.append(_step("record a steady run to test friction", None, "experiment"))
    if not fit:
        steps.append(_step("record noise-injection runs (both inputs excited, d1, d2 logged) to fit the plant"
                           + (f" ({no_fit_reason})" if no_fit_reason else ""), excite_cmd, "experiment"))
    if failures:
        steps.append(_step("a trial fit failed: rerun with more data or a narrower band (--fmax) and check the "
                           "warnings", None, "diagnosis"))
    return steps


def build_summary(doc: Mapping[str, Any], report_dir: str | os.PathLike | None = None,
                  fit_written: bool = True) -> dict:
    """The summary section of ``doc`` (see the module docstring); ``report_dir`` is where the
    report is written (for the next steps' commands and their ``-o``); ``fit_written``: a fit.json
    is there (a tuning command reads it)."""
    st = doc.get("stages", {})
    out: dict[str, Any] = {"status": doc.get("status")}
    verdict: list[str] = []
    steps: list[dict] = []
    failures = [w["message"] for w in doc.get("warnings", []) if is_failure(w)]
    out["failures"] = failures
    rdir = _rel(report_dir) if report_dir is not None else None
    folder = _rel(doc.get("folder") or doc.get("dataset", "DATASET"))

    ident = st.get("identify") or {}
    fit = ident.get("fit") if ident.get("available") is not False else None
    if doc.get("status") != "ok":
        verdict.append(f"The report could not be completed: {doc.get('error')}")
        steps.append(_step("fix what the error names, then rerun the report",
                           f"tapeid report {folder} -o {_rel(Path(rdir).parent) if rdir else 'reports/'}", "fix"))
    elif fit or ident:
        # the verdict before any number: adequate, inadequate, or adequate with parameters not identifiable
        verdict.append(fit_verdict_line(fit, ident))
    out["fit_verdict"] = verdict_of(fit) if fit else None

    # ---- the fitted plant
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
        ratio = plant["chi2_ratio"]["value"]
        plant["text"] = (f"Fitted plant ({' + '.join(plant['structure']) or 'nominal structure'}): "
                         + "; ".join(p["text"] for p in params)
                         + f". Chi-square ratio {fmt(ratio)}"
                         + (f" (limit {fmt(plant['limit']['value'])})" if plant["limit"]["value"] is not None else "")
                         + ".")
        verdict.append(plant["text"])
    elif ident.get("available") is False:
        plant["reason"] = ident.get("reason")
        plant["text"] = f"No plant fitted: {ident.get('reason')}"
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
        fit_units = {n: p.get("unit", "") for n, p in ((fit or {}).get("params") or {}).items()}
        if diag.get("adequate") is False:
            gap["text"] = "Sim-to-real gap: the data cannot support a conclusion (see data quality)."
        elif best == "none" and not rows:
            gap["text"] = (f"Sim-to-real gap: none; the nominal model agrees with the data "
                           f"(misfit {fmt(m0)}, 1 = within the data's own uncertainty).")
        else:
            head = f"Sim-to-real gap: nominal misfit {fmt(m0)} (1 = within the data's own uncertainty)"
            if effects:
                def one(e: str, k: str, v: Any) -> str:
                    link = (diag.get("values") or {}).get(e, {}).get(k)
                    unit = fit_units.get((link or {}).get("fit_name"), _effect_units(e).get(k, ""))
                    return _chain_param(k, v, link, unit)

                ps = "; ".join(f"{e}: " + ", ".join(one(e, k, v) for k, v in p.items())
                               for e, p in gap["params"].items())
                head += (f"; explained by {' + '.join(effects)} ({ps}): misfit {fmt(m0)} -> {fmt(m1)}, "
                         f"shrink {percent(gap['shrink']['value'] or 0.0)}")
                if not explained:
                    head += "; the chain does not close the gap (unexplained remainder)"
            elif explained:
                head += ("; within the data's uncertainty overall, no effect of the diagnosis needed on top of the "
                         "nominal model")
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

    # ---- the next steps: one list, every file renders it
    if doc.get("status") == "ok":
        spec = _rel(doc.get("settings", {}).get("tune_spec") or "design/tune.toml")
        steps += next_steps(fit=fit, gap=gap, problems=problems, failures=failures, tuned=st.get("tune"),
                            folder=folder, out=rdir, spec=spec,
                            fit_file=f"{rdir}/fit.json" if rdir and fit_written else None,
                            no_fit_reason=ident.get("reason") if ident.get("available") is False else None,
                            method=ident.get("method"))
    if not steps:
        steps.append(_step("nothing to do: the report is complete", None, "none"))
    out["next"] = steps
    out["verdict"] = verdict
    return out


def next_text(steps: Sequence[Mapping[str, Any]]) -> list[str]:
    """The next steps as numbered plain lines (the terminal, the PDF)."""
    return [f"{k + 1}. {n['text']}" + (f": {n['command']}" if n.get("command") else "") for k, n in enumerate(steps)]


def headline(s: Mapping[str, Any]) -> str:
    """``report complete; fit INADEQUATE``: the report's status with the fit's verdict (never a bare "ok"
    over a fit that misses the data)."""
    if s.get("status") != "ok":
        return "report FAILED"
    v = s.get("fit_verdict") or {}
    word = {"inadequate": "fit INADEQUATE", "unidentifiable": "fit adequate, parameters NOT IDENTIFIABLE",
            "adequate": "fit adequate", "not assessed": "fit adequacy not assessed"}.get(v.get("kind"), "no plant fitted")
    return f"report complete; {word}"


def summary_text(doc: Mapping[str, Any]) -> list[str]:
    """The summary as plain lines (``tapeid report`` on a terminal): the verdict first, then the
    next steps, the same list as every other file."""
    s = doc.get("summary") or build_summary(doc)
    lines = [f"Summary of {doc.get('dataset')}: {headline(s)}"]
    lines += [f"- {v}" for v in s["verdict"]]
    lines.append("Next steps:")
    lines += [f"  {t}" for t in next_text(s["next"])]
    return lines
