"""Sim-to-real gap diagnosis (``shared/spec/diagnosis.md``): where the nominal model misses, which
unmodelled effect of the library explains it, how far the gap shrinks, and a blind check.

`diagnose` is the job (a dataset in, a `Diagnosis` out); `run_blindcheck` measures it on datasets
with a known truth. Its steps, `where` the model misses and `which` effect explains it, come from
here too (``from tapeid.diagnose import where, which``); the modules behind them are private.
"""

from types import MappingProxyType

from tapeid.diagnose._adequacy import DataAdequacy, assess_data
from tapeid.diagnose._analysis import Analysis, analyse
from tapeid.diagnose._compare import Assessment, ModelSpec, assess
from tapeid.diagnose._evidence import Evidence, gather
from tapeid.diagnose._report import MISFIT_MEASURE, Diagnosis, diagnose
from tapeid.diagnose._residual import ResidualTests, residual_tests
from tapeid.diagnose._verdict import Verdict
from tapeid.diagnose._where import Gap, where
from tapeid.diagnose._which import WhichResult, which
from tapeid.lazy import first_use

#: The names of the blind check (which runs the lab) and of the figures (matplotlib), loaded on their first use so
#: that a diagnosis does not pay for them.
_ON_FIRST_USE = MappingProxyType({
    "BlindCheck": "_blindcheck", "Case": "_blindcheck", "DELAYS": "_blindcheck", "NOISE_GAINS": "_blindcheck",
    "OPERATING_RANGES": "_blindcheck", "OUTSIDE_RANGES": "_blindcheck", "PAPER_POINT": "_blindcheck",
    "RANGES": "_blindcheck", "THICKNESSES": "_blindcheck", "draw_case": "_blindcheck", "draw_scenario": "_blindcheck",
    "find_design": "_blindcheck", "generator2_scenario": "_blindcheck", "lab_generator": "_blindcheck",
    "lab_scenario": "_blindcheck", "nominal_scenario": "_blindcheck", "run_blindcheck": "_blindcheck",
    "blinded": "_blindcheck", "plot_channels": "_plots", "plot_residual_spectrum": "_plots", "plot_shrink": "_plots",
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
    "Analysis",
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
    "analyse",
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
    "where",
    "which",
]
