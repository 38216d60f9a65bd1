"""Self-contained HTML of a report and of the batch index, generated from the JSON documents.

Every number on a page is rendered by `Page.num` from a path into the document
(``stages.identify.fit.params.K.value``), as ``<span class="num" data-path=... data-unit=...>``,
so the page shows exactly what report.json holds, with the unit stored next to it. The page opens
with the ``summary`` section (`tapeid.report._summary`), rendered from the same strings as the PDF,
the index and the text output. Figures are
embedded as base64 PNG (``data:`` URIs); the page loads no external resource and prints cleanly.
"""

from __future__ import annotations

__all__ = ["render_index", "render_report"]

import base64
import html
from collections.abc import Mapping
from typing import Any

CSS = """
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:62em;color:#222;
line-height:1.45;padding:0 1em;font-size:16px}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;margin-top:1.6em}
h3{font-size:1.05em;margin-bottom:.3em}
table{border-collapse:collapse;margin:.6em 0;max-width:100%}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top;overflow-wrap:break-word}
th{background:#f2f2f2}td.n,span.num{font-variant-numeric:tabular-nums}
code{overflow-wrap:anywhere;background:#f4f4f4;padding:0 .2em}
.ok{color:#17631a;font-weight:bold}.failed{color:#a40e0e;font-weight:bold}.pending{color:#777}
.error{background:#fde8e8;border:1px solid #e0a0a0;padding:.6em}
.warn li{color:#7a4b00}figure{margin:1em 0;page-break-inside:avoid}figure img{max-width:100%;height:auto}
figcaption{font-size:.92em;color:#444}.muted{color:#666}body.wide{max-width:none;font-size:14px}
#index{width:100%}#index th{white-space:nowrap}
section.summary{border:2px solid #3b6ea8;background:#f3f7fc;padding:.4em 1em .8em;margin:1em 0}
section.summary h2{margin-top:.4em;border:none}section.summary li{margin:.25em 0}
.next{font-weight:bold}.nw{white-space:nowrap}tr.bad td{background:#fff4f4}
th[data-sort]{cursor:pointer;text-decoration:underline dotted}
td.err{font-size:.92em;min-width:16em;overflow-wrap:anywhere}
@media print{body{margin:0;max-width:none}a{color:#000;text-decoration:none}h2{page-break-after:avoid}
table,figure{page-break-inside:avoid}}
"""

from tapeid.report._summary import _effect_units, fmt, headline, plural, show, where_rows  # noqa: E402 - one formatting for every file
from tapeid.units import display_unit, fixed, quantity_parts, significant  # noqa: E402


def resolve(doc: Any, path: str) -> Any:
    """The value at a dotted ``path`` of ``doc`` (keys may contain '->'; list indices are integers)."""
    node = doc
    for part in path.split("|"):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


