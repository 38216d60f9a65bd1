"""The PDF of a report, typeset with matplotlib alone (a project dependency: works after ``pip install``).

The same sections, tables and figures as the HTML, in the same order, summary first: headings,
wrapped paragraphs, real tables (ruled, header repeated after a page break, columns sized to their
contents and wrapped to the text width), figures with their captions scaled to the text width
(or the space left on the page) in the flow of the text, every page portrait, and ``page k of n``
on every page. Text is embedded as TrueType
(``pdf.fonttype`` 42) so it is searchable and extractable (pdftotext).

`blocks(doc)` turns a report document into a list of blocks; `Layout` places them on A4 pages;
`render_pdf` draws the pages.
"""

from __future__ import annotations

__all__ = ["render_pdf"]

import io
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from tapeid.artefacts import REPORT_FIGURE_DPI, figure_png
from tapeid.report._html import _params_text_plain  # one parameter formatting for both
from tapeid.report._summary import fmt, headline, next_text, plural, show, where_rows
from tapeid.units import display_unit, percent, quantity_parts, significant

PAGE_W, PAGE_H = 8.27, 11.69  # A4 [in]
MARGIN_X, MARGIN_TOP, MARGIN_BOTTOM = 0.75, 0.7, 0.8
TEXT_W = PAGE_W - 2 * MARGIN_X
#: The text's font features: no ligatures (a ligature glyph such as "fi" goes into a font subset
#: of its own, which costs a TrueType subsetting per face; pdftotext reads the letters either way).
NO_LIGATURES = ("-liga",)
#: mean advance of a DejaVu Sans character in em (a little generous, so wrapped lines never overflow)
CHAR_EM = 0.56


@dataclass
class Block:
    kind: str  # h1 h2 h3 p li code table figure
    text: str = ""
    header: Sequence[str] = ()
    rows: Sequence[Sequence[str]] = ()
    png: bytes = b""
    extra: dict = field(default_factory=dict)


def _pt(inches: float) -> float:
    return inches * 72.0


def _chars(width_in: float, size: float) -> int:
    return max(4, int(_pt(width_in) / (size * CHAR_EM)))


