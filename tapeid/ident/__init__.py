"""Identification: the MIMO frequency response (Appendix B), the fitting engine and the identification job.

`identify` is the job (a dataset in; the FRF, the fitted plant with its structure, adequacy and
standard errors out, as an `Identification`). Every public name comes from here
(``from tapeid.ident import identify, DEFAULT_BAND_HZ``); the modules behind it are private.
`FrequencyResponse`/`estimate_frf` are the nonparametric estimate; the fitting engine
(`engine_problem`, `Selector`) is what `identify` and the diagnosis fit with; `FrequencyDomainFit`
and `TimeDomainFit` fit a chosen parameter list; `design_multisine` plans an excitation.
"""

from tapeid.ident._assessment import (
    MIN_SAMPLES,
    MIN_SPEED,
    SEVERITIES,
    USES,
    DataAssessment,
    Finding,
    RunAssessment,
    assess_dataset,
)
from tapeid.ident._engine import (
    SLOTS,
    EngineProblem,
    ProblemData,
    Solution,
    effect_value,
    engine_problem,
    neutral_value,
    plant_model_of,
)
from tapeid.ident._excitation import MultisineDesign, design_multisine, load_excitation
from tapeid.ident._features import Resonance, frf_resonance, resonance
from tapeid.ident._fit_frequency import OK_STATUSES, FrequencyDomainFit, inverse_fisher, whitening
from tapeid.ident._fit_result import (
    PARAMETER_ALIASES,
    TENSION_GAIN,
    FitParameter,
    FitResult,
    resolve_parameters,
    response_mode,
    tension_mode,
)
from tapeid.ident._fit_time import TimeDomainFit, TimeRecords
from tapeid.ident._frf import (
    CHI2_2_95,
    ESTIMATORS,
    FrequenciesDroppedWarning,
    FrequencyResponse,
    analyze_multisine,
    analyze_periodic,
    detect_transient,
    estimate_frf,
    estimate_frf_arrays,
    local_regression,
)
from tapeid.ident._identify import (
    DEFAULT_BAND_HZ,
    DirectBound,
    Identification,
    analysis_band,
    identify,
    leave_one_out,
    operating_point_of,
    slots_of,
)
from tapeid.ident._residuals import RESIDUAL_ALPHA, RESIDUAL_LAGS, ResidualTest, autocorrelation, independence, whiteness
from tapeid.ident._selection import (
    ADEQUACY_SIGMAS,
    CANDIDATE_SLOTS,
    COVARIANCE_FACTOR,
    Adequacy,
    SelectionResult,
    Selector,
    Trial,
)

__all__ = [
    "ADEQUACY_SIGMAS",
    "CANDIDATE_SLOTS",
    "CHI2_2_95",
    "ESTIMATORS",
    "COVARIANCE_FACTOR",
    "DEFAULT_BAND_HZ",
    "MIN_SAMPLES",
    "MIN_SPEED",
    "SEVERITIES",
    "USES",
    "OK_STATUSES",
    "PARAMETER_ALIASES",
    "RESIDUAL_ALPHA",
    "RESIDUAL_LAGS",
    "SLOTS",
    "TENSION_GAIN",
    "Adequacy",
    "EngineProblem",
    "FitParameter",
    "FitResult",
    "FrequenciesDroppedWarning",
    "FrequencyDomainFit",
    "FrequencyResponse",
    "DataAssessment",
    "DirectBound",
    "Finding",
    "Identification",
    "RunAssessment",
    "analysis_band",
    "assess_dataset",
    "MultisineDesign",
    "ProblemData",
    "ResidualTest",
    "Resonance",
    "SelectionResult",
    "Selector",
    "Solution",
    "TimeDomainFit",
    "TimeRecords",
    "Trial",
    "analyze_multisine",
    "analyze_periodic",
    "autocorrelation",
    "design_multisine",
    "detect_transient",
    "effect_value",
    "engine_problem",
    "estimate_frf",
    "estimate_frf_arrays",
    "frf_resonance",
    "identify",
    "independence",
    "inverse_fisher",
    "leave_one_out",
    "load_excitation",
    "local_regression",
    "neutral_value",
    "operating_point_of",
    "plant_model_of",
    "resolve_parameters",
    "resonance",
    "response_mode",
    "slots_of",
    "tension_mode",
    "whiteness",
    "whitening",
]
