"""Sim-to-real gap diagnosis (``shared/spec/diagnosis.md``): where the nominal model misses, which
unmodelled effect of the library explains it, how far the gap shrinks, and a blind check.

`diagnose` is the job (a dataset in, a `Diagnosis` out); `run_blindcheck` measures it on datasets
with a known truth. Its steps, `where` the model misses and `which` effect explains it, come from
here too (``from tapeid.diagnose import where, which``); the modules behind them are private.
"""

from tapeid.diagnose._adequacy import *
from tapeid.diagnose._analysis import *
from tapeid.diagnose._compare import *
from tapeid.diagnose._evidence import *
from tapeid.diagnose._report import *
from tapeid.diagnose._residual import *
from tapeid.diagnose._verdict import *
from tapeid.diagnose._where import *
from tapeid.diagnose._which import *
from tapeid.lazy import first_use as _first_use

#: The names of the blind check (which runs the lab) and of the figures (matplotlib), loaded on their first use so
#: that a diagnosis does not pay for them.
__getattr__, _ON_FIRST_USE = _first_use(__name__, ("_blindcheck", "_plots"))

__all__ = sorted([s for s in dir() if not s.startswith("_")] + list(_ON_FIRST_USE))
