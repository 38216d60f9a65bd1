"""The structure-selection set: datasets with known structure, made by the lab and by generator2.

Used by tests/test_selection.py (the accuracy the fitting engine must reach) and by
benchmarks/bench_identify.py (the table). Each case draws a structure — none, one or two of the
effects the frequency response can express — its magnitudes, an operating point and a seed;
`make_case` writes its dataset (no [truth] table reaches `identify`: the truth stays here) and
`score` compares an `Identification` with it.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tapeid.artefacts import write_dataset_folder
from tapeid.control import load_design
from tapeid.data import load_dataset, write_dataset
from tapeid.ident import identify
from tapeid.lab import DATASET_DIGITS, Lab, noise_injection
from tapeid.model import PlantParameters, air_spring_constant

try:  # tests/ on the path (pytest) or the repository root (benchmarks)
    import generator2_files
except ImportError:  # pragma: no cover
    from tests import generator2_files

ROOT = Path(__file__).resolve().parents[1]
#: Effects the structure selection can find, with the magnitudes the cases draw from.
RANGES = {
    "transport_delay": {"tau": (1.5e-3, 6e-3)},
    "measurement_delay": {"tau": (1.5e-3, 6e-3)},
    "sensor_lag": {"tau": (2e-3, 8e-3)},
    "amplifier_lag": {"tau": (1.5e-3, 5e-3)},
    "torque_mismatch": {"ratio": (0.85, 0.93)},
}
#: Operating points (speed [m/s], tension [N]).
POINTS = ((5.0, 0.28), (3.0, 0.2))
#: Tolerances of the must-show: K 2 %, delays 0.5 ms, lags 15 %, the torque ratio 2 %.
TOLERANCE = {"K": ("rel", 0.02), "transport_delay": ("abs", 0.5e-3), "measurement_delay": ("abs", 0.5e-3),
             "sensor_lag": ("rel", 0.15), "amplifier_lag": ("rel", 0.15), "torque_mismatch": ("rel", 0.02)}
#: The slot reported for each effect's parameter.
REPORTED = {"transport_delay": "tau", "measurement_delay": "measurement_delay.tau", "sensor_lag": "sensor_lag.tau",
            "amplifier_lag": "amplifier_lag.tau", "torque_mismatch": "torque_mismatch.ratio"}
#: Lowered loop gains of the lab's noise-injection runs (as the blind check: the stiff nominal
#: plant with lags and delays does not tolerate the design's full tension gain).
NOISE_GAINS = (0.5, 0.03)


@dataclass(frozen=True)
class Case:
    generator: str
    seed: int
    effects: dict
    speed: float
    tension: float
    K_eff: float | None = None
    label: str = field(default="")

    @property
    def structure(self) -> frozenset:
        return frozenset(self.effects)


def draw_cases(n: int, seed: int, generators=("lab", "generator2"), lab_effects=None, g2_effects=None) -> list[Case]:
    """``n`` cases alternating between the generators, each with none (1 in 5), one (2 in 5) or two
    (2 in 5) effects, a magnitude uniform in `RANGES`, an operating point of `POINTS`, and air
    entrainment (a softer K) in half of them."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        gen = generators[i % len(generators)]
        names = list(lab_effects if gen == "lab" and lab_effects else g2_effects if gen != "lab" and g2_effects
                     else RANGES)
        size = int(rng.choice([0, 1, 1, 2, 2]))
        chosen = sorted(rng.choice(names, size=size, replace=False).tolist()) if size else []
        effects = {}
        for name in chosen:
            params = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES[name].items()}
            if name == "torque_mismatch" and rng.uniform() < 0.5:
                params["ratio"] = 2.0 - params["ratio"]
            effects[name] = params
        speed, tension = POINTS[int(rng.integers(len(POINTS)))]
        K_eff = float(rng.uniform(500.0, 1300.0)) if rng.uniform() < 0.5 else None
        out.append(Case(gen, int(rng.integers(1, 2**31)), effects, speed, tension, K_eff,
                        f"{gen}-{i:02d}"))
    return out


def true_K(case: Case, plant: PlantParameters | None = None) -> float:
    """The spring constant the small-signal response has at the case's operating point."""
    plant = plant or PlantParameters()
    if case.K_eff is None:
        return plant.K
    if case.generator == "lab":  # K_eff is defined at 5 m/s, 0.28 N (tapeid.model._effects)
        return air_spring_constant(plant.K, case.K_eff, case.speed, case.tension)
    return case.K_eff  # generator2 refers its film law to the dataset's operating point