class Page:
    """Builds one HTML page whose numbers come from ``doc`` (paths are '|'-separated keys)."""

    def __init__(self, doc: Mapping[str, Any], title: str, wide: bool = False):
        self.doc, self.title, self.parts, self.wide = doc, title, [], wide

    def add(self, text: str) -> None:
        self.parts.append(text)

    def num(self, path: str, unit: bool = True, se: Any = None, text: str | None = None, ratio: bool = False) -> str:
        """The number at ``path`` as a span, followed by its unit (from the sibling ``unit`` key), in
        the unit an engineer reads (`tapeid.units`: ms, %, °) with the digits its error ``se`` (SI)
        supports; the span keeps the SI unit and the factor shown/SI (``data-unit``, ``data-factor``)."""
        value = resolve(self.doc, path)
        parent = resolve(self.doc, path.rpartition("|")[0]) if "|" in path else {}
        u = parent.get("unit", "") if isinstance(parent, Mapping) else ""
        factor, shown = display_unit(u, value if isinstance(value, (int, float)) else None)
        if ratio:  # a shrink: a ratio without a unit key, in %
            factor, shown = 100.0, "%"
        elif u in ("", "1", "deg") or isinstance(value, bool) or isinstance(value, int) or value is None:
            factor, shown = 1.0, ("°" if u == "deg" else u)
        if text is None:
            if value is None or isinstance(value, (bool, int)) or factor == 1.0 and se is None:
                text = fmt(value)
            elif ratio:
                text = fixed(100.0 * float(value), 1)
            else:
                text = quantity_parts(float(value), se, u)[0] if se is not None else fmt(float(value) * factor)
        attr = f' data-factor="{factor:g}"' if factor != 1.0 else ""
        span = (f'<span class="num" data-path="{html.escape(path)}" data-unit="{html.escape(u)}"{attr}>'
                f"{text}</span>")
        if not unit or not shown or shown == "1":
            return span
        return span + ("°" if shown == "°" else f" {html.escape(shown)}")

    def render(self, script: str = "") -> str:
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
                f"<title>{html.escape(self.title)}</title><style>{CSS}</style></head>"
                + ('<body class="wide">' if self.wide else "<body>") + "\n"
                + "\n".join(self.parts) + (f"\n<script>{script}</script>" if script else "")
                + "\n</body></html>\n")


