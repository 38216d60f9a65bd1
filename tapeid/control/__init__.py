"""Controllers as data (``design/*.toml``), their prewarped discretisation, their loops, and the
controller as it runs.

The design, its discretisation and its loops are numpy, scipy and python-control; the runtime (the
discrete controller, ARC and the fault monitor as CasADi functions) is what the lab closes the loop
with. The lab and the tuner sit above.
"""

from types import MappingProxyType

from tapeid.control.design import (
    LOOPS,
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
    friction_bias_v,
    load_design,
    save_design,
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
    FROZEN_STATES,
    PAPER_TENSION_CROSSOVER_RAD_S,
    PAPER_TENSION_PM_DEG,
    ClosedLoopStability,
    LoopMargins,
    LoopResponse,
    LoopSet,
    SensorGainChoice,
    broken_loops,
    closed_loop_stability,
    default_grid,
    delay_line_state_space,
    frozen_state_space,
    loop_margins,
    loop_responses,
    margins_from_response,
    plant_response,
    sampled_closed_loop,
    sampled_frequency_response,
    tension_sensor_gain_for_crossover,
    zoh_frequency_response,
    zoh_plant,
    zoh_sample,
)
from tapeid.lazy import first_use

#: The names of the modules that need CasADi or scipy.signal (the runtime, ARC, the fault monitor, the export),
#: loaded on their first use so that reading and discretising a design does not pay for them.
_ON_FIRST_USE = MappingProxyType({
    "ARC_OFF": "arc", "ArcSettings": "arc", "PAPER_ARC": "arc", "arc_plant": "arc", "automatic_arc": "arc",
    "ReferenceController": "export", "c_header": "export", "export_design": "export", "json_text": "export",
    "ACTIONS": "faults", "InitReport": "faults", "InitTestSettings": "faults", "MonitorSettings": "faults",
    "check_name": "faults", "evaluate_init_tests": "faults", "fault_name": "faults", "observer_matrices": "faults",
    "ControllerRuntime": "runtime", "ENCODER_COUNTS": "runtime", "EXTRA_STATE_NAMES": "runtime", "SIGNAL_NAMES": "runtime",
    "raised_cosine": "runtime",
})

__getattr__ = first_use(__name__, _ON_FIRST_USE)

__all__ = [
    "ACTIONS", "ARC_OFF", "Agreement", "ArcSettings", "Biquad", "ClosedLoopStability", "ControllerDesign",
    "ControllerRuntime", "DiscreteDesign", "DiscreteLoop", "ENCODER_COUNTS", "EXTRA_STATE_NAMES", "FROZEN_STATES",
    "Factor", "FrictionBias", "InitReport", "InitTestSettings", "LOOPS", "LoopDesign", "LoopMargins", "LoopResponse",
    "LoopSet", "MonitorSettings", "NotchCentre", "PAPER_ARC", "PAPER_TENSION_CROSSOVER_RAD_S", "PAPER_TENSION_PM_DEG",
    "PHASES", "RadiusSetting", "Reference", "ReferenceController", "SIGNAL_NAMES", "Schedule", "Section",
    "SensorGainChoice", "arc_plant", "automatic_arc", "bilinear_section", "broken_loops", "c_header", "check_name",
    "closed_loop_stability", "compare", "computed_radii", "default_grid", "delay_line_state_space", "design_from_dict",
    "design_to_dict", "discretize", "discretize_loop", "evaluate_init_tests", "export_design", "fault_name",
    "friction_bias_v", "frozen_state_space", "json_text", "load_design", "loop_margins", "loop_responses",
    "margins_from_response", "notch_centres", "observer_matrices", "plant_response", "raised_cosine",
    "sampled_closed_loop", "sampled_frequency_response", "save_design", "schedule_gains", "schedule_phases",
    "tension_sensor_gain_for_crossover", "update_radii", "zoh_frequency_response", "zoh_plant", "zoh_sample",
]
