"""The virtual lab: the paper's controller closing the loop on the one transport model, with the
unmodelled effects and measurement realism, running the paper's experiments into datasets.

`Lab` is the closed loop on a plant (``Lab.create(design, effects)``); the experiments
(`noise_injection`, `startup`, `steady`, `multisine`, ARC's `arc_steady`, the faults' `fault`)
run on it. `PAPER_FIG4_EFFECTS` is the calibrated plant of the paper's Fig. 4.
"""

from tapeid.lab._arc_experiments import (
    Ripple,
    RippleReduction,
    arc_steady,
    automatic,
    convergent_gains,
    reduction,
    ripple,
    startup_runs,
    steady_runs,
)
from tapeid.lab._arc_setting import (
    PhaseSearch,
    PhaseTrial,
    line_growth_rate,
    parse_arc,
    search_arc_phase,
    search_arc_phases,
    searched_arc,
)
from tapeid.lab._calibration import PAPER_ARC_EFFECTS, PAPER_FIG4_EFFECTS, PAPER_FIG4_OPERATING_POINT, calibrated_sensor_gain
from tapeid.lab._closedloop import LOG_NAMES, ClosedLoop, ClosedLoopResult
from tapeid.lab._experiments import (
    DATASET_DIGITS,
    EXPERIMENTS,
    ExperimentResult,
    Lab,
    describe_plant,
    lab_plant_model,
    multisine,
    noise_injection,
    startup,
    stderr_progress,
    steady,
)
from tapeid.lab._faults import (
    EVENT_COLUMNS,
    FAULTS,
    FaultEvent,
    FaultResult,
    check_fault,
    fault,
    fault_lab,
    init_tests,
    monitor_events,
    run_time,
)
from tapeid.lab._measurement import OVER_TENSION_N, NoiseLevels, TapeEvent, encoder_counts, tape_events

__all__ = [
    "DATASET_DIGITS",
    "EVENT_COLUMNS",
    "EXPERIMENTS",
    "FAULTS",
    "LOG_NAMES",
    "OVER_TENSION_N",
    "PAPER_ARC_EFFECTS",
    "PAPER_FIG4_EFFECTS",
    "PAPER_FIG4_OPERATING_POINT",
    "ClosedLoop",
    "ClosedLoopResult",
    "ExperimentResult",
    "FaultEvent",
    "FaultResult",
    "Lab",
    "NoiseLevels",
    "PhaseSearch",
    "PhaseTrial",
    "Ripple",
    "RippleReduction",
    "TapeEvent",
    "arc_steady",
    "automatic",
    "calibrated_sensor_gain",
    "check_fault",
    "convergent_gains",
    "describe_plant",
    "encoder_counts",
    "fault",
    "fault_lab",
    "init_tests",
    "lab_plant_model",
    "line_growth_rate",
    "monitor_events",
    "multisine",
    "noise_injection",
    "parse_arc",
    "reduction",
    "ripple",
    "run_time",
    "search_arc_phase",
    "search_arc_phases",
    "searched_arc",
    "startup",
    "startup_runs",
    "stderr_progress",
    "steady",
    "steady_runs",
    "tape_events",
]