def esc(x: Any) -> str:
    return html.escape(str(x))


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def image_tag(png: bytes, alt: str) -> str:
    """An <img> with the PNG embedded as a data URI."""
    return f'<img alt="{esc(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def render_report(doc: Mapping[str, Any], figures_png: Mapping[str, bytes]) -> str:
    """The report page of one dataset (``figures_png``: figure name -> PNG bytes)."""
    p = Page(doc, f"tapeid report: {doc['dataset']}")
    st = doc["stages"]
    p.add(f"<h1>Identification report: {esc(doc['dataset'])}</h1>")
    if doc.get("summary"):
        p.add(_summary_section(p, doc["summary"]))
    state = headline(doc["summary"]) if doc.get("summary") else doc["status"]
    p.add(f'<p>Status: <span class="{esc(doc["status"])}">{esc(state)}</span> · dataset '
          f'{esc(doc["name"])} · folder <code>{esc(doc["folder"])}</code> · tapeid {esc(doc["tapeid_version"])}</p>')
    if doc.get("error"):
        p.add(f'<div class="error"><strong>The report could not be completed.</strong> {esc(doc["error"])}</div>')
    if "validate" in st:
        v, b = st["validate"], "stages|validate|"
        p.add("<h2>Data</h2>")
        rows = [["sample rate", p.num(b + "sample_rate_hz|value")],
                ["runs (all kinds)", p.num(b + "runs|value")],
                ["noise-injection runs", p.num(b + "noise_runs|value")],
                ["samples per run", p.num(b + "samples_per_run|value")],
                ["run duration", p.num(b + "run_duration_s|value")],
                ["frequency resolution", p.num(b + "resolution_hz|value")]]
        rows += [[f"runs of kind {esc(k)}", p.num(f"{b}runs_by_kind|{k}|value")] for k in v["runs_by_kind"]]
        rows += [[f"excitation {esc(k.replace('_std', ''))} (std)", p.num(f"{b}excitation|{k}|value")]
                 for k in v["excitation"]]
        rows += [["tension mean", p.num(b + "tension_mean|value")],
                 ["tension std within a run", p.num(b + "tension_std|value")]]
        rows += [[f"operating point {esc(k)}", p.num(f"{b}operating_point|{k}|value")] for k in v["operating_point"]]
        p.add(_table(["quantity", "value"], rows))
        p.add("<p>Nominal plant ([plant] table, missing keys at Table II): "
              + ", ".join(f"{esc(k)} = {p.num(f'{b}plant|{k}|value')}" for k in v["plant"]) + "</p>")
        p.add(_figures(doc, figures_png, ("signals",)))
    if "identify" in st and st["identify"].get("available") is False:
        p.add("<h2>Frequency response and fit</h2>")
        p.add(_optional_section(st["identify"]))
    elif "identify" in st:
        i, b = st["identify"], "stages|identify|"
        if "frf" not in i:  # a time-domain fit of runs without injection
            p.add("<h2>Time-domain fit</h2>")
            p.add(f"<p>No injection in these runs: the logged inputs of {p.num(b + 'fit|runs|value')} start-up, "
                  "steady and operating runs are replayed through the model and the parameters fitted to the "
                  "logged speed and tension (output error).</p>")
    if "identify" in st and st["identify"].get("available") is not False and "frf" in st["identify"]:
        i, b = st["identify"], "stages|identify|"
        p.add("<h2>Frequency response</h2>")
        f = i["frf"]
        p.add(f"<p>Estimator: <strong>{esc(f['estimator'])}</strong> (transient suppression {esc(f['transient'])}), "
              f"{p.num(b + 'frf|runs|value')} runs, {p.num(b + 'frf|frequencies|value')} frequencies from "
              f"{p.num(b + 'frf|f_min|value')} to {p.num(b + 'frf|f_max|value')}. Mean coherence in the fit band: "
              + ", ".join(f"{esc(o)} {p.num(f'{b}frf|coherence_mean|{o}|value')} (min "
                          f"{p.num(f'{b}frf|coherence_min|{o}|value')})" for o in f["coherence_mean"])
              + f"; largest input-matrix condition number {p.num(b + 'frf|condition_number_max|value')}.</p>")
        p.add(_figures(doc, figures_png, ("bode", "coherence", "residuals")))
    if "identify" in st and st["identify"].get("available") is not False:
        i, b = st["identify"], "stages|identify|"
        p.add("<h2>Fitted parameters</h2>")
        fit = i["fit"]
        rows = []
        for n, pr in fit["params"].items():
            # the value to the digits its error supports, in the unit an engineer reads (tapeid.units)
            v_text, e_text, shown = quantity_parts(pr["value"], None if pr.get("at_bound") else pr.get("se"),
                                                   pr["unit"], bool(pr.get("at_bound")))
            if pr.get("at_bound"):
                se = f"at its {esc(pr.get('bound_side') or '')} bound: no error bar"
            elif pr.get("se") is None:
                se = "not identifiable: no finite error"
            else:
                se = p.num(f"{b}fit|params|{n}|se", False, text=e_text.removeprefix("± "))
            crlb = pr.get("crlb_sd")
            factor = display_unit(pr["unit"], pr["value"])[0]
            rows.append([esc(n), p.num(f"{b}fit|params|{n}|value", False, text=v_text), se,
                         p.num(f"{b}fit|params|{n}|crlb_sd", False,
                               text=None if crlb is None else significant(float(crlb) * factor, 2)), esc(shown)])
        p.add(_table(["parameter", "estimate", "standard error", "CRLB (sd)", "unit"], rows))
        if fit.get("adequate") is not None:
            a = fit.get("adequacy") or {}
            p.add(f"<p>Adequacy (fitting engine): <strong>{'adequate' if fit['adequate'] else 'NOT adequate'}</strong>"
                  + (f", chi-square ratio {p.num(b + 'fit|adequacy|chi2_ratio')} against the limit "
                     f"{p.num(b + 'fit|adequacy|limit')}" if a.get("chi2_ratio") is not None else "")
                  + (f"; {esc(a['reason'])}" if a.get("reason") else "") + ".</p>")
        if "frf" not in i:
            p.add(f"<p>Levenberg-Marquardt status <code>{esc(fit['solver_status'])}</code>; cost "
                  f"{p.num(b + 'fit|cost|value')} with {p.num(b + 'fit|dof|value')} degrees of freedom. Fitted model: "
                  f"tension mode at {p.num(b + 'fit|tension_mode_hz|value')} with a u1->T phase lag of "
                  f"{p.num(b + 'fit|phase_lag_at_mode_deg|value')} there.</p>")
            p.add("<h3>What these runs identify</h3>")
            p.add(_table(["parameter", "identifiable", "Cramer-Rao bound", "why"],
                         [[esc(v["name"]), "yes" if v["identifiable"] else "no",
                           esc("-" if v["crlb"] is None else show(v["crlb"], v["unit"])), esc(v["reason"])]
                          for v in fit.get("identifiability", [])]))
    if "identify" in st and st["identify"].get("available") is not False and "frf" in st["identify"]:
        i, b = st["identify"], "stages|identify|"
        fit = i["fit"]
        p.add(f"<p>Fit band {p.num(b + 'fit|band|f_min|value')} to {p.num(b + 'fit|band|f_max|value')}; "
              f"IPOPT status <code>{esc(fit['solver_status'])}</code>; cost {p.num(b + 'fit|cost|value')} "
              f"with {p.num(b + 'fit|dof|value')} degrees of freedom, chi-square per dof "
              f"{p.num(b + 'fit|chi2_per_dof|value')}. Fitted model: {p.num(b + 'fit|states|value')} states, delay "
              f"{p.num(b + 'fit|delay|value')}; tension mode at {p.num(b + 'fit|tension_mode_hz|value')} with a "
              f"u1->T phase lag of {p.num(b + 'fit|phase_lag_at_mode_deg|value')} there."
              + (f" The model is compared with the data as sampled: inputs held for {p.num(b + 'fit|hold|value')} "
                 f"(zero-order hold; the exact sampled-data response, delays and encoder averaging included)."
                 if fit.get("hold") else "") + "</p>")
        p.add("<h2>Residual checks</h2>")
        rows = [[esc(ch), p.num(f"{b}residuals|{ch}|inside_95|value"), p.num(f"{b}residuals|{ch}|normalised_rms|value")]
                for ch in i["residuals"]]
        p.add("<p>Fraction of the fit band where the fitted model lies inside the FRF's 95% region, and the "
              "RMS model error in units of the FRF's standard deviation (about 1 for a right model).</p>")
        p.add(_table(["channel", "inside 95% region", "normalised RMS error"], rows))
    p.add("<h2>Sim-to-real gap</h2>")
    diag = st.get("diagnose")
    if diag and diag.get("available") is not False:
        p.add(_diagnosis_section(p, diag, "stages|diagnose|"))
        p.add(_figures(doc, figures_png, ("diagnosis-channels", "diagnosis-shrink", "diagnosis-spectrum")))
    else:
        p.add(_optional_section(diag))
    if doc["settings"].get("tune_spec") or "tune" in st:
        p.add("<h2>Tuned controller</h2>")
        tuned = st.get("tune")
        if tuned and tuned.get("available") is not False:
            p.add(tune_section(p, tuned, "stages|tune|"))
        else:
            p.add(_optional_section(tuned))
    p.add("<h2>Warnings</h2>")
    if doc["warnings"]:
        p.add('<ul class="warn">' + "".join(f"<li>[{esc(w['stage'])}] {esc(w['message'])}</li>"
                                              for w in doc["warnings"]) + "</ul>")
    else:
        p.add("<p>None.</p>")
    files = doc.get("files", {})
    if files:
        p.add("<h2>Files</h2><ul>" + "".join(f'<li><a href="{esc(fn)}">{esc(fn)}</a> ({esc(what)})</li>'
                                             for fn, what in files.items()) + "</ul>")
    return p.render()


