"""The one CasADi model of the transport and what is built directly from it.

Data flow: `PlantParameters` + effects -> `TransportModel` (CasADi functions) -> `linearise` /
`Simulator`.
"""

from tapeid.model.linearize import (
    LinearModel,
    closed_form_reduced,
    decoupling_matrix,
    linearise,
    reduce_to_paper_state,
    transfer_matrix,
    trim,
)
from tapeid.model.parameters import PARAMETER_SPECS, OperatingPoint, ParameterSpec, PlantParameters
from tapeid.model.physics import (
    INPUT_NAMES,
    NOMINAL_PARAMETERS,
    OUTPUT_NAMES,
    STATE_NAMES,
    BuildContext,
    Effect,
    EffectParameter,
    TransportModel,
)
from tapeid.model.simulate import SimulationResult, Simulator, simulate_reference

__all__ = [
    "BuildContext", "Effect", "EffectParameter", "INPUT_NAMES", "LinearModel", "NOMINAL_PARAMETERS",
    "OUTPUT_NAMES", "OperatingPoint", "PARAMETER_SPECS", "ParameterSpec", "PlantParameters",
    "STATE_NAMES", "SimulationResult", "Simulator", "TransportModel", "closed_form_reduced",
    "decoupling_matrix", "linearise", "reduce_to_paper_state", "simulate_reference",
    "transfer_matrix", "trim",
]
