"""Batch identification reports: datasets in, self-contained HTML/PDF/JSON reports out.

`run_batch` is the job (dataset folders in, one report folder each and an index out); `run_pipeline`
reports one dataset. Layers: the pipeline (per-dataset stages returning JSON-able sections), the
summary (the verdict every file shows first: plant, gap, data quality, failed fits, the next
steps; `analysis_summary` gives ``identify`` and ``diagnose`` the same),
the exports (fitted model and FRF in interoperable formats), the HTML, PDF and index documents
rendered from report.json, the progress display (terminal bars or log lines) and the batch
(discovery, content hash, skip/force/resume, process pool or Dask cluster, failure capture).
"""

from tapeid.lazy import first_use as _first_use
from tapeid.report._pipeline import *
from tapeid.report._summary import *
from tapeid.report._verdict import *

#: The batch (process pools), the documents and the progress display, loaded on their first use: the
#: summary that ``identify`` and ``diagnose`` print needs none of them.
__getattr__, _ON_FIRST_USE = _first_use(__name__, ("_batch", "_html", "_pdf", "_progress", "_writer"))

__all__ = sorted([s for s in dir() if not s.startswith("_")] + list(_ON_FIRST_USE))