def _summary_section(p: Page, s: Mapping[str, Any]) -> str:
    """The verdict: plant, gap, data quality, failures and the next step (from ``doc["summary"]``)."""
    items = []
    for k, line in enumerate(s.get("verdict", [])):
        head, sep, rest = line.partition(": ")
        bad = k == 0 and (s.get("status") != "ok" or (s.get("fit_verdict") or {}).get("kind") in
                          ("inadequate", "unidentifiable"))
        cls = ' class="failed"' if bad or "failed" in head else ""
        items.append(f"<li{cls}><strong>{esc(head)}{sep.strip()}</strong> {esc(rest)}</li>" if sep and len(head) < 60
                     else f"<li{cls}>{esc(line)}</li>")
    nxt = []
    for k, n in enumerate(s.get("next") or []):
        cmd = f" <code>{esc(n['command'])}</code>" if n.get("command") else ""
        cls = ' class="next"' if k == 0 else ""
        nxt.append(f"<li{cls}>{esc(n['text'])}{cmd}</li>")
    return (f'<section id="summary" class="summary"><h2>Summary: {esc(headline(s))}</h2><ul>' + "".join(items)
            + "</ul><h3>Next steps</h3><ol>" + "".join(nxt) + "</ol></section>")


def _figures(doc: Mapping[str, Any], figures_png: Mapping[str, bytes], names: tuple[str, ...]) -> str:
    return "".join(f"<figure>{image_tag(figures_png[f['name']], f['caption'])}"
                   f"<figcaption>{esc(f['caption'])}</figcaption></figure>"
                   for f in doc["figures"] if f["name"] in names and f["name"] in figures_png)


