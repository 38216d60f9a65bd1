"""Write the files of one report: figures, exports, report.html, report.pdf and (last) report.json.

The files are one `tapeid.outputs.Publication`: each is recorded in the folder's manifest before it
is renamed into place, and report.json is renamed after every file it lists, so its presence means
the report is complete.
"""

from __future__ import annotations

__all__ = ["with_summary", "write_report"]

from pathlib import Path

from tapeid import artefacts, atomic, outputs
from tapeid.report import _export
from tapeid.report._html import render_report
from tapeid.report._pdf import render_pdf
from tapeid.report._pipeline import PipelineResult, Settings, error_message
from tapeid.report._summary import build_summary


def with_summary(doc: dict, report_dir: Path | None) -> dict:
    """``doc`` with its ``summary`` (`tapeid.report.build_summary`) placed right after the status."""
    summary = build_summary(doc, report_dir)
    out: dict = {}
    for k, v in doc.items():
        if k == "summary":
            continue
        out[k] = v
        if k == "error":
            out["summary"] = summary
    out.setdefault("summary", summary)
    return out


def write_report(result: PipelineResult, report_dir: Path, settings: Settings,
                 publication: outputs.Publication | None = None) -> dict:
    """Write every file of ``result`` into ``report_dir``; returns the document as written to report.json.

    ``publication``: stage the files into it (the caller commits it, e.g. with a state file after
    report.json); by default they are published here."""
    if publication is None:
        with outputs.publish(report_dir) as pub:
            return write_report(result, report_dir, settings, pub)
    pub = publication
    doc = dict(result.document)
    doc["warnings"] = list(doc["warnings"])
    files: dict[str, str] = {}
    pngs = {}
    drawn = result.figures if {"html", "pdf"} & set(settings.formats) else ()
    for f in drawn:
        pngs[f.name] = artefacts.figure_png(f.figure, artefacts.REPORT_FIGURE_DPI)
        pub.write_bytes(f"figures/{f.name}.png", pngs[f.name])
        files[f"figures/{f.name}.png"] = f"figure: {f.caption}"
    frf, fit = result.objects.get("frf"), result.objects.get("fit")
    ident = result.objects.get("identification")
    exports = []
    if ident is not None:
        exports.append(("fit.json", "the fitted plant as 'tapeid identify --json' writes it (for tapeid tune --plant)",
                        lambda: atomic.dumps_json(ident.to_json()).encode()))
    if frf is not None:
        exports += [("frf.csv", "FRF per channel: magnitude in dB and phase in degrees with their 95 % bounds, "
                                "coherence per output, condition number",
                     lambda: artefacts.frf_csv_text(frf).encode()),
                    ("frf.npz", "FRF with covariance and coherence (numpy)", lambda: artefacts.frf_npz_bytes(frf))]
    if fit is not None:
        exports.append(("model.mat", "fitted linear model A, B, C, D and delay for MATLAB",
                        lambda: _export.model_mat_bytes(fit)))
    for name, what, make in exports:
        try:
            pub.write_bytes(name, make())
            files[name] = what
        except Exception as exc:  # noqa: BLE001 - an export that fails is a warning, not a lost report
            doc["warnings"].append({"stage": "export", "message": f"{name} not written: {error_message(exc)}"})
    if "pdf" in settings.formats:
        files["report.pdf"] = "this report as PDF"
    if "html" in settings.formats:
        files["report.html"] = "this report, self-contained HTML"
    files["report.json"] = "every number of the report with its unit"
    doc["files"] = files
    doc = with_summary(doc, report_dir)
    if "pdf" in settings.formats:
        pub.write_bytes("report.pdf", render_pdf(doc, result.figures, pngs))
    if "html" in settings.formats:
        pub.write_text("report.html", render_report(doc, pngs))
    pub.write_json("report.json", doc)
    return doc
