"""The rig-artefact set (issue 23, "What it must show"): logs the way a test stand writes them.

Datasets from the virtual lab (`tapeid.lab`, the paper's controller with Appendix B's lowered loop
gains, or a stiffer one) and from the independent generator (`tapeid.generator2`, its own PI
loops, or stiffer ones), at 500 Hz and 1 kHz, with and without library effects, carrying the
artefacts of a real rig's logs, each alone and three or four at once. Each `RigCase` holds its
truth (the structure, the parameters, the runs every command must leave out, or a refusal);
`build` writes its dataset (no ``[truth]`` table reaches the commands), `run_commands` runs
``tapeid identify --json`` and ``tapeid diagnose --json`` on it as a user would (in this process)
and `score` says whether each command was right and whether they agree.

Used by tests/test_rig_set.py (a slice) and benchmarks/bench_rig_set.py (the whole set, the table).

Artefacts. Made in the simulation, where the controller sees them (generator2's module constants
are replaced for the one simulation, as tests/consistency_set.py replaces its injection): one motor
excited at a time, a 10-bit tension ADC, a 1024-count encoder, 4x the tension noise, 8 runs of 4 s,
mains hum, a slow drift and an offset of the tension sensor (generator2: in the loop; the lab: in
the logger only, added to the logged T), the controller (stiff). Made on the logged files: stamps
jittered by a PC clock, dropped samples (gaps), a repeated and an out-of-order stamp, no ``d``
columns, one slack run, one NaN sample, shuffled and extra columns, no ``V`` column, a ``[columns]``
table with a scale, every run in one CSV with a run column.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import io
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w
import tomllib
from generator2_files import write_dataset
from selection_set import REPORTED as SELECTION_REPORTED
from selection_set import TOLERANCE as SELECTION_TOLERANCE

from tapeid import generator2
from tapeid.cli import main as cli_main
from tapeid.control import load_design
from tapeid.generator2 import _experiment as g2_experiment  # its constants are replaced for one simulation
from tapeid.generator2 import _plant as g2_plant  # (its fine step, for the substeps of a 1 kHz loop)
from tapeid.generator2 import _simulate as g2_simulate  # (its run length)
from tapeid.lab import Lab, noise_injection
from tapeid.model import PlantParameters

ROOT = Path(__file__).resolve().parents[1]
#: Appendix B's lowered loop gains (velocity, tension) of the lab's noise injection (as the
#: selection set and the blind check), and a stiffer controller: twice the velocity gain and over
#: three times the tension gain.
PAPER_GAINS = (0.5, 0.03)
STIFF_GAINS = (1.0, 0.1)
#: generator2's PI gains multiplied by this in the stiff controller.
G2_STIFF = 3.0
#: The lab's default tension-sensor noise [N] (`noise_injection`'s own default).
LAB_SENSOR_STD = inspect.signature(noise_injection).parameters["tension_sensor_std"].default
#: Tolerances: the selection set's (K 2 %, delays 0.5 ms, lags 15 %, the torque ratio 2 %) and the
#: tension-sensor gain within 1 % (benchmarks/bench_sensor_gain.py's).
TOLERANCE = {**SELECTION_TOLERANCE, "sensor_gain": ("rel", 0.01)}
REPORTED = {**SELECTION_REPORTED, "sensor_gain": "sensor_gain.gain"}
#: The diagnosis's chain parameters are right within the blind check's tolerance (25 %).
DIAGNOSE_TOLERANCE = 0.25
GAPPED_RUNS = (3, 9, 15)
SLACK_RUN = 4
NAN_RUN = 2
HUM_MN = (3.0, 1.0)   # mN at the mains frequency and its third harmonic
DRIFT_MN = 8.0        # mN over a run (a ramp) plus a 0.2 Hz swing of half that
OFFSET_MN = 20.0      # mN (the load-cell calibration error)
EXTRA_COLUMNS = ("motor_temp_C", "I1_A", "I2_A")
#: The [columns] table of the mapped case: tapeid's names -> the file's (the tension in mN).
COLUMN_MAP = {"T": {"name": "tension_mN", "scale": 0.001}, "omega1": "w1", "omega2": "w2", "u1": "cmd_1"}


@dataclass(frozen=True)
class RigCase:
    """One dataset of the set and its truth.

    ``effects``: the library effects ``{name: {param: value}}`` (the structure `identify` must
    select; parameters as it reports them), ``artefacts``: names of `ARTEFACTS`, ``base``: the
    label of the case made by the same simulation without the clock artefacts (jitter, gaps,
    stamps), whose fit this one's is compared with (or "").
    """

    label: str
    generator: str            # "lab" | "generator2"
    rate_hz: float
    controller: str           # "paper" | "stiff" (generator2: its own PI loops, or 3x stiffer)
    effects: dict
    artefacts: tuple = ()
    seed: int = 1
    runs: int = 20
    base: str = ""

    @property
    def structure(self) -> frozenset:
        return frozenset(self.effects)

    @property
    def refused(self) -> bool:
        """A NaN sample in every run: no usable run is left, so every command refuses the dataset
        (the assessment's one message naming the runs)."""
        return "nan-every-run" in self.artefacts

    @property
    def excluded(self) -> tuple[str, ...]:
        """The runs every command must leave out (and say why)."""
        runs = {SLACK_RUN: "slack-run", NAN_RUN: "nan-run"}
        return tuple(f"run-{k:02d}.csv" for k, artefact in sorted(runs.items()) if artefact in self.artefacts)

    @property
    def n_runs(self) -> int:
        return 8 if "8x4s" in self.artefacts else self.runs


# ----------------------------------------------------------------------------- the artefacts

def _rng(case: RigCase, salt: int) -> np.random.Generator:
    return np.random.default_rng([case.seed, salt])


def _jitter(fraction: float):
    def edit(made: dict, case: RigCase) -> None:
        rng = _rng(case, 1)
        fs = made["sample_rate_hz"]
        for run in made["runs"]:
            t = np.asarray(run["columns"]["t"], float)
            run["columns"]["t"] = t + rng.uniform(-fraction, fraction, len(t)) / fs
    return edit


def _rows(made: dict, i: int, keep) -> None:
    cols = made["runs"][i]["columns"]
    for k, v in cols.items():
        cols[k] = np.asarray(v)[keep]


def _gaps(made: dict, case: RigCase) -> None:
    """Two samples lost in 3 of the runs, each at its own place (tests/test_dataset.py's)."""
    for i in GAPPED_RUNS:
        n = len(made["runs"][i]["columns"]["t"])
        k = 200 + 30 * i
        _rows(made, i, np.r_[0:k, k + 2:n])


def _stamps(made: dict, case: RigCase) -> None:
    """Run 2 logs sample 300 twice; run 5 logs samples 400 and 401 swapped."""
    n = len(made["runs"][2]["columns"]["t"])
    _rows(made, 2, np.r_[0:301, 300:n])
    n = len(made["runs"][5]["columns"]["t"])
    _rows(made, 5, np.r_[0:400, 401, 400, 402:n])


def _drop(*names):
    def edit(made: dict, case: RigCase) -> None:
        for run in made["runs"]:
            run["columns"] = {k: v for k, v in run["columns"].items() if k not in names}
    return edit


def _slack(made: dict, case: RigCase) -> None:
    """14 samples of slack tape (T = 0) in one run, as tests/consistency_set.py's slack run."""
    T = np.array(made["runs"][SLACK_RUN]["columns"]["T"], float)
    T[500:514] = 0.0
    made["runs"][SLACK_RUN]["columns"]["T"] = T


def _nan(made: dict, case: RigCase) -> None:
    """One NaN tension sample in one run: the assessment excludes that run, in every command."""
    T = np.array(made["runs"][NAN_RUN]["columns"]["T"], float)
    T[100] = np.nan
    made["runs"][NAN_RUN]["columns"]["T"] = T


def _nan_every_run(made: dict, case: RigCase) -> None:
    """A NaN tension sample in every run: nothing usable is left, and every command refuses."""
    for run in made["runs"]:
        T = np.array(run["columns"]["T"], float)
        T[100] = np.nan
        run["columns"]["T"] = T


def _adc_10bit(made: dict, case: RigCase) -> None:
    """The logged tension through a 10-bit converter over 0..1 N (the lab; generator2's loop has it)."""
    for run in made["runs"]:
        run["columns"]["T"] = np.round(np.asarray(run["columns"]["T"]) * 1024) / 1024


def _shuffle_extra(made: dict, case: RigCase) -> None:
    rng = _rng(case, 2)
    for run in made["runs"]:
        cols = dict(run["columns"])
        n = len(cols["t"])
        for name in EXTRA_COLUMNS:
            cols[name] = rng.normal(40.0 if name.startswith("motor") else 0.5, 1.0, n)
        order = rng.permutation(list(cols))
        run["columns"] = {k: cols[k] for k in order}


def _sensor_terms(kind: str, t: np.ndarray, duration: float) -> np.ndarray:
    """What a disturbed tension sensor adds [N] at times ``t`` [s]."""
    if kind.startswith("hum-"):
        f = float(kind[4:])
        return 1e-3 * (HUM_MN[0] * np.sin(2 * np.pi * f * t + 0.4) + HUM_MN[1] * np.sin(2 * np.pi * 3 * f * t + 1.1))
    if kind == "drift":
        return 1e-3 * DRIFT_MN * (t / duration + 0.5 * np.sin(2 * np.pi * 0.2 * t))
    if kind == "offset":
        return np.full_like(t, 1e-3 * OFFSET_MN)
    raise ValueError(kind)


def _logged_sensor(kind: str):
    """The lab: the disturbance in the logged tension only (a logger's own converter)."""
    def edit(made: dict, case: RigCase) -> None:
        rng = _rng(case, 3)
        for run in made["runs"]:
            t = np.asarray(run["columns"]["t"], float)
            shift = rng.uniform(0, 1.0)
            run["columns"]["T"] = np.asarray(run["columns"]["T"]) + _sensor_terms(kind, t + shift, t[-1] + 1.0)
    return edit


@dataclass(frozen=True)
class Artefact:
    """``g2``: generator2 constants replaced in the simulation; ``lab``: keyword arguments of the
    lab's `noise_injection`; ``post``: an edit of the simulated logs (``post_lab`` for the lab
    only); ``files``: an edit of the written folder. Where neither generator's simulation has
    it, the artefact is for the one that has it."""

    about: str
    g2: dict = field(default_factory=dict)
    lab: dict = field(default_factory=dict)
    post: object = None
    post_lab: object = None
    files: object = None
    generators: tuple = ("lab", "generator2")


def _columns_map(folder: Path) -> None:
    """Rename the mapped columns in every run file and write the [columns] table."""
    for p in sorted(folder.glob("run-*.csv")):
        head, *rows = p.read_text().splitlines()
        names = head.split(",")
        data = np.array([[float(x) for x in r.split(",")] for r in rows])
        for k, spec in COLUMN_MAP.items():
            j = names.index(k)
            if isinstance(spec, dict):
                names[j] = spec["name"]
                data[:, j] = data[:, j] / spec["scale"]
            else:
                names[j] = spec
        _write_csv(p, names, data)
    doc = tomllib.loads((folder / "dataset.toml").read_text())
    doc["columns"] = COLUMN_MAP
    (folder / "dataset.toml").write_text(tomli_w.dumps(doc))


def _one_file(folder: Path) -> None:
    """Every run in log.csv with a run-number column (the [[run]] tables lose their ``file``)."""
    doc = tomllib.loads((folder / "dataset.toml").read_text())
    names, blocks = None, []
    for i, entry in enumerate(doc["run"]):
        p = folder / entry.pop("file")
        head, *rows = p.read_text().splitlines()
        here = head.split(",")
        if names is None:
            names = ["run"] + here
        order = [here.index(n) for n in names[1:]]  # the first file's order (shuffled columns differ per run)
        blocks.append(np.array([[float(i)] + [float(r.split(",")[j]) for j in order] for r in rows]))
        p.unlink()
    _write_csv(folder / "log.csv", names, np.vstack(blocks), ints=("run",))
    doc = {"format": doc["format"], "name": doc["name"], "sample_rate_hz": doc["sample_rate_hz"],
           "file": "log.csv", "run_column": "run", **{k: v for k, v in doc.items()
                                                      if k not in ("format", "name", "sample_rate_hz")}}
    (folder / "dataset.toml").write_text(tomli_w.dumps(doc))


def _write_csv(path: Path, names, data: np.ndarray, ints=()) -> None:
    ints = {names.index(n) for n in ints}
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join(str(int(v)) if j in ints else repr(float(v)) for j, v in enumerate(row)) + "\n")