def _params_text(params: Any, effect: str | None = None) -> str:
    """``{'tau': 0.00203}`` of ``effect`` as ``tau = 2.03 ms``; nested ``{effect: {...}}`` as
    ``effect: tau = ...`` (each in the unit an engineer reads, `tapeid.units`)."""
    if not isinstance(params, Mapping):
        return esc(params)
    units = _effect_units(effect) if effect else {}
    parts = []
    for k, v in params.items():
        if isinstance(v, Mapping):
            parts.append(f"{esc(k)}: {_params_text(v, k)}")
        else:
            parts.append(f"{esc(k)} = " + (esc(v) if k == "reel" else esc(show(v, units.get(k, "")))))
    return "; ".join(parts)


def _params_text_plain(params: Any, effect: str | None = None) -> str:
    """`_params_text` without HTML escaping (the PDF and the text output)."""
    return html.unescape(_params_text(params, effect))



def _band_text(band: Any) -> str:
    return "–".join(fmt(float(x)) for x in band) if isinstance(band, (list, tuple)) else esc(band)


def _diagnosis_section(p: Page, d: Mapping[str, Any], b: str) -> str:
    """The diagnosis of ``shared/spec/diagnosis.md``: best effect, where, the chain, the ranking."""
    chain = d.get("chain") or {}
    out = [f"<p>Best effect: <strong>{esc(d['best'])}</strong>"
           + (f"; chain {esc(' + '.join(chain['effects']))}, shrink {p.num(b + 'chain|shrink', ratio=True)}"
              if chain.get("effects") and chain.get("shrink") is not None else "")
           + (f"; explained: {'yes' if d['explained'] else 'no'}" if d.get("explained") is not None else "")
           + ".</p>"]
    if d.get("adequate") is False:
        out.append("<p>The data cannot support a conclusion: " + esc("; ".join(map(str, d.get("problems", [])))) + "</p>")
        return "".join(out)
    rows_w = where_rows(d.get("where", []))
    if rows_w:
        rows = []
        for r in rows_w:
            size = esc(r["size_text"])
            rows.append([esc(r["channel"]), esc(r["quantity"]), f'<span class="nw">{r["band_text"]}</span>',
                         f'<span class="nw">{r["window_text"]}</span>', size,
                         esc(plural(r["count"], "run")) if r["runs"] else str(r["count"]), esc(r.get("hint") or "—")])
        out.append("<h3>Where the nominal model misses</h3>" + _table(
            ["channel", "quantity", "band [Hz]", "window [s]", "largest size", "places", "what it suggests"], rows)
            + "<p class=\"muted\">Phases are shown modulo one turn, on (-180, 180]°; the phase accumulated "
              "over the band (a delay's lag) is in report.json (<code>size_unwrapped</code>).</p>")
    chain = d.get("chain") or {}
    if chain.get("steps"):
        final = chain.get("params") or {}
        rows = [["nominal", "—", "—", "—", p.num(f"{b}chain|misfit_before"), "—"]]
        for k, s_ in enumerate(chain["steps"]):
            rows.append([esc(s_["effect"]), _params_text(s_["params"], s_["effect"]),
                         _params_text(final.get(s_["effect"], {}), s_["effect"]),
                         p.num(f"{b}chain|steps|{k}|misfit_before"), p.num(f"{b}chain|steps|{k}|misfit_after"),
                         p.num(f"{b}chain|steps|{k}|shrink", ratio=True)])
        rows.append(["<strong>whole chain</strong>", "—", _params_text(final), p.num(b + "chain|misfit_before"),
                     p.num(b + "chain|misfit_after"), "<strong>" + p.num(b + "chain|shrink", ratio=True) + "</strong>"])
        out.append("<h3>The chain of effects</h3>" + _table(
            ["effect added", "parameters when added", "parameters in the final joint fit", "misfit before",
             "misfit after", "shrink"], rows))
    failed = {t.get("effect"): t for t in d.get("selection", []) if t.get("decision") == "failed"
              and t.get("action") == "add" and not (t.get("structure") or [])[:-1]}
    rows = []
    for k, r in enumerate(d.get("ranking", [])):
        if r["effect"] in failed:
            t = failed[r["effect"]]
            rows.append([str(k + 1), esc(r["effect"]),
                         f'<span class="failed">fit failed</span> ({esc(t.get("solver_status"))})', "—", "—", "—", "—"])
            continue
        rows.append([str(k + 1) + (" (best)" if k == 0 and r["effect"] == d.get("best") else ""), esc(r["effect"]),
                     _params_text(r["params"], r["effect"]), p.num(f"{b}ranking|{k}|misfit_before"),
                     p.num(f"{b}ranking|{k}|misfit_after"), p.num(f"{b}ranking|{k}|shrink", ratio=True),
                     p.num(f"{b}ranking|{k}|score")])
    out.append("<h3>Every effect tried alone on the nominal model, ranked</h3>"
               "<p>Ranked by score: the likelihood gain penalised for the parameters an effect adds, so an effect "
               "with a slightly larger shrink may rank lower. The best effect is the first of the ranking and starts "
               "the chain.</p>" + _table(
                   ["rank", "effect", "fitted parameters", "misfit before", "misfit after", "shrink", "score"], rows))
    out.append(f"<p class=\"muted\">Misfit: {esc(d.get('misfit_measure', ''))}</p>")
    out.append(_residual_tests(p, d.get("residual_tests") or {}, b))
    untestable = d.get("untestable") or {}
    if untestable:
        out.append("<p>What these data cannot test:</p><ul>" + "".join(
            f"<li>{esc(e)}: {esc(why)}</li>" for e, why in untestable.items()) + "</ul>")
    return "".join(out)