class Layout:
    """Places blocks on pages: a list of pages, each a list of drawing operations in inches from the top left."""

    def __init__(self) -> None:
        self.pages: list[list[tuple]] = [[]]
        self.y = MARGIN_TOP
        #: pages turned to landscape: none (every page is portrait, a wide figure at the text width
        #: in the flow of the text, so no page is left half empty)
        self.landscape: set[int] = set()

    @property
    def bottom(self) -> float:
        return PAGE_H - MARGIN_BOTTOM

    def new_page(self) -> None:
        self.pages.append([])
        self.y = MARGIN_TOP

    def need(self, h: float) -> None:
        if self.y + h > self.bottom and self.y > MARGIN_TOP + 1e-9:
            self.new_page()

    def op(self, *args) -> None:
        self.pages[-1].append(args)

    def lines(self, text: str, size: float, indent: float = 0.0, weight: str = "normal", style: str = "normal",
              color: str = "#222222", family: str = "sans-serif", gap: float = 0.06, bullet: str = "") -> None:
        width = TEXT_W - indent
        wrapped = []
        for para in text.split("\n"):
            wrapped += textwrap.wrap(para, _chars(width, size), break_long_words=True, break_on_hyphens=False) or [""]
        lh = size * 1.32 / 72.0
        for k, line in enumerate(wrapped):
            self.need(lh)
            if bullet and k == 0:
                self.op("text", MARGIN_X + indent - 0.16, self.y, bullet, dict(size=size, color=color))
            self.op("text", MARGIN_X + indent, self.y, line, dict(size=size, weight=weight, style=style, color=color,
                                                                 family=family))
            self.y += lh
        self.y += gap

    def heading(self, text: str, level: int) -> None:
        size = {1: 17.0, 2: 13.0, 3: 10.5}[level]
        self.need(size / 72.0 * 1.4 + (1.0 if level > 1 else 0.0))  # keep a heading with what follows
        if level == 2:
            self.y += 0.12
        self.lines(text, size, weight="bold", gap=0.02)
        if level <= 2:
            self.op("line", MARGIN_X, PAGE_W - MARGIN_X, self.y, 0.6, "#999999")
            self.y += 0.08

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], size: float = 7.8) -> None:
        n = len(header)
        cw = size * CHAR_EM / 72.0
        pad = 0.08
        cells = [list(map(str, header))] + [list(map(str, r)) + [""] * (n - len(r)) for r in rows]
        natural = [max(len(c[j]) for c in cells) * cw + 2 * pad for j in range(n)]
        longest_word = [max((len(w) for c in cells for w in c[j].split()), default=1) * cw + 2 * pad
                        for j in range(n)]
        widths = list(natural)
        if sum(widths) > TEXT_W:
            floor = [min(natural[j], max(longest_word[j], 0.55)) for j in range(n)]
            spare = TEXT_W - sum(floor)
            flex = [natural[j] - floor[j] for j in range(n)]
            widths = [floor[j] + (spare * flex[j] / sum(flex) if sum(flex) > 0 and spare > 0 else 0.0)
                      for j in range(n)]
            if sum(widths) > TEXT_W:  # even the floors are too wide: scale them
                widths = [w * TEXT_W / sum(widths) for w in widths]
        lh = size * 1.25 / 72.0

        def wrap(c: Sequence[str]) -> list[list[str]]:
            return [textwrap.wrap(c[j], max(2, int((widths[j] - 2 * pad) / cw + 1e-6)), break_long_words=True,
                                  break_on_hyphens=False) or [""] for j in range(n)]

        def draw_row(c: Sequence[str], head: bool) -> None:
            w = wrap(c)
            h = max(len(x) for x in w) * lh + 2 * 0.045
            if self.y + h > self.bottom:
                self.new_page()
                if not head:
                    draw_row(cells[0], True)
            top = self.y
            if head:
                self.op("rect", MARGIN_X, top, sum(widths), h, "#eeeeee")
            x = MARGIN_X
            for j in range(n):
                for k, line in enumerate(w[j]):
                    self.op("text", x + pad, top + 0.045 + k * lh, line,
                            dict(size=size, weight="bold" if head else "normal", color="#222222",
                                 family="sans-serif"))
                x += widths[j]
            self.y = top + h
            self.op("line", MARGIN_X, MARGIN_X + sum(widths), self.y, 0.8 if head else 0.3,
                    "#555555" if head else "#bbbbbb")

        self.need(lh * 4)
        self.op("line", MARGIN_X, MARGIN_X + sum(widths), self.y, 0.8, "#555555")
        draw_row(cells[0], True)
        for c in cells[1:]:
            draw_row(c, False)
        self.y += 0.12

    def figure(self, png: bytes, caption: str) -> None:
        import matplotlib.image as mpimg  # matplotlib only when a PDF is drawn

        img = mpimg.imread(io.BytesIO(png), format="png")
        ih, iw = img.shape[:2]
        cap_lines = len(textwrap.wrap(caption, _chars(TEXT_W, 8.5))) or 1
        cap_h = cap_lines * 8.5 * 1.32 / 72.0 + 0.1
        w = TEXT_W
        h = w * ih / iw
        full = self.bottom - MARGIN_TOP - cap_h
        if h > full:  # taller than a page: scale to the page
            w, h = w * full / h, full
        room = self.bottom - self.y - cap_h
        if h > room:
            if room >= 0.65 * h:  # shrink a little to fit rather than leave the page blank
                w, h = w * room / h, room
            else:
                self.new_page()
        self.op("image", MARGIN_X + (TEXT_W - w) / 2, self.y, w, h, img)
        self.y += h + 0.05
        self.lines(caption, 8.5, style="italic", color="#444444", gap=0.18)


