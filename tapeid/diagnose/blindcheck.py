"""The blind check: datasets with a randomly drawn effect (or none), diagnosed without their truth.

A generator (default: the virtual lab, `lab_generator`; the tests also use an independent one)
writes each case to a folder; the blind check strips any ``[truth]`` table from it (the truth
stays in this module's memory: the `Case` list), runs `tapeid.diagnose.diagnose` on what
remains and scores the answers: top-1 accuracy, the confusion matrix, the false-positive rate on
``none`` cases, the relative error of each fitted effect parameter, and the shrink.

A generator is a callable ``generate(path, effect, params, seed)`` writing a dataset folder at
``path`` with the effect ``effect`` (a library name or ``"none"``) at the reported parameters
``params`` (``{"tau": 0.006}``, ``{"reel": 2, "e": 3e-6}``, ...).
"""

from __future__ import annotations

import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

from tapeid.control.design import load_design
from tapeid.data import load_dataset, write_dataset
from tapeid.diagnose.report import diagnose
from tapeid.errors import ParameterError
from tapeid.lab.experiments import Lab, noise_injection

#: Magnitudes drawn (uniformly in each interval), stated in the report. Chosen to be clearly
#: present but physically modest (the paper's Fig. 4 effects are larger).
RANGES: Mapping[str, Mapping[str, tuple[float, float]]] = MappingProxyType({
    "transport_delay": {"tau": (0.003, 0.010)},
    "sensor_lag": {"tau": (0.003, 0.010)},
    "amplifier_lag": {"tau": (0.002, 0.006)},
    "air_entrainment": {"K_eff": (450.0, 1300.0)},
    "coulomb_friction": {"C": (1.0e-3, 4.0e-3)},
    "reel_eccentricity": {"e": (2e-6, 5e-6)},
    "torque_mismatch": {"ratio": (0.80, 0.92)},
})
CASES = ("none",) + tuple(RANGES)
#: Loop-gain factors (velocity, tension) of the lab's noise-injection runs.
NOISE_GAINS = (0.5, 0.03)

Generator = Callable[[Path, str, Mapping[str, float], int], object]


def draw_case(rng: np.random.Generator) -> tuple[str, dict]:
    """An effect drawn uniformly from ``none`` and the library, at a magnitude drawn from `RANGES`
    (eccentricity on reel 1 or 2; a torque ratio below 1 or mirrored above)."""
    name = CASES[int(rng.integers(len(CASES)))]
    if name == "none":
        return "none", {}
    params = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES[name].items()}
    if name == "reel_eccentricity":
        params = {"reel": int(rng.integers(1, 3)), "e": params["e"]}
    if name == "torque_mismatch" and rng.uniform() < 0.5:
        params["ratio"] = 2.0 - params["ratio"]
    return name, params


_TRUTH_HEADER = re.compile(r"^\s*\[+\s*truth\s*[\].]")
_HEADER = re.compile(r"^\s*\[")


def strip_truth(folder: Path) -> bool:
    """Remove every ``[truth...]`` table from ``folder/dataset.toml``; True when one was there."""
    path = Path(folder) / "dataset.toml"
    lines = path.read_text().splitlines(keepends=True)
    out, skipping, found = [], False, False
    for line in lines:
        if _TRUTH_HEADER.match(line):
            skipping = found = True
            continue
        if skipping and _HEADER.match(line):
            skipping = False
        if not skipping:
            out.append(line)
    if found:
        path.write_text("".join(out))
    return found


@dataclass(frozen=True)
class Case:
    """One blind case: the truth (kept here only) and the diagnosis' answer."""

    index: int
    seed: int
    truth: str
    truth_params: Mapping[str, float]
    best: str
    chain: tuple[str, ...]
    fitted: Mapping[str, float]
    param_errors: Mapping[str, float]
    shrink: float
    adequate: bool
    seconds: float

    @property
    def correct(self) -> bool:
        return self.best == self.truth

    def to_json(self) -> dict:
        return {"index": self.index, "seed": self.seed, "truth": self.truth, "truth_params": dict(self.truth_params),
                "best": self.best, "chain": list(self.chain), "fitted": dict(self.fitted),
                "param_errors": dict(self.param_errors), "shrink": self.shrink, "adequate": self.adequate,
                "correct": self.correct, "seconds": self.seconds}


