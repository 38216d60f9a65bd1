"""Controllers as data (``design/*.toml``), their prewarped discretisation, and their loops.

Pure numpy, scipy and python-control (no CasADi); the lab and the tuner sit above.
"""

from tapeid.control.design import (
    PHASES,
    ControllerDesign,
    Factor,
    FrictionBias,
    LoopDesign,
    RadiusSetting,
    Reference,
    Schedule,
    Section,
    computed_radii,
    design_from_dict,
    design_to_dict,
    design_toml,
    friction_bias_v,
    load_design,
    schedule_gains,
    schedule_phases,
    update_radii,
)
from tapeid.control.discretize import (
    Agreement,
    Biquad,
    DiscreteDesign,
    DiscreteLoop,
    NotchCentre,
    bilinear_section,
    compare,
    discretize,
    discretize_loop,
    notch_centres,
)
from tapeid.control.loops import (
    PAPER_TENSION_CROSSOVER_RAD_S,
    PAPER_TENSION_PM_DEG,
    ClosedLoopStability,
    LoopMargins,
    LoopResponse,
    LoopSet,
    SensorGainChoice,
    closed_loop_stability,
    default_grid,
    frozen_state_space,
    loop_margins,
    loop_responses,
    margins_from_response,
    plant_response,
    tension_sensor_gain_for_crossover,
    zoh_frequency_response,
    zoh_plant,
)

__all__ = [
    "Agreement", "Biquad", "ClosedLoopStability", "ControllerDesign", "DiscreteDesign", "DiscreteLoop",
    "Factor", "FrictionBias", "LoopDesign", "LoopMargins", "LoopResponse", "LoopSet", "NotchCentre",
    "PAPER_TENSION_CROSSOVER_RAD_S", "PAPER_TENSION_PM_DEG", "PHASES", "RadiusSetting", "Reference",
    "Schedule", "Section", "SensorGainChoice", "bilinear_section", "closed_loop_stability", "compare",
    "computed_radii", "default_grid", "design_from_dict", "design_to_dict", "design_toml", "discretize", "discretize_loop",
    "friction_bias_v", "frozen_state_space", "load_design", "loop_margins", "loop_responses", "margins_from_response",
    "notch_centres", "plant_response", "schedule_gains", "schedule_phases",
    "tension_sensor_gain_for_crossover", "update_radii", "zoh_frequency_response", "zoh_plant",
]
