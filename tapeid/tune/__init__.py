"""Controller auto-tuning: the paper's loop structure re-tuned against margin goals.

`tune` is the run (a `TuneSpec` and a `PlantSet` in, a `TuneResult` out): ``spec = load_spec(path)``,
``plants = plant_set_for(spec, load_fit(fit_json))``, ``tune(spec, plants)``. Layers, bottom to
top: the spec (tuning specs as TOML), the tunable structure of a design, the plant set (the fitted
plant at several reel radii, sampled with its delay), the loop responses (one loop broken and the
other closed, eq. (21)), `verify` (margins independent of the optimisers), the NLP (CasADi/IPOPT),
the convex start (cvxpy/Clarabel), the tuner, and robust tuning over the fit's confidence region.
"""

from tapeid.tune._convex import ConvexResult, GainFloorConflict, convex_tune
from tapeid.tune._nlp import NLPSolution, TuningNLP, margin_disc
from tapeid.tune._plant import PlantSet, RadiusPlant, build_plant_set, load_fit, radii_for
from tapeid.tune._robust import (
    ConfidenceRegion,
    RegionTooWide,
    RobustResult,
    confidence_region,
    fit_at,
    members_at,
    region_draws,
    robust_tune,
)
from tapeid.tune._spec import OBJECTIVES, POSITIONS, LoopGoals, PlantCase, RadiusCase, TuneSpec, load_spec, spec_from_dict
from tapeid.tune._structure import TunableParameter, apply, current_value
from tapeid.tune._tuner import (
    InfeasibleSpecError,
    TuneResult,
    consistent_start,
    detuned_starts,
    objective_crossover,
    plant_set_for,
    tune,
    velocity_in_range,
)
from tapeid.tune._verify import (
    RadiusMargins,
    Verification,
    loop_functions,
    max_pole_radius,
    radius_margins,
    reference_margins,
    verify,
)

__all__ = [
    "OBJECTIVES",
    "POSITIONS",
    "ConfidenceRegion",
    "ConvexResult",
    "GainFloorConflict",
    "InfeasibleSpecError",
    "LoopGoals",
    "NLPSolution",
    "PlantCase",
    "PlantSet",
    "RadiusCase",
    "RadiusMargins",
    "RadiusPlant",
    "RegionTooWide",
    "RobustResult",
    "TunableParameter",
    "TuneResult",
    "TuneSpec",
    "TuningNLP",
    "Verification",
    "apply",
    "build_plant_set",
    "confidence_region",
    "consistent_start",
    "convex_tune",
    "current_value",
    "detuned_starts",
    "fit_at",
    "load_fit",
    "load_spec",
    "loop_functions",
    "margin_disc",
    "max_pole_radius",
    "members_at",
    "objective_crossover",
    "plant_set_for",
    "radii_for",
    "radius_margins",
    "reference_margins",
    "region_draws",
    "robust_tune",
    "spec_from_dict",
    "tune",
    "velocity_in_range",
    "verify",
]
