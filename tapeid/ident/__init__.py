"""Identification: the MIMO frequency response (Appendix B), the fitting engine and the identification job.

The job is `tapeid.ident.identify.identify` (a dataset in; the FRF, the fitted plant with its
structure, adequacy and standard errors out; the module and the function share a name, so the
function is not re-exported here, where it would hide its module); `FrequencyResponse`/
`estimate_frf` are the nonparametric estimate; the fitting engine (`engine_problem`, `Selector`)
is what `identify` and the diagnosis fit with.
"""

from tapeid.ident.engine import EngineProblem, engine_problem
from tapeid.ident.fit_result import FitResult
from tapeid.ident.frf import (
    FrequenciesDroppedWarning,
    FrequencyResponse,
    estimate_frf,
    estimate_frf_arrays,
)
from tapeid.ident.identify import Identification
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
]
