"""Controller auto-tuning: the paper's loop structure re-tuned against margin goals.

`tune` is the run (a `TuneSpec` and a `PlantSet` in, a `TuneResult` out): ``spec = load_spec(path)``,
``plants = plant_set_for(spec, load_fit(fit_json))``, ``tune(spec, plants)``. Layers, bottom to
top: the spec (tuning specs as TOML), the tunable structure of a design, the plant set (the fitted
plant at several reel radii, sampled with its delay), the loop responses (one loop broken and the
other closed, eq. (21)), `verify` (margins independent of the optimisers), the NLP (CasADi/IPOPT),
the convex start (cvxpy/Clarabel), the tuner, and robust tuning over the fit's confidence region.
"""

from tapeid.tune._convex import *
from tapeid.tune._nlp import *
from tapeid.tune._plant import *
from tapeid.tune._robust import *
from tapeid.tune._spec import *
from tapeid.tune._structure import *
from tapeid.tune._tuner import *
from tapeid.tune._verify import *

__all__ = [s for s in dir() if not s.startswith("_")]