def _one_motor(plain):
    def one_at_a_time(rng, n, n_runs):  # u1 in the even runs, u2 in the odd ones
        d = plain(rng, n, n_runs)
        d[:, 1, 0::2] = 0.0
        d[:, 0, 1::2] = 0.0
        return d
    return one_at_a_time


def _g2_sensor(kind: str, plain):
    def disturbed(rng, n, n_runs):
        t = np.arange(n) / g2_experiment.FS
        return plain(rng, n, n_runs) + _sensor_terms(kind, t, n / g2_experiment.FS)[:, None]
    return disturbed


ARTEFACTS = {
    "jitter-2%": Artefact("stamps of a PC clock, off by up to 2 % of a sample", post=_jitter(0.02)),
    "jitter-10%": Artefact("stamps off by up to 10 % of a sample", post=_jitter(0.10)),
    "gaps": Artefact("2 samples dropped in 3 of the runs", post=_gaps),
    "stamps": Artefact("a repeated stamp (run 2) and two swapped (run 5)", post=_stamps),
    "one-motor": Artefact("noise injected into one motor at a time", g2={"injection": _one_motor},
                          generators=("generator2",)),
    "no-d": Artefact("the injection not logged", post=_drop("d1", "d2")),
    "slack-run": Artefact(f"one run with 14 samples of slack tape (run {SLACK_RUN})", post=_slack),
    "nan-run": Artefact(f"one NaN tension sample (run {NAN_RUN})", post=_nan),
    "nan-every-run": Artefact("a NaN tension sample in every run", post=_nan_every_run),
    "adc-10bit": Artefact("a 10-bit tension converter", g2={"ADC_STEP": 1.0 / 1024}, post_lab=_adc_10bit),
    "encoder-1024": Artefact("1024-count encoders", g2={"COUNTS": 1024}, generators=("generator2",)),
    "noise-4x": Artefact("4x the tension noise", g2={"SENSOR_WHITE": 4 * g2_experiment.SENSOR_WHITE},
                         lab={"tension_sensor_std": 4 * LAB_SENSOR_STD}),
    "8x4s": Artefact("8 runs of 4 s", lab={"samples": "4s"}, g2={"N_SAMPLES": "4s"}),
    "shuffled-extra": Artefact("columns in another order, 3 extra signals", post=_shuffle_extra),
    "no-V": Artefact("no V column", post=_drop("V")),
    "columns-map": Artefact("a [columns] table: other names, T in mN (scale 0.001)", files=_columns_map),
    "run-column": Artefact("every run in one CSV with a run column", files=_one_file),
    "hum-50": Artefact("50 Hz mains hum (3 mN) and 150 Hz (1 mN) on the tension sensor",
                       g2={"sensor_noise": lambda plain: _g2_sensor("hum-50", plain)}, post_lab=_logged_sensor("hum-50")),
    "hum-60": Artefact("60 Hz mains hum (3 mN) and 180 Hz (1 mN) on the tension sensor",
                       g2={"sensor_noise": lambda plain: _g2_sensor("hum-60", plain)}, post_lab=_logged_sensor("hum-60")),
    "drift": Artefact(f"a slow drift of the tension sensor ({DRIFT_MN:g} mN over a run)",
                      g2={"sensor_noise": lambda plain: _g2_sensor("drift", plain)}, post_lab=_logged_sensor("drift")),
    "offset": Artefact(f"a tension-sensor offset of {OFFSET_MN:g} mN",
                       g2={"sensor_noise": lambda plain: _g2_sensor("offset", plain)}, post_lab=_logged_sensor("offset")),
}
#: The artefacts that change only the clock of a log (its case is compared with its clean base).
CLOCK = ("jitter-2%", "jitter-10%", "gaps", "stamps")


