"""A second data generator, independent of the rest of tapeid (issue 6 item 3), for the blind check.

Shares no code with the rest of ``tapeid`` (it imports only numpy and scipy): the paper's nonlinear
plant (eqs. 1-11, Table II) in numpy, integrated by a fixed-step Heun (explicit trapezoid) rule at
0.2 ms, 10 steps per 2 ms sample, vectorised across the runs (``_plant``); the effects of
``shared/spec/diagnosis.md`` implemented from their physics (``_effects``), and two effects the
library cannot express; a closed loop at 500 Hz with decoupling (eq. 19) and two PI loops,
uniform-coloured noise injection, a noisy 12-bit tension sensor and a 2048-count encoder
(``_experiment``). ``tapeid blindcheck --generator generator2`` diagnoses its datasets; the
tests write them from the dataset format contract (``tests/generator2_files.py``).

`simulate_dataset` makes a dataset: ``effects`` is ``None`` or ``{name: {param: value}}`` with the
spec's names and parameters, one or several combined, or the effects outside the library
(``load_cell_resonance``, ``idler_roller``); the operating point (default 5 m/s, 0.28 N) and the tape
thickness (default 10 um; K scales with it, E t w / L) go into its ``operating_point`` and ``plant``;
the truth is returned apart (``"truth"``), so a dataset made from it has no [truth] table.
`random_case` draws ``none`` or one of the seven effects of `RANGES` (neither ``measurement_delay``
nor the operating point); `random_scenario` draws a combination of 2-3 library effects
(`LIBRARY_RANGES`) or an effect outside the library (`OUTSIDE_RANGES`, alone or with one library
effect), and an operating point and tape (`OPERATING_RANGES`, `THICKNESSES`).

What the data can show: all noise runs of a dataset are at one operating point, so
``coulomb_friction`` only adds a constant torque (taken up by the integrators: invisible in the
FRFs, only in the steady-state commands) and the speed/tension dependence of ``air_entrainment``
is not exercised within a dataset (``K_eff`` is the spring constant at the dataset's operating
point, the film's law is referred to it).
"""

from ._plant import *
from ._simulate import *

__all__ = [s for s in dir() if not s.startswith("_")]
