"""Identification: the MIMO frequency response (Appendix B), the fitting engine and the identification job.

`identify` is the job (a dataset in; the FRF, the fitted plant with its structure, adequacy and
standard errors out, as an `Identification`). Every public name comes from here
(``from tapeid.ident import identify, DEFAULT_BAND_HZ``); the modules behind it are private.
`FrequencyResponse`/`estimate_frf` are the nonparametric estimate; the fitting engine
(`engine_problem`, `Selector`) is what `identify` and the diagnosis fit with (a chosen parameter
list too: ``identify(..., parameters=[...])``); `design_multisine` plans an excitation.
"""

from tapeid.ident._assessment import *
from tapeid.ident._engine import *
from tapeid.ident._estimators import *
from tapeid.ident._excitation import *
from tapeid.ident._features import *
from tapeid.ident._fit_result import *
from tapeid.ident._frf import *
from tapeid.ident._identify import *
from tapeid.ident._lpm import *
from tapeid.ident._periodic import *
from tapeid.ident._residuals import *
from tapeid.ident._selection import *
from tapeid.ident._sensor import *
from tapeid.ident._summary import *

__all__ = [s for s in dir() if not s.startswith("_")]