@dataclass(frozen=True)
class BlindCheck:
    """Scores over the cases."""

    cases: tuple[Case, ...]
    generator: str
    ranges: Mapping = field(default_factory=lambda: {k: dict(v) for k, v in RANGES.items()})

    @property
    def accuracy(self) -> float:
        return sum(c.correct for c in self.cases) / len(self.cases) if self.cases else 0.0

    @property
    def false_positive_rate(self) -> float:
        """Fraction of ``none`` cases diagnosed as an effect (0 when there is none)."""
        nones = [c for c in self.cases if c.truth == "none"]
        return sum(c.best != "none" for c in nones) / len(nones) if nones else 0.0

    @property
    def confusion(self) -> dict[str, dict[str, int]]:
        labels = list(CASES)
        m = {t: {p: 0 for p in labels} for t in labels}
        for c in self.cases:
            m.setdefault(c.truth, {p: 0 for p in labels})
            m[c.truth][c.best] = m[c.truth].get(c.best, 0) + 1
        return m

    def parameter_errors(self) -> dict[str, dict[str, float]]:
        """Per effect and parameter: the largest and mean absolute relative error of correct answers."""
        out: dict[str, dict[str, list[float]]] = {}
        for c in self.cases:
            if c.correct:
                for k, v in c.param_errors.items():
                    out.setdefault(c.truth, {}).setdefault(k, []).append(abs(v))
        return {e: {k: {"max_abs_rel": float(max(v)), "mean_abs_rel": float(np.mean(v)), "n": len(v)}
                    for k, v in ps.items()} for e, ps in out.items()}

    def to_json(self) -> dict:
        shrinks = [c.shrink for c in self.cases if c.truth != "none" and c.correct]
        return {"generator": self.generator, "n_cases": len(self.cases), "accuracy": self.accuracy,
                "false_positive_rate_none": self.false_positive_rate, "confusion": self.confusion,
                "parameter_errors": self.parameter_errors(),
                "shrink": {"mean": float(np.mean(shrinks)) if shrinks else 0.0,
                           "min": float(np.min(shrinks)) if shrinks else 0.0},
                "ranges": self.ranges, "cases": [c.to_json() for c in self.cases]}

    def summary(self) -> str:
        j = self.to_json()
        out = [f"blind check ({self.generator}): {len(self.cases)} cases, top-1 accuracy {self.accuracy:.1%}, "
               f"false positives on none {self.false_positive_rate:.1%}, mean shrink {j['shrink']['mean']:.3f}"]
        for c in self.cases:
            errs = ", ".join(f"{k} {v:+.1%}" for k, v in c.param_errors.items())
            out.append(f"  case {c.index:3d}: truth {c.truth:>18} -> {c.best:>18} {'ok ' if c.correct else 'BAD'} "
                       f"{errs} ({c.seconds:.1f} s)")
        for e, ps in j["parameter_errors"].items():
            for k, v in ps.items():
                out.append(f"  {e}.{k}: max |error| {v['max_abs_rel']:.1%}, mean {v['mean_abs_rel']:.1%} (n={v['n']})")
        return "\n".join(out)


def _errors(truth: str, tparams: Mapping, fitted: Mapping) -> dict[str, float]:
    out = {}
    for k, v in tparams.items():
        if k == "reel":
            continue
        if k in fitted and v:
            out[k] = float(fitted[k]) / float(v) - 1.0
    return out


