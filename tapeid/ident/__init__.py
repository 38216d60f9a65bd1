"""Identification: the MIMO frequency response (Appendix B), the fitting engine and the identification job.

`identify` is the job (a dataset in; the FRF, the fitted plant with its structure, adequacy and
standard errors out); `FrequencyResponse`/`estimate_frf` the nonparametric estimate; the fitting
engine (`engine_problem`, `Selector`) is what `identify` and the diagnosis fit with.
"""

from tapeid.ident.engine import EngineProblem, engine_problem
from tapeid.ident.fit_result import FitResult
from tapeid.ident.frf import (
    FrequenciesDroppedWarning,
    FrequencyResponse,
    estimate_frf,
    estimate_frf_arrays,
)
from tapeid.ident.identify import Identification, identify, write_identification
from tapeid.ident.selection import Adequacy, Selector, Trial

__all__ = [
    "Adequacy",
    "EngineProblem",
    "FitResult",
    "FrequenciesDroppedWarning",
    "FrequencyResponse",
    "Identification",
    "Selector",
    "Trial",
    "engine_problem",
    "estimate_frf",
    "estimate_frf_arrays",
    "identify",
    "write_identification",
]
