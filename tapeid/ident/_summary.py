"""What a Python user reads of an identification: the short texts of `Identification` and `FrequencyResponse`.

Each is about 20 lines, like statsmodels' ``summary()``: the verdict first (adequate, inadequate,
or adequate with parameters the data cannot identify), then the structure and the parameter
table in engineering units with the digits their errors support (`tapeid.units`); the measured
FRF by channel. They are the objects' ``repr`` (and ``str``); the arrays stay attributes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tapeid.units import frequency, percent, signed, significant

__all__ = ["verdict_of", "verdict_text"]


def verdict_of(fit: Mapping[str, Any]) -> dict:
    """The one classification of a fit, from its JSON (`Identification.to_json`, or the report's
    ``stages.identify.fit``): ``{"kind", "weak", "reason"}``.

    ``kind`` is ``inadequate`` (the model misses the data), ``unidentifiable`` (adequate, but some
    fitted parameters are not identifiable from these data: at a bound, without a finite error,
    or judged so by the identifiability check; ``weak`` names them), ``adequate``, or
    ``not assessed`` (no adequacy gate ran). Every output's verdict line is `verdict_text` of it.
    """
    params = fit.get("params") or {}
    weak = [v["name"] for v in fit.get("identifiability") or [] if not v.get("identifiable", True)]
    for name, p in params.items():
        se = p.get("se")
        finite = se is not None and math.isfinite(float(se))
        if (p.get("at_bound") or not finite) and name not in weak:
            weak.append(name)
    adequacy = fit.get("adequacy") or {}
    adequate = fit.get("adequate", adequacy.get("adequate"))
    kind = ("inadequate" if adequate is False else "unidentifiable" if weak else
            "adequate" if adequate else "not assessed")
    return {"kind": kind, "weak": weak, "reason": adequacy.get("reason")}


def verdict_text(v: Mapping[str, Any]) -> str:
    """The verdict of `verdict_of` as one sentence, before any number."""
    why = f" ({v['reason']})" if v.get("reason") else ""
    if v["kind"] == "inadequate":
        return f"INADEQUATE: the model misses the data: {v.get('reason') or 'see the adequacy check'}"
    if v["kind"] == "unidentifiable":
        return (f"ADEQUATE, BUT NOT IDENTIFIABLE from these data: {', '.join(v['weak'])} (fitted all the same; "
                f"their values mean little){why}")
    if v["kind"] == "adequate":
        return f"adequate: the model explains the data within their uncertainty{why}"
    return "adequacy not assessed (no adequacy check ran on this fit)"


def verdict_line(ident: Any) -> str:
    """The verdict before any number: adequate, INADEQUATE (why), or adequate with parameters not identifiable."""
    fit = ident.fit
    doc = {"params": {n: {"se": float(se), "at_bound": bool(b)} for n, se, b in zip(fit.names, fit.se, fit.at_bound)},
           "identifiability": [{"name": v.name, "identifiable": v.identifiable} for v in ident.identifiability],
           "adequate": None if ident.adequacy is None else bool(ident.adequacy.adequate),
           "adequacy": {} if ident.adequacy is None else {"reason": ident.adequacy.reason}}
    return "  " + verdict_text(verdict_of(doc))


def identification_summary(ident: Any) -> str:
    """The text of ``repr(identification)``: source, verdict, structure, the fit's table, the bias."""
    frf = ident.frf
    if frf is None:
        source = f"{ident.runs} runs without injection, time-domain output-error fit"
    elif frf.transient == "periodic":
        source = f"{frf.n_runs} multisine runs, periodic FRF"
    else:
        source = f"{frf.n_runs} runs, {frf.estimator} estimator"
    trials = len(ident.selection)
    how = (f"selected from the data in {trials} trial{'s' if trials != 1 else ''}" if ident.automatic
           else "as given")
    lines = [f"Identification of {ident.dataset}: {source}", verdict_line(ident),
             f"  structure: {' + '.join(ident.structure) or 'nominal (no effects)'} ({how})"]
    fit_lines = ident.fit.summary().splitlines()
    lines += [ln for ln in fit_lines[2:-1]]  # the fit's operating point, table, chi-square and mode
    for v in ident.identifiability:
        if not v.identifiable:
            lines.append(f"  not identifiable: {v.name}: {v.reason}")
    if ident.direct_bias is not None:
        b = ident.direct_bias
        lines.append(f"  direct estimator's bias ({b.band_hz[0]:g}-{b.band_hz[1]:g} Hz median): " + ", ".join(
            f"{ch} {signed(b.gain_db[ch], 2)} dB {signed(b.phase_deg[ch])}°" for ch in ("u1->T", "u2->T") if ch in b.gain_db))
    lines.append("  .fit, .frf, .selection, .adequacy, .crlb; .fit.to_control() (python-control), .to_json()")
    return "\n".join(lines)


def frf_summary(frf: Any) -> str:
    """The text of ``repr(frequency_response)``: what was estimated, the grid, and per channel its
    peak, coherence and relative standard deviation."""
    f = frf.freqs_hz
    head = (f"FrequencyResponse: {len(frf.inputs)}x{len(frf.outputs)} [{', '.join(frf.inputs)}] -> "
            f"[{', '.join(frf.outputs)}], {frf.estimator} estimator, transient {frf.transient}, {frf.n_runs} runs")
    if len(f) == 0:
        return head + "\n  no frequencies"
    step = f"{frequency(float(np.median(np.diff(f))))} apart" if len(f) > 1 else "one line"
    lines = [head, f"  {len(f)} lines, {frequency(float(f[0]))} to {frequency(float(f[-1]))} ({step})",
             f"  {'channel':<9}{'peak |G|':<20}{'at':<12}{'median coherence':<19}median std/|G|"]
    for ch in frf.channels:
        o, i = frf.channel_index(ch)
        g = np.abs(frf.channel(ch))
        k = int(np.argmax(g))
        unit = f"{frf.output_units[o]}/{frf.input_units[i]}"
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(g > 0, frf.std(ch) / g, np.inf)
        rel = rel[np.isfinite(rel)]
        spread = percent(float(np.median(rel))) if rel.size else "—"
        lines.append(f"  {ch:<9}{significant(float(g[k]), 3) + ' ' + unit:<20}{frequency(float(f[k])):<12}"
                     f"{float(np.median(frf.coherence[:, o])):<19.3f}{spread}")
    lines.append("  .freqs_hz, .response (nf, out, in), .covariance, .coherence; .to_control() (python-control)")
    return "\n".join(lines)
