"""Regenerate the shipped datasets bit for bit from fixed seeds.

    python datasets/make.py                 # all of them, next to this file
    python datasets/make.py paper-fig4      # one

Each dataset is the virtual lab (`tapeid.lab._experiments`) running ``design/paper.toml`` on the
plant below; its ``[truth]`` table records the effects, their parameters, the seed, the noise
levels and the tension-sensor gain. The same seed, the same tapeid and the same CasADi give the
same files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tapeid.artefacts import write_dataset_folder
from tapeid.control import load_design
from tapeid.lab import DATASET_DIGITS, PAPER_FIG4_EFFECTS, Lab, noise_injection, startup, stderr_progress

HERE = Path(__file__).resolve().parent
DESIGN = HERE.parent / "design" / "paper.toml"

#: The run-time plant of the paper's Fig. 4 and its sensor gain: see tapeid/lab/_calibration.py
#: for the effects chosen and why. The sensor gain is design/paper.toml's (the one that puts
#: C_ten's crossover at 113 rad/s on that plant).
PAPER_FIG4_SENSOR_GAIN = None
#: Loop-gain factors (velocity, tension) of the noise-injection runs, Appendix B's lowered gains.
#: The nominal plant (46 Hz resonance, not notched by C_ten) needs the tension gain much lower.
PAPER_FIG4_NOISE_GAINS = (0.5, 0.5)
NOMINAL_NOISE_GAINS = (0.5, 0.03)
#: Start-up radii (r1, r2) [m]: mid-pack, reel 1 nearly full, reel 1 nearly empty (r1^2 + r2^2
#: as at 13/19 mm, eq. (32)).
STARTUP_RADII = ((0.013, 0.019), (0.020, 0.0114), (0.0115, 0.01995))

SEEDS = {"nominal-noise": 1, "paper-fig4": 2, "paper-startup": 3}


def make(name: str, root: Path = HERE) -> Path:
    """Write dataset ``name`` (one of `SEEDS`) under ``root``."""
    design = load_design(DESIGN)
    out = root / name
    if name == "nominal-noise":
        lab = Lab.create(design, (), sensor_gain=PAPER_FIG4_SENSOR_GAIN)
        res = noise_injection(lab, gain_scale=NOMINAL_NOISE_GAINS, seed=SEEDS[name], name=name,
                              progress=stderr_progress)
    elif name == "paper-fig4":
        lab = Lab.create(design, PAPER_FIG4_EFFECTS, sensor_gain=PAPER_FIG4_SENSOR_GAIN)
        res = noise_injection(lab, gain_scale=PAPER_FIG4_NOISE_GAINS, seed=SEEDS[name], name=name,
                              progress=stderr_progress)
    elif name == "paper-startup":
        lab = Lab.create(design, PAPER_FIG4_EFFECTS, sensor_gain=PAPER_FIG4_SENSOR_GAIN)
        res = startup(lab, radii=STARTUP_RADII, duration_s=1.0, seed=SEEDS[name], name=name,
                      progress=stderr_progress)
    else:
        raise SystemExit(f"unknown dataset {name!r}; known: {', '.join(SEEDS)}")
    path = write_dataset_folder(res.dataset, out, overwrite=True, digits=DATASET_DIGITS)
    print(res.summary())
    if not res.ok:
        print(f"warning: {name} holds tape events", file=sys.stderr)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(SEEDS), help=f"datasets to make (default all: {', '.join(SEEDS)})")
    parser.add_argument("--root", type=Path, default=HERE, help="folder to write them in (default: datasets/)")
    args = parser.parse_args(argv)
    for name in args.names:
        print(f"wrote {make(name, args.root)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