def _residual_tests(p: Page, tests: Mapping[str, Any], b: str) -> str:
    """Whiteness and independence-from-the-injection tests of the nominal and the final model."""
    rows, notes, level = [], [], None
    for model, t in tests.items():
        base = f"{b}residual_tests|{model}|"
        level = level or (t.get("lags"), t.get("alpha"))
        if t.get("note"):
            notes.append(f"{model}: {t['note']}")
        for k, c in enumerate(t.get("channels", [])):
            cb = f"{base}channels|{k}|"
            white = ("not tested" if c.get("whiteness") is None else
                     f"Q {p.num(cb + 'whiteness|statistic')} (dof {p.num(cb + 'whiteness|dof')}), "
                     f"p {p.num(cb + 'whiteness|p_value')}: {'pass' if c['whiteness']['passed'] else 'FAIL'}")
            rows.append([esc(model), esc(c["channel"]),
                         f"S {p.num(cb + 'independence|statistic')} (dof {p.num(cb + 'independence|dof')}), "
                         f"p {p.num(cb + 'independence|p_value')}: {'pass' if c['independence']['passed'] else 'FAIL'}",
                         white])
    if not rows:
        return "".join(f"<p class=\"muted\">Residual tests: {esc(n)}</p>" for n in notes)
    head = (f"<h3>Residual tests</h3><p>The measured inputs replayed through each model; the residual tested for "
            f"whiteness (Ljung-Box) and for independence from the injected noise, {esc(level[0])} lags, "
            f"at the {esc(level[1])} level.</p>")
    tail = "".join(f"<p class=\"muted\">{esc(n)}</p>" for n in notes)
    return head + _table(["model", "channel", "independence from the injection", "whiteness"], rows) + tail


