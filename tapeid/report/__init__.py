"""Batch identification reports: datasets in, self-contained HTML/PDF/JSON reports out.

`run_batch` is the job (dataset folders in, one report folder each and an index out); `run_pipeline`
reports one dataset. Layers: the pipeline (per-dataset stages returning JSON-able sections), the
summary (the verdict every file shows first: plant, gap, data quality, failed fits, next step),
the exports (fitted model and FRF in interoperable formats), the HTML, PDF and index documents
rendered from report.json, the progress display (terminal bars or log lines) and the batch
(discovery, content hash, skip/force/resume, process pool or Dask cluster, failure capture).
"""

from tapeid.report._batch import (
    STATE_FILE,
    BatchResult,
    check_band,
    check_outputs,
    check_settings,
    discover,
    ignored_files,
    run_batch,
)
from tapeid.report._html import render_index, render_report
from tapeid.report._pdf import render_pdf
from tapeid.report._pipeline import (
    DEFAULT_STAGES,
    Context,
    PipelineResult,
    Settings,
    Stage,
    StageOutput,
    StageUnavailable,
    failed_trial_message,
    run_pipeline,
    validate_stage,
)
from tapeid.report._progress import Progress
from tapeid.report._summary import build_summary, summary_text
from tapeid.report._writer import with_summary, write_report

__all__ = [
    "DEFAULT_STAGES",
    "STATE_FILE",
    "BatchResult",
    "Context",
    "PipelineResult",
    "Progress",
    "Settings",
    "Stage",
    "StageOutput",
    "StageUnavailable",
    "build_summary",
    "check_band",
    "check_outputs",
    "check_settings",
    "discover",
    "failed_trial_message",
    "ignored_files",
    "render_index",
    "render_pdf",
    "render_report",
    "run_batch",
    "run_pipeline",
    "summary_text",
    "validate_stage",
    "with_summary",
    "write_report",
]