# ----------------------------------------------------------------------------- the cases

def _case(label, generator, rate, controller, effects, artefacts=(), seed=1, base=""):
    return RigCase(label, generator, float(rate), controller, effects, tuple(artefacts), seed, base=base)


TD = {"transport_delay": {"tau": 0.003}}
LAG = {"sensor_lag": {"tau": 0.005}}
_L5 = {**TD, **LAG}
_L1K = {"amplifier_lag": {"tau": 0.003}}
_L5S = {"measurement_delay": {"tau": 0.003}}
_G5 = {"sensor_lag": {"tau": 0.005}}
_G1K = {"transport_delay": {"tau": 0.004}}
_G5S = {"torque_mismatch": {"ratio": 0.9}}

CASES: tuple[RigCase, ...] = (
    # the lab, 500 Hz, the paper's controller
    _case("L5", "lab", 500, "paper", _L5, seed=101),
    _case("L5-jitter10", "lab", 500, "paper", _L5, ["jitter-10%"], 101, base="L5"),
    _case("L5-gaps", "lab", 500, "paper", _L5, ["gaps"], 101, base="L5"),
    _case("L5-stamps", "lab", 500, "paper", _L5, ["stamps"], 101, base="L5"),
    _case("L5-drift", "lab", 500, "paper", _L5, ["drift"], 101),
    _case("L5-offset", "lab", 500, "paper", _L5, ["offset"], 101),
    _case("L5-adc10", "lab", 500, "paper", _L5, ["adc-10bit"], 101),
    _case("L5-noise4x", "lab", 500, "paper", _L5, ["noise-4x"], 102),
    _case("L5-8x4s", "lab", 500, "paper", _L5, ["8x4s"], 103),
    _case("L5n", "lab", 500, "paper", {}, seed=104),
    _case("L5n-hum50", "lab", 500, "paper", {}, ["hum-50"], 104),
    _case("L5-gain", "lab", 500, "paper", {**TD, "sensor_gain": {"gain": 1.05}}, seed=105),
    # the lab at 1 kHz, and a stiffer controller
    _case("L1k", "lab", 1000, "paper", _L1K, seed=111),
    _case("L1k-jitter2", "lab", 1000, "paper", _L1K, ["jitter-2%"], 111, base="L1k"),
    _case("L1k-map", "lab", 1000, "paper", _L1K, ["columns-map"], 111),
    _case("L5s", "lab", 500, "stiff", _L5S, seed=121),
    _case("L5s-nod", "lab", 500, "stiff", _L5S, ["no-d"], 121),
    # generator2, 500 Hz, its own PI loops
    _case("G5", "generator2", 500, "paper", _G5, seed=201),
    _case("G5-jitter10", "generator2", 500, "paper", _G5, ["jitter-10%"], 201, base="G5"),
    _case("G5-gaps", "generator2", 500, "paper", _G5, ["gaps"], 201, base="G5"),
    _case("G5-nod", "generator2", 500, "paper", _G5, ["no-d"], 201),
    _case("G5-slack", "generator2", 500, "paper", _G5, ["slack-run"], 201),
    _case("G5-nan", "generator2", 500, "paper", _G5, ["nan-run"], 201),
    _case("G5-nan-all", "generator2", 500, "paper", _G5, ["nan-every-run"], 201),
    _case("G5-onemotor", "generator2", 500, "paper", _G5, ["one-motor"], 202),
    _case("G5-encoder", "generator2", 500, "paper", _G5, ["encoder-1024"], 203),
    _case("G5-adc10", "generator2", 500, "paper", _G5, ["adc-10bit"], 204),
    _case("G5-noise4x", "generator2", 500, "paper", _G5, ["noise-4x"], 205),
    _case("G5n", "generator2", 500, "paper", {}, seed=206),
    _case("G5n-hum60", "generator2", 500, "paper", {}, ["hum-60"], 206),
    _case("G5-gain", "generator2", 500, "paper", {**TD, "sensor_gain": {"gain": 0.95}}, seed=207),
    # generator2 at 1 kHz, and stiffer loops
    _case("G1k", "generator2", 1000, "paper", _G1K, seed=211),
    _case("G1k-shuffled", "generator2", 1000, "paper", _G1K, ["shuffled-extra"], 211),
    _case("G1k-noV", "generator2", 1000, "paper", _G1K, ["no-V"], 211),
    _case("G1k-runcol", "generator2", 1000, "paper", _G1K, ["run-column"], 211),
    _case("G5s", "generator2", 500, "stiff", _G5S, seed=221),
    _case("G5s-drift", "generator2", 500, "stiff", _G5S, ["drift"], 221),
    _case("G5s-offset", "generator2", 500, "stiff", _G5S, ["offset"], 221),
    _case("G5s-8x4s", "generator2", 500, "stiff", _G5S, ["8x4s"], 222),
    # three or four at once
    _case("L5-combo", "lab", 500, "paper", _L5, ["jitter-10%", "gaps", "adc-10bit", "columns-map"], 101),
    _case("L1ks-combo", "lab", 1000, "stiff", {}, ["drift", "offset", "no-d"], 131),
    _case("G5-combo", "generator2", 500, "paper", _G5, ["one-motor", "jitter-2%", "no-V", "hum-50"], 231),
    _case("G1k-combo", "generator2", 1000, "paper", _G1K, ["noise-4x", "stamps", "shuffled-extra", "run-column"],
          232),
    _case("G5s-combo", "generator2", 500, "stiff", _G5S, ["encoder-1024", "offset", "slack-run", "gaps"], 233),
)
BY_LABEL = {c.label: c for c in CASES}


