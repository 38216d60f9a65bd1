"""Sim-to-real gap diagnosis (``shared/spec/diagnosis.md``): where the nominal model misses, which
unmodelled effect of the library explains it, how far the gap shrinks, and a blind check.

`diagnose` is the job (a dataset in, a `Diagnosis` out); `run_blindcheck` measures it on datasets
with a known truth. The steps ``where`` and ``which`` are imported from their modules
(``from tapeid.diagnose.which import which``): their functions carry the modules' names.
"""

from types import MappingProxyType

from tapeid.diagnose.adequacy import DataAdequacy, assess_data
from tapeid.diagnose.compare import Assessment, ModelSpec, assess
from tapeid.diagnose.evidence import Evidence, gather
from tapeid.diagnose.report import MISFIT_MEASURE, Diagnosis, diagnose
from tapeid.diagnose.residual import ResidualTests, residual_tests
from tapeid.diagnose.verdict import Verdict
from tapeid.diagnose.where import Gap
from tapeid.diagnose.which import WhichResult
from tapeid.lazy import first_use

#: The names of the blind check (which runs the lab) and of the figures (matplotlib), loaded on their first use so
#: that a diagnosis does not pay for them.
_ON_FIRST_USE = MappingProxyType({
    "BlindCheck": "blindcheck", "Case": "blindcheck", "DELAYS": "blindcheck", "NOISE_GAINS": "blindcheck",
    "OPERATING_RANGES": "blindcheck", "OUTSIDE_RANGES": "blindcheck", "PAPER_POINT": "blindcheck",
    "RANGES": "blindcheck", "THICKNESSES": "blindcheck", "draw_case": "blindcheck", "draw_scenario": "blindcheck",
    "find_design": "blindcheck", "generator2_scenario": "blindcheck", "lab_generator": "blindcheck",
    "lab_scenario": "blindcheck", "nominal_scenario": "blindcheck", "run_blindcheck": "blindcheck",
    "blinded": "blindcheck", "plot_channels": "plots", "plot_residual_spectrum": "plots", "plot_shrink": "plots",
})

__getattr__ = first_use(__name__, _ON_FIRST_USE)

__all__ = [
    "DELAYS",
    "MISFIT_MEASURE",
    "NOISE_GAINS",
    "OPERATING_RANGES",
    "OUTSIDE_RANGES",
    "PAPER_POINT",
    "RANGES",
    "THICKNESSES",
    "Assessment",
    "BlindCheck",
    "Case",
    "DataAdequacy",
    "Diagnosis",
    "Evidence",
    "Gap",
    "ModelSpec",
    "ResidualTests",
    "Verdict",
    "WhichResult",
    "assess",
    "assess_data",
    "diagnose",
    "draw_case",
    "draw_scenario",
    "find_design",
    "gather",
    "generator2_scenario",
    "lab_generator",
    "lab_scenario",
    "nominal_scenario",
    "plot_channels",
    "plot_residual_spectrum",
    "plot_shrink",
    "residual_tests",
    "run_blindcheck",
    "blinded",
]
