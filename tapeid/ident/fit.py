"""Parametric fitting of the one CasADi transport model (issue 4 item 3).

`FrequencyDomainFit` (frequency-domain maximum likelihood on a `FrequencyResponse`) and
`TimeDomainFit` (output error over logged runs, single shooting on the `Simulator`), both by
IPOPT with exact CasADi derivatives; their outcome is a `FitResult` (values, standard errors from
the Fisher information, the model to rebuild, and the JSON contract of ``tapeid identify --json``).
"""

from tapeid.ident.fit_frequency import FrequencyDomainFit, whitening
from tapeid.ident.fit_result import PARAMETER_ALIASES, TENSION_GAIN, FitParameter, FitResult, resolve_parameters, tension_mode
from tapeid.ident.fit_time import TimeDomainFit

__all__ = ["PARAMETER_ALIASES", "FitParameter", "FitResult", "FrequencyDomainFit", "TENSION_GAIN", "TimeDomainFit",
           "resolve_parameters", "tension_mode", "whitening"]