# ----------------------------------------------------------------------------- building

@contextlib.contextmanager
def _g2_replaced(values: dict):
    """generator2's constants (or functions) replaced for one simulation, then restored."""
    old = {}
    try:
        for name, value in values.items():
            module = g2_simulate if name == "N_SAMPLES" else g2_experiment
            old[name] = (module, getattr(module, name))
            setattr(module, name, value)
        yield
    finally:
        for name, (module, value) in old.items():
            setattr(module, name, value)


def _sim_key(case: RigCase) -> tuple:
    """What the simulation depends on: cases with the same key share it (built once)."""
    sim = tuple(a for a in case.artefacts if (ARTEFACTS[a].lab if case.generator == "lab" else ARTEFACTS[a].g2))
    return (case.generator, case.rate_hz, case.controller, json.dumps(case.effects, sort_keys=True), case.seed,
            case.n_runs, sim)


def _simulate_lab(case: RigCase) -> dict:
    design = dataclasses.replace(load_design(ROOT / "design" / "paper.toml"), sample_rate_hz=case.rate_hz)
    options = [f"{name}:" + ",".join(f"{k}={v!r}" for k, v in p.items()) for name, p in case.effects.items()]
    kw = {"runs": case.n_runs}
    for a in case.artefacts:
        for k, v in ARTEFACTS[a].lab.items():
            kw[k] = int(4 * case.rate_hz) if v == "4s" else v
    if "8x4s" in case.artefacts:  # 4 s at 5 m/s from 14.5 mm: r1 stays above the hub
        kw.update(r1=0.0145, r2=0.0178)
    lab = Lab.create(design, options)
    res = noise_injection(lab, seed=case.seed, gain_scale=STIFF_GAINS if case.controller == "stiff" else PAPER_GAINS,
                          name=case.label, **kw)
    if not res.ok:
        raise RuntimeError(f"{case.label}: the lab's runs hold tape events: {res.summary()}")
    ds = res.dataset
    runs = [{"kind": r.kind, "columns": {"t": np.asarray(r.t), **{k: np.asarray(v) for k, v in r.signals.items()}}}
            for r in ds.runs]
    return {"sample_rate_hz": ds.sample_rate_hz, "plant": dict(ds.plant_table),
            "operating_point": dict(ds.operating_point), "runs": runs, "notes": "rig-artefact set (virtual lab)"}