def blocks(doc: Mapping[str, Any]) -> list[Block]:
    """The report as blocks, section by section as in the HTML (`tapeid.report.render_report`)."""
    out: list[Block] = [Block("h1", f"Identification report: {doc['dataset']}")]
    s = doc.get("summary")
    if s:
        out.append(Block("h2", f"Summary: {headline(s)}"))
        out += [Block("li", line, extra={"bold": k == 0}) for k, line in enumerate(s.get("verdict", []))]
        out.append(Block("h3", "Next steps"))
        out += [Block("li", line, extra={"bold": k == 0, "numbered": True})
                for k, line in enumerate(next_text(s.get("next") or []))]
    state = headline(s) if s else doc["status"]
    out.append(Block("p", f"Status: {state} · dataset {doc['name']} · folder {doc['folder']} · "
                          f"tapeid {doc['tapeid_version']}"))
    if doc.get("error"):
        out.append(Block("p", f"The report could not be completed. {doc['error']}", extra={"color": "#a40e0e"}))
    figs = {f["name"]: f for f in doc.get("figures", [])}

    def figure(name: str) -> None:
        if name in figs:
            out.append(Block("figure", figs[name]["caption"], extra={"name": name}))

    st = doc["stages"]
    v = st.get("validate")
    if v:
        out.append(Block("h2", "Data"))
        rows = [["sample rate", _q(v["sample_rate_hz"])], ["runs (all kinds)", _q(v["runs"])],
                ["noise-injection runs", _q(v["noise_runs"])], ["samples per run", _q(v["samples_per_run"])],
                ["run duration", _q(v["run_duration_s"])], ["frequency resolution", _q(v["resolution_hz"])]]
        rows += [[f"runs of kind {k}", _q(x)] for k, x in v["runs_by_kind"].items()]
        rows += [[f"excitation {k.replace('_std', '')} (std)", _q(x)] for k, x in v["excitation"].items()]
        rows += [["tension mean", _q(v["tension_mean"])], ["tension std within a run", _q(v["tension_std"])]]
        rows += [[f"operating point {k}", _q(x)] for k, x in v["operating_point"].items()]
        out.append(Block("table", header=["quantity", "value"], rows=rows))
        out.append(Block("p", "Nominal plant ([plant] table, missing keys at Table II): "
                         + ", ".join(f"{k} = {_q(x)}" for k, x in v["plant"].items())))
        figure("signals")
    i = st.get("identify")
    if i and i.get("available") is False:
        out += [Block("h2", "Frequency response and fit"), Block("p", f"Not available: {i['reason']}")]
    elif i and "frf" not in i:  # a time-domain fit of runs without injection
        fit = i["fit"]
        out.append(Block("h2", "Time-domain fit"))
        out.append(Block("p", f"No injection in these runs: the logged inputs of {_q(fit['runs'])} start-up, steady "
                              "and operating runs are replayed through the model and the parameters fitted to the "
                              f"logged speed and tension (output error); Levenberg-Marquardt status "
                              f"{fit['solver_status']}, cost {_q(fit['cost'])} with {_q(fit['dof'])} degrees of freedom."))
        out.append(Block("table", header=["parameter", "estimate", "standard error", "unit"],
                         rows=[_param_row(n, p)[:3] + _param_row(n, p)[4:] for n, p in fit["params"].items()]))
        out.append(Block("h3", "What these runs identify"))
        out.append(Block("table", header=["parameter", "identifiable", "Cramer-Rao bound", "why"],
                         rows=[[v["name"], "yes" if v["identifiable"] else "no",
                                "-" if v["crlb"] is None else show(v["crlb"], v["unit"]), v["reason"]]
                               for v in fit.get("identifiability", [])]))
        if fit.get("adequate") is not None:
            out.append(Block("p", f"Adequacy: {'adequate' if fit['adequate'] else 'NOT adequate'}; "
                                  f"{(fit.get('adequacy') or {}).get('reason', '')}."))
    elif i:
        f = i["frf"]
        out.append(Block("h2", "Frequency response"))
        out.append(Block("p", f"Estimator: {f['estimator']} (transient suppression {f['transient']}), "
                              f"{_q(f['runs'])} runs, {_q(f['frequencies'])} frequencies from {_q(f['f_min'])} to "
                              f"{_q(f['f_max'])}. Mean coherence in the fit band: "
                         + ", ".join(f"{o} {_q(x)} (min {_q(f['coherence_min'][o])})"
                                     for o, x in f["coherence_mean"].items())
                         + f"; largest input-matrix condition number {_q(f['condition_number_max'])}."))
        for name in ("bode", "coherence", "residuals"):
            figure(name)
        fit = i["fit"]
        out.append(Block("h2", "Fitted parameters"))
        rows = [_param_row(n, p) for n, p in fit["params"].items()]
        out.append(Block("table", header=["parameter", "estimate", "standard error", "CRLB (sd)", "unit"], rows=rows))
        if fit.get("adequate") is not None:
            a = fit.get("adequacy") or {}
            out.append(Block("p", f"Adequacy (fitting engine): {'adequate' if fit['adequate'] else 'NOT adequate'}"
                             + (f", chi-square ratio {fmt(a['chi2_ratio'])} against the limit {fmt(a.get('limit'))}"
                                if a.get("chi2_ratio") is not None else "")
                             + (f"; {a['reason']}" if a.get("reason") else "") + "."))
        out.append(Block("p", f"Fit band {_q(fit['band']['f_min'])} to {_q(fit['band']['f_max'])}; IPOPT status "
                              f"{fit['solver_status']}; cost {_q(fit['cost'])} with {_q(fit['dof'])} degrees of "
                              f"freedom, chi-square per dof {_q(fit['chi2_per_dof'])}. Fitted model: "
                              f"{_q(fit['states'])} states, delay {_q(fit['delay'])}; tension mode at "
                              f"{_q(fit['tension_mode_hz'])} with a u1->T phase lag of "
                              f"{_q(fit['phase_lag_at_mode_deg'])} there."))
        out.append(Block("h2", "Residual checks"))
        out.append(Block("p", "Fraction of the fit band where the fitted model lies inside the FRF's 95% region, "
                              "and the RMS model error in units of the FRF's standard deviation (about 1 for a right "
                              "model)."))
        out.append(Block("table", header=["channel", "inside 95% region", "normalised RMS error"],
                         rows=[[ch, _q(r["inside_95"]), _q(r["normalised_rms"])] for ch, r in i["residuals"].items()]))
    out.append(Block("h2", "Sim-to-real gap"))
    d = st.get("diagnose")
    if d and d.get("available") is not False and "best" in d:
        chain = d.get("chain") or {}
        out.append(Block("p", f"Best effect: {d['best']}"
                         + (f"; chain {' + '.join(chain['effects'])}, shrink {percent(chain.get('shrink'))}"
                            if chain.get("effects") and chain.get("shrink") is not None else "")
                         + (f"; explained: {'yes' if d['explained'] else 'no'}" if d.get("explained") is not None
                            else "") + "."))
        if d.get("adequate") is False:
            out.append(Block("p", "The data cannot support a conclusion: " + "; ".join(map(str, d.get("problems", [])))))
        else:
            rw = where_rows(d.get("where", []))
            if rw:
                out.append(Block("h3", "Where the nominal model misses"))
                out.append(Block("table", header=["channel", "quantity", "band [Hz]", "window [s]", "largest size",
                                                  "places", "what it suggests"],
                                 rows=[[r["channel"], r["quantity"], r["band_text"], r["window_text"],
                                        r["size_text"],
                                        plural(r["count"], "run") if r["runs"] else str(r["count"]),
                                        r.get("hint") or "—"] for r in rw]))
            if chain.get("steps"):
                final = chain.get("params") or {}
                rows = [["nominal", "—", "—", "—", fmt(chain.get("misfit_before")), "—"]]
                rows += [[c["effect"], _params_text_plain(c["params"], c["effect"]),
                          _params_text_plain(final.get(c["effect"], {}), c["effect"]),
                          fmt(c["misfit_before"]), fmt(c["misfit_after"]), percent(c["shrink"])] for c in chain["steps"]]
                rows.append(["whole chain", "—", _params_text_plain(final), fmt(chain.get("misfit_before")),
                             fmt(chain.get("misfit_after")), percent(chain.get("shrink") or 0.0)])
                out.append(Block("h3", "The chain of effects"))
                out.append(Block("table", header=["effect added", "parameters when added",
                                                  "parameters in the final joint fit", "misfit before",
                                                  "misfit after", "shrink"], rows=rows))
            failed = {t.get("effect"): t for t in d.get("selection", []) if t.get("decision") == "failed"
                      and t.get("action") == "add" and not (t.get("structure") or [])[:-1]}
            rows = []
            for k, r in enumerate(d.get("ranking", [])):
                if r["effect"] in failed:
                    rows.append([str(k + 1), r["effect"], f"fit failed ({failed[r['effect']].get('solver_status')})",
                                 "—", "—", "—", "—"])
                else:
                    rows.append([str(k + 1) + (" (best)" if k == 0 and r["effect"] == d.get("best") else ""),
                                 r["effect"], _params_text_plain(r["params"], r["effect"]), fmt(r["misfit_before"]),
                                 fmt(r["misfit_after"]), percent(r["shrink"]), fmt(r["score"])])
            out.append(Block("h3", "Every effect tried alone on the nominal model, ranked"))
            out.append(Block("p", "Ranked by score: the likelihood gain penalised for the parameters an effect adds, "
                                  "so an effect with a slightly larger shrink may rank lower. The best effect is the "
                                  "first of the ranking and starts the chain."))
            out.append(Block("table", header=["rank", "effect", "fitted parameters", "misfit before", "misfit after",
                                              "shrink", "score"], rows=rows))
            out.append(Block("p", f"Misfit: {d.get('misfit_measure', '')}", extra={"small": True}))
            trows = []
            for model, t in (d.get("residual_tests") or {}).items():
                for c in t.get("channels", []):
                    w, ind = c.get("whiteness"), c["independence"]
                    trows.append([model, c["channel"],
                                  f"S {fmt(ind['statistic'])} (dof {fmt(ind['dof'])}), p {fmt(ind['p_value'])}: "
                                  + ("pass" if ind["passed"] else "FAIL"),
                                  "not tested" if w is None else f"Q {fmt(w['statistic'])} (dof {fmt(w['dof'])}), "
                                  f"p {fmt(w['p_value'])}: " + ("pass" if w["passed"] else "FAIL")])
            if trows:
                out.append(Block("h3", "Residual tests"))
                out.append(Block("table", header=["model", "channel", "independence from the injection", "whiteness"],
                                 rows=trows))
            unt = d.get("untestable") or {}
            if unt:
                out.append(Block("p", "What these data cannot test:"))
                out += [Block("li", f"{e}: {why}") for e, why in unt.items()]
        for name in ("diagnosis-channels", "diagnosis-shrink", "diagnosis-spectrum"):
            figure(name)
    else:
        out.append(Block("p", f"Not available: {(d or {}).get('reason', 'not run')}"))
    t = st.get("tune")
    if doc["settings"].get("tune_spec") or t:
        out.append(Block("h2", "Tuned controller"))
        if t and t.get("available") is not False:
            out.append(Block("p", f"IPOPT {t['solver_status']}, {fmt(t['iterations'])} iterations; closed loops "
                                  f"{'stable' if t['stable'] else 'UNSTABLE'} at every radius. Tension-loop crossover "
                                  f"{fmt(t['crossover_rad_s'])} rad/s."))
            for key, title in (("start_margins", "Starting design"), ("margins", "Tuned design")):
                out.append(Block("h3", title))
                out.append(Block("table", header=["loop", "radius", "case", "crossover [rad/s]", "PM [deg]", "GM [dB]",
                                                  "Ms [dB]", "disk margin"],
                                 rows=[[m["loop"], str(m["radius"]), str(m.get("case", "")), fmt(m.get("crossover_rad_s")),
                                        fmt(m.get("pm_deg")), fmt(m.get("gm_db")), fmt(m.get("ms_db")),
                                        fmt(m.get("disk_margin"))] for m in t.get(key, [])]))
        else:
            out.append(Block("p", f"Not available: {(t or {}).get('reason', 'not run')}"))
    out.append(Block("h2", "Warnings"))
    if doc["warnings"]:
        out += [Block("li", f"[{w['stage']}] {w['message']}") for w in doc["warnings"]]
    else:
        out.append(Block("p", "None."))
    files = doc.get("files", {})
    if files:
        out.append(Block("h2", "Files"))
        out += [Block("li", f"{fn} ({what})") for fn, what in files.items()]
    return out


