"""The one CasADi model of the transport and what is built directly from it.

Data flow: `PlantParameters` + effects -> `TransportModel` (CasADi functions) -> `linearise` /
`Simulator` / `PlantModel` (the fitted plant as the sampled data see it). `DEFAULT_OPERATING_POINT`
is the paper's operating point, the default of every command, experiment and report.
"""

from types import MappingProxyType

from tapeid.lazy import first_use
from tapeid.model._codegen import compiled
from tapeid.model._effects import (
    EFFECTS,
    EffectRow,
    LibraryEffect,
    ReelEccentricity,
    air_compliance_steady,
    air_reference_K_eff,
    air_spring_constant,
    build_effects,
    describe_effects,
    make_effects,
    min_substeps,
    parse_effect_option,
    reported_parameters,
)
from tapeid.model._faults import GuideStiction
from tapeid.model._ipopt import OK_STATUSES, IpoptSolver, interruptible, ipopt_solver
from tapeid.model._linearize import (
    LinearModel,
    closed_form_reduced,
    decoupling_matrix,
    linearise,
    reduce_to_paper_state,
    transfer_matrix,
    trim,
)
from tapeid.model._parameters import DEFAULT_OPERATING_POINT, PARAMETER_SPECS, OperatingPoint, ParameterSpec, PlantParameters
from tapeid.model._physics import (
    INPUT_NAMES,
    NOMINAL_PARAMETERS,
    OUTPUT_NAMES,
    STATE_NAMES,
    BuildContext,
    Effect,
    EffectParameter,
    TransportModel,
)
from tapeid.model._simulate import SimulationResult, Simulator, rk4, simulate_reference

#: The names of the modules that need scipy (linalg, optimize), loaded on their first use so that
#: the light uses of the model (its parameters, effects and the CasADi functions) do not pay for it.
_ON_FIRST_USE = MappingProxyType({
    "PlantModel": "_plant_model", "output_reaching_states": "_plant_model",
    "balancing": "_sampled", "delay_line_state_space": "_sampled", "hold_factor": "_sampled", "reference_response": "_sampled",
    "response_on_grid": "_sampled", "response_parts": "_sampled", "response_polynomials": "_sampled",
    "sampled_frequency_response": "_sampled", "sampled_response": "_sampled", "squarings_for": "_sampled",
    "zoh_sample": "_sampled",
    "ChannelAtMode": "_summary", "ModelSummary": "_summary", "describe": "_summary", "tension_pole": "_summary",
    "simulated_frequency_response": "_sweep",
})

__getattr__ = first_use(__name__, _ON_FIRST_USE)

__all__ = [
    "DEFAULT_OPERATING_POINT",
    "EFFECTS",
    "INPUT_NAMES",
    "NOMINAL_PARAMETERS",
    "OK_STATUSES",
    "OUTPUT_NAMES",
    "PARAMETER_SPECS",
    "STATE_NAMES",
    "BuildContext",
    "ChannelAtMode",
    "Effect",
    "EffectParameter",
    "EffectRow",
    "GuideStiction",
    "IpoptSolver",
    "LibraryEffect",
    "LinearModel",
    "ModelSummary",
    "OperatingPoint",
    "ParameterSpec",
    "PlantModel",
    "PlantParameters",
    "ReelEccentricity",
    "SimulationResult",
    "Simulator",
    "TransportModel",
    "air_compliance_steady",
    "air_reference_K_eff",
    "air_spring_constant",
    "balancing",
    "build_effects",
    "closed_form_reduced",
    "compiled",
    "decoupling_matrix",
    "delay_line_state_space",
    "describe",
    "describe_effects",
    "hold_factor",
    "interruptible",
    "ipopt_solver",
    "linearise",
    "make_effects",
    "min_substeps",
    "output_reaching_states",
    "parse_effect_option",
    "reduce_to_paper_state",
    "reference_response",
    "reported_parameters",
    "response_on_grid",
    "response_parts",
    "response_polynomials",
    "rk4",
    "sampled_frequency_response",
    "sampled_response",
    "simulate_reference",
    "simulated_frequency_response",
    "squarings_for",
    "tension_pole",
    "transfer_matrix",
    "trim",
    "zoh_sample",
]