def _simulate_g2(case: RigCase) -> dict:
    fs = case.rate_hz
    values = {}
    if fs != g2_experiment.FS:
        values.update(FS=fs, TS=1.0 / fs, SUB=int(round(1.0 / fs / g2_plant.DT_FINE)))
    if case.controller == "stiff":
        values.update(KP_T=G2_STIFF * g2_experiment.KP_T, KI_T=G2_STIFF * g2_experiment.KI_T,
                      KP_V=G2_STIFF * g2_experiment.KP_V, KI_V=G2_STIFF * g2_experiment.KI_V)
    for a in case.artefacts:
        for k, v in ARTEFACTS[a].g2.items():
            now = values.get(k, getattr(g2_experiment, k, None))  # a second sensor artefact adds to the first
            values[k] = int(4 * fs) if v == "4s" else v(now) if callable(v) else v
    with _g2_replaced(values):
        made = generator2.simulate_dataset(case.effects or None, case.seed, runs=case.n_runs, name=case.label)
    made["sample_rate_hz"] = fs
    made["notes"] = "rig-artefact set (tapeid.generator2)"
    return made


def simulate(case: RigCase, cache: dict | None = None) -> dict:
    """The case's logs before the edits of the files (``cache``: simulations shared between cases)."""
    key = _sim_key(case)
    if cache is not None and key in cache:
        made = cache[key]
    else:
        made = (_simulate_lab if case.generator == "lab" else _simulate_g2)(case)
        if cache is not None:
            cache[key] = made
    return {**made, "runs": [{"kind": r["kind"], "columns": dict(r["columns"])} for r in made["runs"]]}


