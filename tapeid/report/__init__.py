"""Batch identification reports: datasets in, self-contained HTML/PDF/JSON reports out.

`run_batch` is the job (dataset folders in, one report folder each and an index out); `run_pipeline`
reports one dataset. Layers: the pipeline (per-dataset stages returning JSON-able sections), the
summary (the verdict every file shows first: plant, gap, data quality, failed fits, the next
steps; `analysis_summary` gives ``identify`` and ``diagnose`` the same),
the exports (fitted model and FRF in interoperable formats), the HTML, PDF and index documents
rendered from report.json, the progress display (terminal bars or log lines) and the batch
(discovery, content hash, skip/force/resume, process pool or Dask cluster, failure capture).
"""

from tapeid.report._batch import *
from tapeid.report._html import *
from tapeid.report._pdf import *
from tapeid.report._pipeline import *
from tapeid.report._progress import *
from tapeid.report._summary import *
from tapeid.report._verdict import *
from tapeid.report._writer import *

__all__ = [s for s in dir() if not s.startswith("_")]
