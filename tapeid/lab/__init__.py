"""The virtual lab: the paper's controller closing the loop on the one transport model, with the
unmodelled effects and measurement realism, running the paper's experiments into datasets.

`Lab` is the closed loop on a plant (``Lab.create(design, effects)``); the experiments
(`noise_injection`, `startup`, `steady`, `multisine`, the set-point `steps` of `design_steps`,
ARC's `arc_steady`, the faults' `fault`) run on it. `PAPER_FIG4_EFFECTS` is the calibrated plant of the paper's Fig. 4.
"""

from tapeid.lab._arc_experiments import *
from tapeid.lab._arc_setting import *
from tapeid.lab._calibration import *
from tapeid.lab._closedloop import *
from tapeid.lab._experiments import *
from tapeid.lab._faults import *
from tapeid.lab._measurement import *
from tapeid.lab._steps import *

__all__ = [s for s in dir() if not s.startswith("_")]