def build(case: RigCase, path: Path, cache: dict | None = None) -> Path:
    """Write the case's dataset to ``path`` (from the format contract, tests/generator2_files.py)."""
    for a in case.artefacts:
        if case.generator not in ARTEFACTS[a].generators:
            raise ValueError(f"{case.label}: {a} is not made by {case.generator}")
    made = simulate(case, cache)
    for a in case.artefacts:  # the edits of the logs, in the case's order
        art = ARTEFACTS[a]
        edit = art.post or (art.post_lab if case.generator == "lab" else None)
        if edit is not None:
            edit(made, case)
    if path.exists():
        shutil.rmtree(path)
    write_dataset(path, case.label, made["sample_rate_hz"], made["plant"], made["operating_point"], made["runs"],
                  notes=made["notes"])
    for a in ("columns-map", "run-column"):  # the layout last: the mapping names the columns of the one file
        if a in case.artefacts:
            ARTEFACTS[a].files(path)
    return path


# ----------------------------------------------------------------------------- running and scoring

def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli_main(argv)
    return rc, out.getvalue(), err.getvalue()


def run_identify(folder: Path) -> dict:
    """``tapeid identify DIR --json -q``: its exit code, JSON (None unless it answered) and stderr."""
    rc_i, out_i, err_i = _run(["identify", str(folder), "--json", "-q"])
    return {"rc_identify": rc_i, "identify": json.loads(out_i) if rc_i == 0 else None, "err_identify": err_i}