def _q(x: Any) -> str:
    """A quantity ``{"value", "unit"}`` as text, in the unit an engineer reads (`tapeid.report._summary.show`)."""
    if not isinstance(x, Mapping):
        return fmt(x)
    if isinstance(x.get("value"), int) and not isinstance(x.get("value"), bool):
        return str(x["value"])
    return show(x.get("value"), x.get("unit", ""))


def _param_row(name: str, p: Mapping[str, Any]) -> list[str]:
    """``[name, value, error, CRLB, unit]``: the value to the digits its error supports, in ms, %, N/m."""
    bound = bool(p.get("at_bound"))
    v, e, unit = quantity_parts(p["value"], None if bound else p.get("se"), p["unit"], bound)
    factor = display_unit(p["unit"], p["value"])[0]
    err = (f"at its {p.get('bound_side') or ''} bound: no error bar" if bound else
           "not identifiable: no finite error" if p.get("se") is None else e.removeprefix("± "))
    crlb = "—" if p.get("crlb_sd") is None else significant(float(p["crlb_sd"]) * factor, 2)
    return [name, v, err, crlb, unit]


def summary_lines(doc: Mapping[str, Any]) -> list[str]:
    """The report as plain text lines (headings, paragraphs and table rows), in the PDF's order."""
    out = []
    for b in blocks(doc):
        if b.kind == "table":
            out.append(" | ".join(b.header))
            out += [" | ".join(map(str, r)) for r in b.rows]
        elif b.kind == "figure":
            out.append(f"[figure] {b.text}")
        else:
            out.append(b.text)
    return out


