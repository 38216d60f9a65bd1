"""Controllers as data (``design/*.toml``), their prewarped discretisation, their loops, and the
controller as it runs.

The design, its discretisation and its loops are numpy, scipy and python-control; the runtime (the
discrete controller, ARC and the fault monitor as CasADi functions) is what the lab closes the loop
with. The lab and the tuner sit above.
"""

from tapeid.control._design import *
from tapeid.control._discretize import *
from tapeid.control._loops import *
from tapeid.lazy import first_use as _first_use

#: The names of the modules that need CasADi or scipy.signal (the runtime, ARC, the fault monitor, the export),
#: loaded on their first use so that reading and discretising a design does not pay for them.
__getattr__, _ON_FIRST_USE = _first_use(__name__, ("_arc", "_ccode", "_export", "_faults", "_runtime"))

__all__ = sorted([s for s in dir() if not s.startswith("_")] + list(_ON_FIRST_USE))