def run_commands(folder: Path) -> dict:
    """`run_identify` and ``tapeid diagnose DIR --json -q``: exit codes, JSON, stderr."""
    rc_d, out_d, err_d = _run(["diagnose", str(folder), "--json", "-q"])
    return {**run_identify(folder), "rc_diagnose": rc_d,
            "diagnose": json.loads(out_d) if rc_d in (0, 3) and out_d.strip() else None, "err_diagnose": err_d}


@dataclass(frozen=True)
class RigScore:
    case: RigCase
    identify_status: str      # "answered" | "refused" | "rc N"
    diagnose_status: str
    identify_ok: bool
    diagnose_ok: bool
    agree: bool               # both answered with the same runs used and excluded, or both refused
    structure: tuple          # what identify selected
    chain: tuple              # the diagnosis's chain (or its best answer)
    errors: dict              # name -> (error, tolerance, ok, error / se)
    why: str                  # what was wrong, in words ("" when both are right and agree)

    @property
    def max_se(self) -> float:
        zs = [abs(z) for *_, z in self.errors.values() if math.isfinite(z)]
        return max(zs) if zs else math.nan


def _status(o: dict) -> tuple[str, str]:
    """Each command's answer: "answered", "refused" (exit 2, or the diagnosis's exit 3 with the
    assessment's refusal, as tests/test_consistency.py reads them) or, for the diagnosis, "declined"
    (exit 3 with a problem: the data "cannot support a conclusion", so no answer either)."""
    ident = "refused" if o["rc_identify"] == 2 else "answered" if o["rc_identify"] == 0 else f"rc {o['rc_identify']}"
    d = o["diagnose"] or {}
    diag = "refused" if o["rc_diagnose"] == 2 or (o["rc_diagnose"] == 3 and d.get("assessment", {}).get("refusal")) \
        else "declined" if o["rc_diagnose"] == 3 and d.get("problems") else \
        "answered" if o["rc_diagnose"] in (0, 3) else f"rc {o['rc_diagnose']}"
    return ident, diag