def make_case(case: Case, path: Path) -> Path:
    """Write the case's dataset to ``path`` (20 noise-injection runs of 1024 samples at 500 Hz)."""
    effects = dict(case.effects)
    if case.generator == "lab":
        options = [f"{name}:" + ",".join(f"{k}={v!r}" for k, v in params.items()) for name, params in effects.items()]
        if case.K_eff is not None:
            options.append(f"air_entrainment:K_eff={case.K_eff!r},tau_air=0.5")
        lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), options)
        tmp = Path(tempfile.mkdtemp(prefix="tapeid-sel-"))
        try:
            res = noise_injection(lab, seed=case.seed, gain_scale=NOISE_GAINS, speed=case.speed, tension=case.tension,
                                  name=case.label)
            write_dataset_folder(res.dataset, tmp / "d", digits=DATASET_DIGITS)
            ds = load_dataset(tmp / "d")
            runs = [({"file": f"run-{k:02d}.csv", "kind": r.kind, "r1": r.r1, "r2": r.r2},
                     {"t": np.asarray(r.t), **{c: np.asarray(v) for c, v in r.signals.items()}})
                    for k, r in enumerate(ds.runs)]
            write_dataset(path, case.label, ds.sample_rate_hz, runs, ds.plant_table, ds.operating_point, None,
                          "structure-selection case (virtual lab)", overwrite=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    else:
        if case.K_eff is not None:
            effects["air_entrainment"] = {"K_eff": case.K_eff}
        generator2_files.make_dataset(path, effects or None, case.seed, name=case.label, speed=case.speed,
                                tension=case.tension)
    return path


@dataclass(frozen=True)
class Score:
    case: Case
    found: frozenset
    structure_ok: bool
    errors: dict  # name -> (error, tolerance, ok)
    adequate: bool
    chi2_ratio: float
    seconds: float

    @property
    def ok(self) -> bool:
        return self.structure_ok and all(ok for _, _, ok in self.errors.values())


def score(case: Case, ident, seconds: float = 0.0) -> Score:
    found = frozenset(ident.structure)
    p = ident.fit.params
    errors = {}
    K = true_K(case)
    errors["K"] = ((p["K"] - K) / K, TOLERANCE["K"][1], abs(p["K"] - K) <= TOLERANCE["K"][1] * K)
    for name, params in case.effects.items():
        value = next(iter(params.values()))
        got = p.get(REPORTED[name])
        kind, tol = TOLERANCE[name]
        if got is None:
            errors[name] = (math.inf, tol, False)
            continue
        err = (got - value) / value if kind == "rel" else got - value
        errors[name] = (err, tol, abs(err) <= tol)
    return Score(case, found, found == case.structure, errors, ident.adequate, ident.adequacy.ratio, seconds)


@dataclass(frozen=True)
class Trials:
    """What the tests read of a case's `Identification` besides its `Score`: its dataset's name and
    its selection's trials (an `Identification` itself does not pickle, and `run_case` runs in a
    worker process)."""
    dataset: str
    selection: tuple


def run_case(case: Case) -> tuple[Score, Trials]:
    """The case's dataset written to a temporary folder and identified without the jackknife, as
    ``tapeid identify`` does: its score and its trials (`Trials`). Self-contained, for a worker process."""
    with tempfile.TemporaryDirectory() as tmp:
        path = make_case(case, Path(tmp) / case.label)
        t0 = time.perf_counter()
        res = identify(path, jackknife=False)
        seconds = time.perf_counter() - t0
    return score(case, res, seconds), Trials(res.dataset, tuple(res.selection))


def table(scores) -> str:
    lines = [f"{'case':<16}{'point':>10}  {'truth':<40}{'found':<40}{'K err':>8}{'2V/nu':>7}  ok"]
    for s in scores:
        c = s.case
        truth = "+".join(sorted(c.structure)) or "none"
        found = "+".join(sorted(s.found)) or "none"
        errs = " ".join(f"{k}:{e:+.3g}" for k, (e, _, _) in s.errors.items() if k != "K")
        lines.append(f"{c.label:<16}{c.speed:>5g}/{c.tension:<4g}  {truth:<40}{found:<40}{s.errors['K'][0]:>+8.4f}"
                     f"{s.chi2_ratio:>7.3f}  {'ok' if s.ok else 'WRONG'} {errs}")
    n_ok = sum(s.structure_ok for s in scores)
    n_all = sum(s.ok for s in scores)
    lines.append(f"right structure {n_ok}/{len(scores)}, structure and parameters within tolerance "
                 f"{n_all}/{len(scores)}; adequate {sum(s.adequate for s in scores)}/{len(scores)}")
    return "\n".join(lines)