def run_blindcheck(n_cases: int, seed: int = 0, generator: Generator | None = None, workdir: Path | None = None,
                   progress: Callable[[str], None] | None = None, keep: bool = False,
                   name: str | None = None) -> BlindCheck:
    """Generate, blind and diagnose ``n_cases`` datasets; score the answers.

    ``workdir``: where the datasets go (a temporary folder, removed afterwards unless ``keep``).
    """
    generator = generator or lab_generator
    rng = np.random.default_rng(seed)
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix="tapeid-blind-")) if own else Path(workdir)
    root.mkdir(parents=True, exist_ok=True)
    cases = []
    try:
        for i in range(int(n_cases)):
            effect, params = draw_case(rng)
            case_seed = int(rng.integers(1, 2**31 - 1))
            folder = root / f"case-{i:03d}"
            if folder.exists():
                shutil.rmtree(folder)
            if progress:
                progress(f"case {i + 1}/{n_cases}: generating")
            generator(folder, effect, dict(params), case_seed)
            strip_truth(folder)
            t0 = time.perf_counter()
            d = diagnose(load_dataset(folder))
            fitted = d.fitted(effect) if effect != "none" else {}
            j = d.to_json()
            shrink = next((s["shrink"] for s in j["chain"]["steps"] if s["effect"] == effect), 0.0)
            case = Case(i, case_seed, effect, dict(params), d.best, d.chain, fitted,
                        _errors(effect, params, fitted), float(shrink), d.adequacy.ok, time.perf_counter() - t0)
            cases.append(case)
            if progress:
                progress(f"case {i + 1}/{n_cases}: truth {effect} {params} -> {d.best} {dict(fitted)}")
    finally:
        if own and not keep:
            shutil.rmtree(root, ignore_errors=True)
    label = name or getattr(generator, "__name__", type(generator).__name__)
    return BlindCheck(tuple(cases), label)


def _lab_option(effect: str, params: Mapping[str, float]) -> list[str]:
    if effect == "none":
        return []
    if effect == "air_entrainment":
        params = dict(params, tau_air=0.5)
    return [effect + ":" + ",".join(f"{k}={v!r}" for k, v in params.items())]


def find_design(name: str = "paper.toml") -> Path:
    """``design/NAME`` in the current folder or in the source tree next to the package."""
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        candidate = base / "design" / name
        if candidate.is_file():
            return candidate
    raise ParameterError(f"design/{name} was found neither in the current folder nor next to the tapeid package; "
                         f"pass the design file (--design PATH)")


def lab_generator(path: Path, effect: str, params: Mapping[str, float], seed: int,
                  design: str | Path | None = None) -> None:
    """The virtual lab (`tapeid.lab`) running ``design`` (default `find_design`): 20 noise-injection
    runs and a steady run at 5 m/s."""
    design_file = Path(design) if design is not None else find_design()
    lab = Lab.create(load_design(design_file), _lab_option(effect, params))
    tmp = Path(tempfile.mkdtemp(prefix="tapeid-lab-"))
    try:
        # Appendix B's lowered loop gains, with the tension gain low enough for the stiff nominal
        # plant (as datasets/make.py does for nominal-noise)
        noise_injection(lab, seed=seed, gain_scale=NOISE_GAINS, output=tmp / "noise", name="noise")
        # steady running: the lab's `steady` experiment runs the full loop gains, which the stiff
        # nominal plant does not tolerate; a run with the lowered gains and a negligible injection
        # (0.1 % tension variation) is steady running for the diagnosis (logged without d)
        noise_injection(lab, seed=seed + 1, runs=2, samples=2048, tension_variation=1e-3, r1=0.016, r2=0.0165,
                        gain_scale=NOISE_GAINS, output=tmp / "steady", name="steady")
        a, b = load_dataset(tmp / "noise"), load_dataset(tmp / "steady")
        runs = []
        for k, run in enumerate(a.runs + b.runs[:1]):
            kind = run.kind if k < len(a.runs) else "steady"
            cols = {"t": np.asarray(run.t), **{c: np.asarray(v) for c, v in run.signals.items()
                                              if kind != "steady" or c not in ("d1", "d2")}}
            runs.append(({"file": f"run-{k:02d}.csv", "kind": kind, "r1": run.r1, "r2": run.r2}, cols))
        write_dataset(path, f"blind-{seed}", a.sample_rate_hz, runs, a.plant_table, a.operating_point, None,
                      "blind-check case (virtual lab)", overwrite=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


__all__ = ["BlindCheck", "CASES", "Case", "RANGES", "draw_case", "lab_generator", "run_blindcheck", "strip_truth"]