def tune_section(p: Page, t: Mapping[str, Any], b: str) -> str:
    """Margins of the starting and the tuned design per loop, radius and schedule case."""
    out = [f"<p>IPOPT {esc(t['solver_status'])}, {p.num(b + 'iterations')} iterations, "
           f"{p.num(b + 'elapsed_s')} s; closed loops {'stable' if t['stable'] else 'UNSTABLE'} at every radius. "
           f"Tension-loop crossover (least over the radii): {p.num(b + 'crossover_rad_s')} rad/s, against "
           f"{p.num(b + 'start_crossover_rad_s|tension_loop')} rad/s for the starting design.</p>"]
    for key, title in (("start_margins", "Starting design"), ("margins", "Tuned design")):
        rows = [[esc(m["loop"]), esc(m["radius"]), esc(m.get("case", "")),
                 p.num(f"{b}{key}|{k}|crossover_rad_s"), p.num(f"{b}{key}|{k}|pm_deg"),
                 p.num(f"{b}{key}|{k}|gm_db"), p.num(f"{b}{key}|{k}|ms_db"), p.num(f"{b}{key}|{k}|disk_margin")]
                for k, m in enumerate(t.get(key, []))]
        out.append(f"<h3>{title}</h3>" + _table(["loop", "radius", "case", "crossover [rad/s]", "PM [deg]",
                                                  "GM [dB]", "Ms [dB]", "disk margin"], rows))
    return "".join(out)


def _optional_section(section: Mapping | None) -> str:
    if not section or section.get("available") is False:
        reason = (section or {}).get("reason", "not run")
        return f'<p class="muted">Not available: {esc(reason)}</p>'
    return "<pre>" + esc(section) + "</pre>"


SORT_JS = """
document.querySelectorAll('th[data-sort]').forEach(function (th) {
  th.addEventListener('click', function () {
    var table = th.closest('table'), body = table.tBodies[0], col = th.cellIndex;
    var asc = th.getAttribute('data-dir') !== 'asc';
    th.setAttribute('data-dir', asc ? 'asc' : 'desc');
    var rows = Array.from(body.rows);
    rows.sort(function (a, b) {
      var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (isNaN(nx) || isNaN(ny)) ? String(x).localeCompare(String(y)) : nx - ny;
      return asc ? c : -c;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  });
});
"""

#: Sort keys of the status column: failures first when sorted ascending.
STATUS_ORDER = {"failed": 0, "pending": 1, "ok": 2}


