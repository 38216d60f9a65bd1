"""Batch identification reports (issue 7): datasets in, self-contained HTML/PDF/JSON reports out.

Layers: `pipeline` (per-dataset stages returning JSON-able sections), `summary` (the verdict every
file shows first: plant, gap, data quality, failed fits, next step), `export` (fitted model and
FRF in interoperable formats), `html` / `pdf` / `index` (documents rendered from report.json),
`atomic` (temp file + rename), `progress` (terminal bars or log lines) and `batch` (discovery,
content hash, skip/force/resume, process pool or Dask cluster, failure capture).
"""

from tapeid.report.batch import BatchResult, discover, run_batch
from tapeid.report.pipeline import DEFAULT_STAGES, Settings, Stage, StageOutput, StageUnavailable, run_pipeline

__all__ = ["BatchResult", "DEFAULT_STAGES", "Settings", "Stage", "StageOutput", "StageUnavailable",
           "discover", "run_batch", "run_pipeline"]
