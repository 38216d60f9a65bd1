"""The PDF of a report with matplotlib's PdfPages: a summary page of text and one page per figure."""

from __future__ import annotations

import io
from typing import Any, Mapping, Sequence

import matplotlib.image as mpimg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from tapeid.report.html import fmt


def summary_lines(doc: Mapping[str, Any]) -> list[str]:
    """The text of the summary page (the same numbers as report.json, 4 significant digits)."""
    out = [f"tapeid identification report: {doc['dataset']}", f"status: {doc['status']}", ""]
    if doc.get("error"):
        out += ["error:", f"  {doc['error']}", ""]
    st = doc["stages"]
    v = st.get("validate")
    if v:
        out += [f"runs: {v['runs']['value']} ({v['noise_runs']['value']} noise injection) of "
                f"{v['samples_per_run']['value']} samples at {fmt(v['sample_rate_hz']['value'])} Hz",
                "operating point: " + ", ".join(f"{k} = {fmt(x['value'])} {x['unit']}"
                                                for k, x in v["operating_point"].items()), ""]
    i = st.get("identify")
    if i and i.get("available") is False:
        out += [f"frequency response and fit: not available ({i['reason']})", ""]
    elif i:
        out.append(f"FRF: {i['frf']['estimator']} estimator, {i['frf']['frequencies']['value']} frequencies")
        out.append(f"{'parameter':<10}{'estimate':>14}{'std error':>14}{'CRLB sd':>14}  unit")
        for n, p in i["fit"]["params"].items():
            out.append(f"{n:<10}{fmt(p['value']):>14}{fmt(p['se']):>14}{fmt(p['crlb_sd']):>14}  {p['unit']}")
        f = i["fit"]
        out += [f"tension mode {fmt(f['tension_mode_hz']['value'])} Hz, phase lag "
                f"{fmt(f['phase_lag_at_mode_deg']['value'])} deg; chi2/dof {fmt(f['chi2_per_dof']['value'])}; "
                f"solver {f['solver_status']}", ""]
        for ch, r in i["residuals"].items():
            out.append(f"  {ch}: inside 95% {fmt(r['inside_95']['value'])}, normalised RMS "
                       f"{fmt(r['normalised_rms']['value'])}")
        out.append("")
    d = st.get("diagnose")
    if d and d.get("available") is not False and "best" in d:
        out.append(f"diagnosis: best effect {d['best']}")
        for model, t in (d.get("residual_tests") or {}).items():
            for c in t.get("channels", []):
                w = c.get("whiteness")
                white = "not tested" if w is None else f"Q {fmt(w['statistic'])}, p {fmt(w['p_value'])}"
                out.append(f"  {model} {c['channel']}: independence S {fmt(c['independence']['statistic'])}, "
                           f"p {fmt(c['independence']['p_value'])}; whiteness {white}")
        out.append("")
    if doc["warnings"]:
        out.append("warnings:")
        out += [f"  [{w['stage']}] {w['message'][:110]}" for w in doc["warnings"]]
    return out


def render_pdf(doc: Mapping[str, Any], figures: Sequence[Any], pngs: Mapping[str, bytes] | None = None) -> bytes:
    """PDF bytes: the summary page then each figure.

    ``figures`` are objects with ``.name``, ``.caption`` and ``.figure`` (matplotlib). When ``pngs``
    holds a figure's PNG (as embedded in the HTML) the page shows that raster with its caption,
    which is several times faster than drawing the figure again as vectors.
    """
    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": f"tapeid report {doc['dataset']}", "Creator": "tapeid",
                                 "CreationDate": None}) as pdf:
        page = Figure(figsize=(8.27, 11.69))
        lines = summary_lines(doc)
        page.text(0.06, 0.96, "\n".join(lines), va="top", ha="left", family="monospace", fontsize=7.5)
        pdf.savefig(page)
        for f in figures:
            if pngs and f.name in pngs:
                img = mpimg.imread(io.BytesIO(pngs[f.name]), format="png")
                h, w = img.shape[:2]
                page = Figure(figsize=(8.27, 8.27 * h / w + 0.6))
                ax = page.add_axes((0.0, 0.6 / (8.27 * h / w + 0.6), 1.0, 1.0 - 0.6 / (8.27 * h / w + 0.6)))
                ax.imshow(img, interpolation="antialiased")
                ax.set_axis_off()
                page.text(0.5, 0.2 / (8.27 * h / w + 0.6), f.caption, ha="center", fontsize=9)
                pdf.savefig(page)
            else:
                pdf.savefig(f.figure)
    return buf.getvalue()