def render_index(index: Mapping[str, Any]) -> str:
    """The batch index page: one row per dataset with its key numbers and a link to its report.

    Fits 1,280 px: the plant is one cell (a line per parameter), a long error wraps in its own
    cell; the status and misfit columns sort on a click (a little inline script, no resource)."""
    p = Page(index, "tapeid reports", wide=True)
    sm = index["summary"]
    n, ok, failed = sm["datasets"]["value"], sm["ok"]["value"], sm["failed"]["value"]
    pending = sm.get("pending", {}).get("value", 0)
    p.add("<h1>Identification reports</h1>")
    p.add(f"<p>{esc(plural(n, 'dataset'))}: {p.num('summary|ok|value')} reported, "
          f"{p.num('summary|failed|value')} failed" + (f", {pending} pending" if pending else "")
          + f" · tapeid {esc(index['tapeid_version'])}. Click a column heading marked with a dotted line to "
          "sort by it. Mode: the fitted tension mode; misfit 1 means agreement within the data's own "
          "uncertainty.</p>")
    del ok, failed
    rows = []
    for k, e in enumerate(index["datasets"]):
        b = f"datasets|{k}|"
        link = f'<a href="{esc(e["report"])}">{esc(e["dataset"])}</a>' if e.get("report") else esc(e["dataset"])
        st_ = e["status"]
        cells = [(link, e["dataset"]), (f'<span class="{esc(st_)}">{esc(st_)}</span>'
                                        + (f'<br><span class="muted">{esc(e["verdict"].removeprefix("report complete; "))}'
                                           "</span>" if e.get("verdict") and st_ == "ok" else "")
                                        + (f' <span class="failed">({esc(plural(len(e["failures"]), "failed fit"))})</span>'
                                           if e.get("failures") else ""), STATUS_ORDER.get(st_, 3))]
        texts = e.get("param_text") or {}
        plant = "<br>".join(esc(t) for t in texts.values())
        cells.append((plant or "—", ""))
        cells.append((p.num(b + "tension_mode_hz|value") if e.get("tension_mode_hz") else "—",
                      (e.get("tension_mode_hz") or {}).get("value", "")))
        chain = " + ".join(e.get("chain") or []) or (e.get("best_effect") or "—")
        cells.append((esc(chain), chain))
        for key in ("misfit_before", "misfit_after", "shrink"):
            v = (e.get(key) or {}).get("value")
            cells.append((p.num(b + f"{key}|value", ratio=key == "shrink") if v is not None else "—",
                          "" if v is None else v))
        if e.get("crossover_rad_s"):
            cells.append((p.num(b + "crossover_rad_s|value") + (", PM " + p.num(b + "min_pm_deg|value")
                                                                  if e.get("min_pm_deg") else ""), ""))
        else:
            cells.append(("—", ""))
        cells.append((p.num(b + "warnings|value", False), e["warnings"]["value"]))
        msg = esc(e.get("error") or "; ".join(e.get("failures") or []) or "")
        nxt = e.get("next") or []
        if nxt:  # every next step, in the report's order, below the error or the failed fits
            msg += "<ol>" + "".join(f"<li>{esc(n.get('text', ''))}" + (f" <code>{esc(n['command'])}</code>"
                                                                        if n.get("command") else "") + "</li>"
                                    for n in nxt) + "</ol>"
        cells.append((msg, ""))
        cls = ' class="bad"' if st_ == "failed" else ""
        rows.append(f"<tr{cls}>" + "".join(f'<td data-v="{esc(v)}"' + (' class="err"' if j == len(cells) - 1 else "")
                                           + f">{c}</td>" for j, (c, v) in enumerate(cells)) + "</tr>")
    heads = [("dataset", True), ("status", True), ("fitted plant", False), ("mode", True),
             ("chain of effects", True), ("misfit<br>nominal", True), ("misfit<br>final", True), ("chain<br>shrink", True),
             ("tuned", False), ("warn.", True), ("error / next steps", False)]
    head = "".join(f"<th{' data-sort' if srt else ''}>{h}</th>" for h, srt in heads)
    p.add(f'<table id="index"><thead><tr>{head}</tr></thead><tbody>' + "".join(rows) + "</tbody></table>")
    p.add("<p class=\"muted\">Misfit: 1 means agreement within the data's own uncertainty; chain shrink = 1 - "
          "final/nominal misfit of the whole chain of effects the diagnosis found.</p>")
    return p.render(SORT_JS)
