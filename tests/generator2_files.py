"""generator2's datasets (`tapeid.generator2`) written to folders per ``shared/spec/dataset-format.md``
(tapeid-dataset/1), from the contract and not with tapeid's writer, so that the reader is tested on
files it did not write.

No ``[truth]`` table is written: the truth goes back to the caller only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tomli_w

from tapeid.generator2 import N_STEADY, simulate_dataset

FORMAT = "tapeid-dataset/1"


def write_dataset(path, name: str, sample_rate_hz: float, plant: dict, operating_point: dict,
                  runs: list[dict], notes: str = "") -> Path:
    """``runs``: list of ``{"kind", "columns": {name: 1-D array}}``; r1/r2 of the [[run]] entry are
    the first samples of the ``r1``/``r2`` columns. Returns the folder."""
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, run in enumerate(runs):
        cols = run["columns"]
        fname = f"run-{i:02d}.csv"
        names = list(cols)
        data = np.column_stack([np.asarray(cols[c], dtype=float) for c in names])
        with open(folder / fname, "w", newline="\n") as fh:
            fh.write(",".join(names) + "\n")
            for row in data:
                fh.write(",".join(repr(float(v)) for v in row) + "\n")
        entries.append({"file": fname, "kind": run["kind"],
                        "r1": float(cols["r1"][0]), "r2": float(cols["r2"][0])})
    doc = {"format": FORMAT, "name": name, "sample_rate_hz": float(sample_rate_hz)}
    if notes:
        doc["notes"] = notes
    doc["plant"] = {k: float(v) for k, v in plant.items()}
    doc["operating_point"] = {k: float(v) for k, v in operating_point.items()}
    doc["run"] = entries
    with open(folder / "dataset.toml", "wb") as fh:
        tomli_w.dump(doc, fh)
    return folder


def make_dataset(path, effects: dict[str, dict[str, float]] | None, seed: int, runs: int = 20,
                 steady: bool = False, name: str | None = None,
                 steady_samples: int = N_STEADY, speed: float | None = None, tension: float | None = None,
                 thickness: float | None = None, **options) -> dict:
    """Write the dataset of `simulate_dataset` (same arguments; ``options``: its keyword options,
    e.g. ``steps``, ``sample_rate_hz``, ``startups``, ``steady_speeds``) to ``path``; returns its truth."""
    made = simulate_dataset(effects, seed, runs, steady, name, steady_samples, speed, tension, thickness, **options)
    write_dataset(path, made["name"], made["sample_rate_hz"], made["plant"], made["operating_point"], made["runs"],
                  notes=made["notes"])
    return made["truth"]


def make_scenario(path, scenario: dict, seed: int, runs: int = 20, **kwargs) -> dict:
    """`make_dataset` of a `random_scenario` (its effects, operating point and tape); the truth."""
    return make_dataset(path, scenario["effects"], seed, runs=runs, speed=scenario["speed"],
                        tension=scenario["tension"], thickness=scenario["thickness"], **kwargs)
