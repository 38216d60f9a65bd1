"""The virtual lab: the paper's controller closing the loop on the one transport model, with the
unmodelled effects and measurement realism, running the paper's experiments into datasets."""

from tapeid.lab.closedloop import LOG_NAMES, ClosedLoop, ClosedLoopResult
from tapeid.lab.experiments import EXPERIMENTS, ExperimentResult, Lab, noise_injection, startup, steady
from tapeid.lab.measurement import OVER_TENSION_N, NoiseLevels, TapeEvent, encoder_counts, tape_events

__all__ = [
    "ClosedLoop", "ClosedLoopResult", "EXPERIMENTS", "ExperimentResult", "LOG_NAMES", "Lab", "NoiseLevels",
    "OVER_TENSION_N", "TapeEvent", "encoder_counts", "noise_injection", "startup", "steady", "tape_events",
]