def parameter_errors(case: RigCase, ident: dict) -> dict:
    """K and each true effect's parameter: (error, tolerance, within it, error in reported se)."""
    p = ident["params"]
    out = {}
    truths = {"K": PlantParameters().K}
    truths.update({name: next(iter(params.values())) for name, params in case.effects.items()})
    for name, true in truths.items():
        slot = "K" if name == "K" else REPORTED[name]
        kind, tol = TOLERANCE[name]
        if slot not in p:
            out[name] = (math.inf, tol, False, math.inf)
            continue
        got, se = p[slot]["value"], p[slot]["se"]
        err = (got - true) / true if kind == "rel" else got - true
        out[name] = (err, tol, abs(err) <= tol, (got - true) / se if se else math.inf)
    return out


def _diagnosis_ok(case: RigCase, d: dict) -> tuple[bool, str]:
    chain = d.get("chain") or {}
    found = set(chain.get("effects", []))
    if not case.effects:
        return (d["best"] == "none" and not found), f"diagnose: best {d['best']}, chain {sorted(found)} (truth none)"
    if found != set(case.effects):
        return False, f"diagnose: chain {sorted(found) or d['best']} (truth {sorted(case.effects)})"
    for name, params in case.effects.items():
        for k, v in params.items():
            got = chain["params"][name].get(k)
            if got is None or abs(got / v - 1) > DIAGNOSE_TOLERANCE:
                return False, f"diagnose: {name}.{k} = {got} (truth {v})"
    return True, ""


def score(case: RigCase, o: dict) -> RigScore:
    """Whether identify and diagnose were right on the case and agree (module doc)."""
    ident, diag = _status(o)
    why = []
    if case.refused:
        i_ok, d_ok, errors, structure, chain = ident == "refused", diag == "refused", {}, (), ()
        agree = ident == diag == "refused"
        if not agree:
            why.append(f"expected every command to refuse: identify {ident}, diagnose {diag}")
        else:
            said = o["err_identify"].split("error: ", 1)[-1].strip()[:60]
            told = o["err_diagnose"] if o["rc_diagnose"] == 2 else " ".join(o["diagnose"]["problems"])
            if said not in told:
                agree = False
                why.append("identify and diagnose refuse with different messages")
        return RigScore(case, ident, diag, i_ok, d_ok, agree, structure, chain, errors, "; ".join(why))
    i, d = o["identify"], o["diagnose"]
    agree = ident == diag == "answered"
    if not agree:
        said = o["err_identify"] or o["err_diagnose"] or "; ".join((d or {}).get("problems", []))
        why.append(f"identify {ident}, diagnose {diag}: " + said.strip()[-300:])
    structure = tuple(i["structure"]) if i else ()
    errors = parameter_errors(case, i) if i else {}
    i_ok = bool(i) and frozenset(structure) == case.structure and all(ok for _, _, ok, _ in errors.values())
    if i and frozenset(structure) != case.structure:
        why.append(f"identify: structure {sorted(structure)} (truth {sorted(case.structure)})")
    for name, (err, tol, ok, z) in errors.items():
        if not ok:
            why.append(f"identify: {name} error {err:+.3g} (tolerance {tol:g}, {z:+.1f} se)")
    if i and d:
        used_i = (i["assessment"]["used"], i["assessment"]["excluded"])
        used_d = (d["assessment"]["used"], d["assessment"]["excluded"])
        if used_i != used_d:
            agree = False
            why.append("identify and diagnose use different runs")
    for name, out in (("identify", i), ("diagnose", d)):
        if out is not None:
            gone = tuple(e["run"] for e in out["assessment"]["excluded"])
            if gone != case.excluded:
                why.append(f"{name}: excluded {list(gone)} (expected {list(case.excluded)})")
                if name == "identify":
                    i_ok = False
    d_ok = False
    if d and diag == "answered":
        d_ok, said = _diagnosis_ok(case, d)
        if not d_ok:
            why.append(said)
        if tuple(e["run"] for e in d["assessment"]["excluded"]) != case.excluded:
            d_ok = False
    chain = tuple((d.get("chain") or {}).get("effects", [])) or ((d["best"],) if d else ())
    return RigScore(case, ident, diag, i_ok, d_ok, agree, structure, chain, errors, "; ".join(why))


def compared_with_base(fit: dict, base_fit: dict) -> dict:
    """Each parameter of the base case's fit: (this fit's value - the base's) / the base's se."""
    out = {}
    for name, p in base_fit["params"].items():
        if name in fit["params"] and p["se"]:
            out[name] = (fit["params"][name]["value"] - p["value"]) / p["se"]
    return out