def layout(doc: Mapping[str, Any], pngs: Mapping[str, bytes]) -> Layout:
    lay = Layout()
    for b in blocks(doc):
        if b.kind in ("h1", "h2", "h3"):
            lay.heading(b.text, int(b.kind[1]))
        elif b.kind == "p":
            small = b.extra.get("small")
            lay.lines(b.text, 7.5 if small else 9.0, color=b.extra.get("color", "#555555" if small else "#222222"),
                      gap=0.1)
        elif b.kind == "li":
            lay.lines(b.text, 9.0, indent=0.2, bullet="" if b.extra.get("numbered") else "•",
                      weight="bold" if b.extra.get("bold") else "normal",
                      gap=0.04)
        elif b.kind == "table":
            lay.table(b.header, b.rows)
        elif b.kind == "figure" and b.extra["name"] in pngs:
            lay.figure(pngs[b.extra["name"]], b.text)
    if not lay.pages[-1]:
        lay.pages.pop()
    return lay


def render_pdf(doc: Mapping[str, Any], figures: Sequence[Any] = (), pngs: Mapping[str, bytes] | None = None) -> bytes:
    """PDF bytes of the report (see the module docstring).

    ``figures`` are objects with ``.name`` and ``.figure`` (matplotlib); a figure whose PNG is not
    in ``pngs`` is rasterised here.
    """
    import matplotlib  # matplotlib only when a PDF is drawn
    from matplotlib.backends.backend_pdf import PdfPages  # (idem)
    from matplotlib.figure import Figure  # (idem)
    from matplotlib.lines import Line2D  # (idem)
    from matplotlib.patches import Rectangle  # (idem)

    pngs = dict(pngs or {})
    for f in figures:
        if f.name not in pngs:
            pngs[f.name] = figure_png(f.figure, REPORT_FIGURE_DPI)
    lay = layout(doc, pngs)
    buf = io.BytesIO()
    # ps.fonttype too: matplotlib's PDF writer sizes its font subsets by it (256 glyphs for the
    # default Type 3, so a dash or a bullet opened a second subset of each face: six TrueType
    # subsets to make instead of three, the subsetting half the PDF's time)
    with matplotlib.rc_context({"pdf.fonttype": 42, "ps.fonttype": 42, "font.family": "DejaVu Sans"}):
        with PdfPages(buf, metadata={"Title": f"tapeid report {doc['dataset']}", "Creator": "tapeid",
                                     "CreationDate": None}) as pdf:
            n = len(lay.pages)
            for k, ops in enumerate(lay.pages):
                pw, ph = (PAGE_H, PAGE_W) if k in lay.landscape else (PAGE_W, PAGE_H)
                page = Figure(figsize=(pw, ph))

                def X(x: float, pw: float = pw) -> float:
                    return x / pw

                def Y(y: float, ph: float = ph) -> float:
                    return 1.0 - y / ph

                for o in ops:
                    if o[0] == "text":
                        _, x, y, s, kw = o
                        page.text(X(x), Y(y), s, ha="left", va="top", fontsize=kw.pop("size"), parse_math=False,
                                  fontfeatures=NO_LIGATURES,
                                  fontweight=kw.pop("weight", "normal"), fontstyle=kw.pop("style", "normal"),
                                  color=kw.pop("color", "#222222"), family=kw.pop("family", "sans-serif"))
                    elif o[0] == "line":
                        _, x0, x1, y, lw, color = o
                        page.add_artist(Line2D([X(x0), X(x1)], [Y(y), Y(y)], lw=lw, color=color,
                                               transform=page.transFigure))
                    elif o[0] == "rect":
                        _, x, y, w, h, color = o
                        page.add_artist(Rectangle((X(x), Y(y + h)), w / pw, h / ph, color=color, lw=0,
                                                  transform=page.transFigure, zorder=-1))
                    elif o[0] == "image":
                        _, x, y, w, h, img = o
                        ax = page.add_axes((X(x), Y(y + h), w / pw, h / ph))
                        ax.imshow(img, interpolation="antialiased", aspect="auto")
                        ax.set_axis_off()
                page.text(0.5, MARGIN_BOTTOM / 2 / ph, f"tapeid report {doc['dataset']} — page {k + 1} of {n}",
                          ha="center", va="center", fontsize=7.5, color="#666666", parse_math=False,
                          fontfeatures=NO_LIGATURES)
                pdf.savefig(page)
    return buf.getvalue()
