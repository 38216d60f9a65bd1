"""The one CasADi model of the transport and what is built directly from it.

Data flow: `PlantParameters` + effects -> `TransportModel` (CasADi functions) -> `linearise` /
`Simulator` / `PlantModel` (the fitted plant as the sampled data see it). `DEFAULT_OPERATING_POINT`
is the paper's operating point, the default of every command, experiment and report.
"""

from tapeid.lazy import first_use as _first_use
from tapeid.model._codegen import *
from tapeid.model._effects import *
from tapeid.model._faults import *
from tapeid.model._ipopt import *
from tapeid.model._linearize import *
from tapeid.model._parameters import *
from tapeid.model._physics import *
from tapeid.model._simulate import *

#: The names of the modules that need scipy (linalg, optimize), loaded on their first use so that
#: the light uses of the model (its parameters, effects and the CasADi functions) do not pay for it.
__getattr__, _ON_FIRST_USE = _first_use(__name__, ("_plant_model", "_sampled", "_summary", "_sweep"))

__all__ = sorted([s for s in dir() if not s.startswith("_")] + list(_ON_FIRST_USE))
