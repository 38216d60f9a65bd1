"""The consistency set: the shipped datasets, lab and generator2 datasets, and one of each defect.

Used by tests/test_consistency.py (identify, diagnose and report must agree on every one). Each
builder writes a small dataset (8 noise runs of 1024 samples at 500 Hz) to a folder; `build_all`
writes them all and returns ``{label: folder}``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from generator2_files import write_dataset as g2_write

from tapeid import generator2
from tapeid.artefacts import write_dataset_folder
from tapeid.control import load_design
from tapeid.generator2 import _experiment as g2_experiment  # one motor at a time: its injection is replaced
from tapeid.lab import DATASET_DIGITS, Lab, noise_injection

ROOT = Path(__file__).resolve().parents[1]
#: Noise runs per built dataset (small: the set is diagnosed three times over).
RUNS = 8
SHIPPED = ("nominal-noise", "paper-fig4", "paper-startup")
#: Lab datasets: (label, lab options).
LAB = (
    ("lab-none", []),
    ("lab-transport-delay", ["transport_delay:tau=0.004"]),
    ("lab-sensor-lag-air", ["sensor_lag:tau=0.005", "air_entrainment:K_eff=900.0,tau_air=0.5"]),
    ("lab-amplifier-lag", ["amplifier_lag:tau=0.003"]),
    ("lab-torque-mismatch", ["torque_mismatch:ratio=0.9"]),
    ("lab-measurement-delay", ["measurement_delay:tau=0.003"]),
)
#: generator2 datasets: (label, effects, seed).
GENERATOR2 = (
    ("g2-none", None, 11),
    ("g2-measurement-delay", {"measurement_delay": {"tau": 0.004}}, 12),
    ("g2-sensor-lag", {"sensor_lag": {"tau": 0.006}}, 13),
    ("g2-delay-air", {"transport_delay": {"tau": 0.003}, "air_entrainment": {"K_eff": 800.0}}, 14),
    ("g2-amplifier-lag", {"amplifier_lag": {"tau": 0.003}}, 15),
    ("g2-torque-mismatch", {"torque_mismatch": {"ratio": 1.08}}, 16),
)
#: The defects, each on a generator2 dataset: what every command must treat alike.
DEFECTS = ("one-motor-at-a-time", "no-d", "slack-run", "nan-run", "resonance")
#: A tension sensor calibrated 6 % high (issue 22, item 3: the effect every command must see alike).
SENSOR_GAIN: tuple = (("g2-sensor-gain", {"sensor_gain": {"gain": 1.06}}, 17),)


def lab_dataset(path: Path, label: str, options, seed: int = 3) -> Path:
    lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), options)
    res = noise_injection(lab, seed=seed, runs=RUNS, gain_scale=(0.5, 0.03), name=label)
    write_dataset_folder(res.dataset, path, digits=DATASET_DIGITS)
    return path


def _g2(effects, seed: int, **kw) -> dict:
    return generator2.simulate_dataset(effects, seed, runs=RUNS, **kw)


def _write(path: Path, made: dict, label: str) -> Path:
    g2_write(path, label, made["sample_rate_hz"], made["plant"], made["operating_point"], made["runs"],
             notes=made["notes"])
    return path


def g2_dataset(path: Path, label: str, effects, seed: int) -> Path:
    return _write(path, _g2(effects, seed), label)


def one_motor_at_a_time(path: Path) -> Path:
    """Noise injected into u1 in the even runs and into u2 in the odd ones (d of the other input 0)."""
    plain = g2_experiment.injection

    def one_at_a_time(rng, n, n_runs, fs=None):
        d = plain(rng, n, n_runs, fs)
        d[:, 1, 0::2] = 0.0
        d[:, 0, 1::2] = 0.0
        return d

    g2_experiment.injection = one_at_a_time
    try:
        made = _g2({"transport_delay": {"tau": 0.004}}, 21)
    finally:
        g2_experiment.injection = plain
    return _write(path, made, "one-motor-at-a-time")


def no_d(path: Path) -> Path:
    """The injected noise not logged (d1, d2 are optional in the format)."""
    made = _g2({"sensor_lag": {"tau": 0.005}}, 22)
    for run in made["runs"]:
        run["columns"] = {k: v for k, v in run["columns"].items() if k not in ("d1", "d2")}
    return _write(path, made, "no-d")


def slack_run(path: Path) -> Path:
    """One run of eight with 14 samples of slack tape (T = 0) over a load-cell resonance."""
    made = _g2({"load_cell_resonance": {"f_hz": 80.0, "zeta": 0.1}}, 23)
    T = np.array(made["runs"][3]["columns"]["T"], float)
    T[500:514] = 0.0
    made["runs"][3]["columns"]["T"] = T
    return _write(path, made, "slack-run")


def nan_run(path: Path) -> Path:
    """One run with a non-finite tension sample."""
    made = _g2(None, 24)
    T = np.array(made["runs"][2]["columns"]["T"], float)
    T[100] = np.nan
    made["runs"][2]["columns"]["T"] = T
    return _write(path, made, "nan-run")


def resonance(path: Path) -> Path:
    """A load-cell resonance at 90 Hz (outside the library: ``unexplained``)."""
    return _write(path, _g2({"load_cell_resonance": {"f_hz": 90.0, "zeta": 0.08}}, 25), "resonance")


#: Each defect's builder.
DEFECT_BUILDERS = dict(zip(DEFECTS, (one_motor_at_a_time, no_d, slack_run, nan_run, resonance)))
#: Every label of the set, in the order `build_all` writes them.
LABELS = (SHIPPED + tuple(label for label, _ in LAB) + tuple(label for label, _, _ in GENERATOR2 + SENSOR_GAIN)
          + DEFECTS)


def build(label: str, root: Path) -> Path:
    """The set's dataset ``label`` written to ``root / label``; its folder. Each dataset is its own
    (a seed of its own, nothing shared with the others), so they can be built in any order."""
    path = root / label
    if label in SHIPPED:
        return Path(shutil.copytree(ROOT / "datasets" / label, path))
    if label in DEFECT_BUILDERS:
        return DEFECT_BUILDERS[label](path)
    lab = dict(LAB)
    if label in lab:
        return lab_dataset(path, label, lab[label])
    effects, seed = {c[0]: c[1:] for c in GENERATOR2 + SENSOR_GAIN}[label]
    return g2_dataset(path, label, effects, seed)


def build_all(root: Path) -> dict[str, Path]:
    """Every dataset of the set under ``root``: ``{label: folder}``."""
    return {label: build(label, root) for label in LABELS}


if __name__ == "__main__":  # build the set into a folder: python tests/consistency_set.py DIR
    import sys

    where = Path(sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="tapeid-consistency-"))
    for k, v in build_all(where).items():
        print(k, v)
