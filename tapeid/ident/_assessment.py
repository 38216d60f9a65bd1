"""One assessment of a dataset: what each run can be used for, its problems, and what is left out.

Every command (``identify``, ``diagnose``, ``report``, ``blindcheck``) reads a dataset through
`assess_dataset`, so that they accept and refuse the same runs for the same reasons. For each
run the assessment says

* what it can be used for (`USES`): the frequency response (a noise-injection run), the
  time-domain fit (start-up, steady and other operating runs), the steady inputs (a run at
  constant speed, or the settled half of a start-up) and the once-per-revolution lines (a run at
  speed);
* its findings, each with a severity (`SEVERITIES`): ``excludes`` leaves the run out of every
  analysis (too short, a saturated command, slack tape, non-finite samples, an injection that
  excites neither input), ``limits`` keeps it with a caveat (one input excited: runs that excite
  one input at a time are as usable as runs that excite both, so long as every input is excited
  by some run; mains hum), ``note`` is information (the tension off its set point, or drifting).

Sensor artefacts (`tapeid.ident._sensor`): mains-hum lines at 50 or 60 Hz and their harmonics in
T, u1, u2 or a logged V, found in each run and in the runs together, cost no run: the bands
around them (`HUM_HALF_WIDTH_LINES` DFT lines either side, `DataAssessment.excluded_hz`) are left
out of every fit and of the diagnosis's evidence (`tapeid.ident.fitted_lines`), and a ``hum``
finding (``limits``) says so. A tension offset or a slow drift is noted per run
(``tension_offset``, ``tension_drift``) and summed up in `DataAssessment.notes`; the frequency
response does not see them.

A problem in one run excludes that run, not the dataset; the dataset is refused (`refusal`,
one message naming the runs) only when too few usable runs remain: fewer than two noise-injection
runs and no operating run. Dataset-level findings (`DataAssessment.findings`: the estimator
chosen, an input no run excites, or records another stage attaches, such as clock findings of the
loader) sit next to the runs' and fold in the same way (`with_findings`).

The estimator is chosen here, once: ``instrumented`` when every usable noise-injection run logs
its injected noise ``d1``, ``d2``; else the paper's ``direct`` estimator (Appendix B), biased under
feedback; the bound of that bias is computed with the response (`tapeid.ident._identify`).

The operating point is chosen here, once (`operating_point`): speed and tension from
``[operating_point]`` (checked against what the runs measure), radii the mean over the usable
runs of the source (the noise-injection runs, else the operating runs) of the radii integrated
over each run (eqs. (1)-(2)).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from tapeid.data import Dataset
from tapeid.errors import DatasetError
from tapeid.ident._sensor import HumLine, hum_lines, tension_trend
from tapeid.model import OperatingPoint

#: What a run can be used for.
USES = ("frequency_response", "time_fit", "steady_inputs", "lines")
#: How bad a finding is: ``excludes`` the run, ``limits`` what it shows, or a ``note``.
SEVERITIES = ("excludes", "limits", "note")
#: A run shorter than this is left out (its spectrum has too few lines, its replay too few samples).
MIN_SAMPLES = 256
#: Fraction of samples of a run at one extreme value that is called saturation.
SATURATION_FRACTION = 0.01
#: A run is slack when the tension falls below this fraction of the operating tension for more than
#: `SLACK_FRACTION` of its samples.
SLACK_LEVEL = 0.05
SLACK_FRACTION = 0.005
#: At least this many usable noise-injection runs give a frequency response (two inputs).
MIN_NOISE_RUNS = 2
#: Minimum speed [m/s] of a run used for lines and steady inputs.
MIN_SPEED = 0.5
#: Largest relative difference between ``[operating_point]`` and what the runs measure (speed from
#: the encoders, tension from the sensor) before the dataset is called contradictory.
SPEED_TOLERANCE = 0.10
TENSION_TOLERANCE = 0.30
#: The run kinds the time-domain fit reads (`tapeid.ident._logs_problem.LOG_KINDS`).
OPERATING_KINDS = ("startup", "steady", "other")
#: Half-width of the frequency band left out around a mains-hum line, in DFT lines of the coarsest
#: noise-injection run: the LPM's window (R = 3 lines either side, `tapeid.ident._lpm`) sees a line
#: from that far, and a sinusoid between two lines leaks into its neighbours.
HUM_HALF_WIDTH_LINES = 4
#: A run's mean tension off the set point, or its drift over the run, is noted above this fraction
#: of the set point (and 3 standard errors): a sensor offset or a slow drift (`tapeid.ident._sensor`).
TREND_NOTE_FRACTION = 0.02
TREND_NOTE_SE = 3.0
#: The run kinds whose tension should sit at the set point (a start-up's passes through its transient).
HELD_KINDS = ("noise_injection", "steady")
#: The trend notes summed up in `DataAssessment.notes`: code, what, scale to the unit, unit, why harmless.
TREND_NOTES = (("tension_offset", "tension off its set point", 1e3, "mN",
                "a sensor offset or a loop that does not hold it; the frequency response does not see it"),
               ("tension_drift", "tension drifting", 1e3, "mN/s", "the LPM's transient term absorbs a slow drift"))


@dataclass(frozen=True)
class AssessmentFinding:
    """One thing found about a run (``run`` its file name) or about the dataset (``run`` None)."""

    code: str
    severity: str
    message: str
    run: str | None = None
    #: the figure the finding is about, in SI units (a ``tension_offset`` in N, a ``tension_drift``
    #: in N/s), None for the others
    value: float | None = None

    def to_json(self) -> dict:
        out = {"run": self.run, "code": self.code, "severity": self.severity, "message": self.message}
        if self.value is not None:
            out["value"] = self.value
        return out


@dataclass(frozen=True)
class RunAssessment:
    """One run: its index in the dataset, file name, kind, uses and findings."""

    index: int
    file: str
    kind: str
    uses: tuple[str, ...]
    findings: tuple[AssessmentFinding, ...] = ()

    @property
    def excluded(self) -> bool:
        return any(f.severity == "excludes" for f in self.findings)

    @property
    def reason(self) -> str:
        """Why the run is excluded ("" when it is not)."""
        return "; ".join(f.message for f in self.findings if f.severity == "excludes")

    def to_json(self) -> dict:
        return {"run": self.file, "kind": self.kind, "uses": [] if self.excluded else list(self.uses),
                "excluded": self.excluded, "reason": self.reason or None,
                "findings": [f.to_json() for f in self.findings]}


@dataclass(frozen=True, eq=False)
class DataAssessment:
    """The assessment of one dataset (module doc). Immutable; `assess_dataset` builds it.

    ``source`` is what the plant is identified from: ``frequency_response`` (noise-injection
    runs), ``multisine`` (a periodic excitation), ``time_fit`` (operating runs only) or None (the
    dataset is refused: ``refusal`` says why). ``estimator`` is the FRF estimator of the noise
    runs (None without them). ``dataset`` is the dataset without its excluded runs: what every
    analysis reads.
    """

    name: str
    runs: tuple[RunAssessment, ...]
    source: str | None
    estimator: str | None
    findings: tuple[AssessmentFinding, ...]
    refusal: str | None
    dataset: Dataset
    operating_point: OperatingPoint | None
    #: the dataset as loaded, every run (what `with_findings` reassesses)
    original: Dataset | None = None
    #: the mains-hum lines found (`tapeid.ident._sensor.hum_lines`): of each run, and of the runs together
    hum: tuple[HumLine, ...] = ()
    #: frequency bands [Hz] left out of every fit and of the diagnosis's evidence: the hum lines
    #: of the runs used, `HUM_HALF_WIDTH_LINES` either side (`tapeid.ident.fitted_lines`)
    excluded_hz: tuple[tuple[float, float], ...] = ()

    @property
    def excluded(self) -> tuple[RunAssessment, ...]:
        return tuple(r for r in self.runs if r.excluded)

    @property
    def used(self) -> tuple[RunAssessment, ...]:
        return tuple(r for r in self.runs if not r.excluded)

    def usable(self, use: str) -> tuple[RunAssessment, ...]:
        """The runs kept that can serve ``use`` (one of `USES`)."""
        return tuple(r for r in self.used if use in r.uses)

    @property
    def notes(self) -> tuple[str, ...]:
        """One line per excluded run, per dataset-level finding above a note and per run's limit, and one
        for the runs whose tension is off its set point or drifts: what every output says."""
        out = [f"{r.file} excluded: {r.reason}" for r in self.excluded]
        out += [f.message for f in self.findings if f.severity != "note"]
        out += [f"{r.file}: {f.message}" for r in self.used for f in r.findings if f.severity == "limits"]
        # the sensor's offset and drift, one line each for the runs that show them (their notes say how much)
        for code, what, scale, unit, why in TREND_NOTES:
            seen = [f.value for r in self.used for f in r.findings if f.code == code and f.value is not None]
            if seen:
                held = sum(r.kind in HELD_KINDS for r in self.used)
                out.append(f"{what} in {len(seen)} of {held} run(s) holding the set point: {min(seen) * scale:+.3g} to "
                           f"{max(seen) * scale:+.3g} {unit} ({why})")
        return tuple(out)

    def check(self) -> None:
        """Raise the refusal as a `DatasetError` (nothing when the dataset can be analysed)."""
        if self.refusal:
            raise DatasetError(self.refusal)

    def with_findings(self, findings: Sequence[AssessmentFinding]) -> DataAssessment:
        """The assessment with dataset-level ``findings`` added (e.g. the loader's clock findings);
        a finding of a run (``run`` set) that ``excludes`` leaves that run out too."""
        runs = list(self.runs)
        extra = []
        for f in findings:
            hit = [i for i, r in enumerate(runs) if f.run is not None and r.file == f.run]
            if hit:
                r = runs[hit[0]]
                runs[hit[0]] = dataclasses.replace(r, findings=r.findings + (f,))
            else:
                extra.append(f)
        return _finish(self.original, tuple(runs), tuple(self.findings) + tuple(extra), self.estimator or "direct",
                       self.hum)

    def to_json(self) -> dict:
        return {"source": self.source, "estimator": self.estimator, "refusal": self.refusal,
                "used": [r.file for r in self.used],
                "excluded": [{"run": r.file, "reason": r.reason} for r in self.excluded],
                "runs": [r.to_json() for r in self.runs],
                "findings": [f.to_json() for f in self.findings],
                "hum_lines": [h.to_json() for h in self.hum],
                "excluded_hz": [[lo, hi] for lo, hi in self.excluded_hz]}


@dataclass(frozen=True)
class RunSummary:
    """What one run holds, before any analysis (`summarise_runs`; ``tapeid dataset check`` prints it).

    ``inputs`` are ``u1``, ``u2``; per input ``excited`` says whether its injected noise (``d1``,
    ``d2``) varies, ``excitation_rms`` is that noise's RMS [V], ``input_mean`` and ``input_std``
    the plant input's mean and standard deviation [V], ``saturated_samples`` the samples stuck at
    the input's most frequent extreme (0 when it occurs once; above `SATURATION_FRACTION` of the
    samples the assessment excludes the run).
    ``slack_samples`` counts the samples below `SLACK_LEVEL` of the operating tension,
    ``tension_offset`` is the mean tension minus ``[operating_point]`` tension [N],
    ``tension_drift`` the slope of a straight line through the tension [N/s]
    (`tapeid.ident._sensor.tension_trend`), ``mean_speed`` the encoders' mean tape speed [m/s]
    (eq. (10)). A figure that cannot be had is None, and
    ``missing`` (field -> reason) says why.
    """

    index: int
    file: str
    kind: str
    n_samples: int
    duration_s: float
    excited: tuple[bool | None, bool | None]
    excitation_rms: tuple[float | None, float | None]
    input_mean: tuple[float | None, float | None]
    input_std: tuple[float | None, float | None]
    saturated_samples: tuple[int | None, int | None]
    slack_samples: int | None
    mean_tension: float | None
    tension_offset: float | None
    mean_speed: float | None
    missing: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    tension_drift: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "missing", MappingProxyType(dict(self.missing)))

    def to_json(self) -> dict:
        per_input = {f"u{j + 1}": {"excited": self.excited[j], "excitation_rms_v": self.excitation_rms[j],
                                   "mean_v": self.input_mean[j], "std_v": self.input_std[j],
                                   "saturated_samples": self.saturated_samples[j]} for j in range(2)}
        return {"run": self.file, "kind": self.kind, "samples": self.n_samples, "duration_s": self.duration_s,
                "inputs": per_input, "slack_samples": self.slack_samples, "mean_tension_n": self.mean_tension,
                "tension_offset_n": self.tension_offset, "tension_drift_n_s": self.tension_drift,
                "mean_speed_m_s": self.mean_speed,
                "null_reasons": dict(self.missing)}


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _extreme_count(x: np.ndarray) -> int:
    """Samples of ``x`` stuck at its most frequent extreme: 0 when each extreme occurs once (a signal
    that only touches its maximum) and for a constant signal (nothing to saturate)."""
    if np.ptp(x) == 0:
        return 0
    n = max(int(np.count_nonzero(np.abs(x - e) <= 1e-9 * max(abs(e), 1.0))) for e in (x.max(), x.min()))
    return n if n > 1 else 0


def summarise_runs(dataset: Dataset) -> tuple[RunSummary, ...]:
    """One `RunSummary` per run of ``dataset`` (a segment of a split run is a run of its own)."""
    tension = (dataset.operating_point or {}).get("tension")
    out = []
    for i, run in enumerate(dataset.runs):
        missing: dict[str, str] = {}
        finite = {k: bool(np.all(np.isfinite(v))) for k, v in run.signals.items()}
        excited, rms = [None, None], [None, None]
        mean, std, sat = [None, None], [None, None], [None, None]
        for j in range(2):
            d, u = f"d{j + 1}", f"u{j + 1}"
            if d not in run.signals:
                missing[f"{u}.excitation"] = f"{d} is not logged"
            elif not finite[d]:
                missing[f"{u}.excitation"] = f"non-finite samples in {d}"
            else:
                excited[j] = bool(np.ptp(run.signals[d]) > 0)
                rms[j] = float(np.sqrt(np.mean(run.signals[d] ** 2)))
            if finite[u]:
                x = run.signals[u]
                mean[j], std[j], sat[j] = float(np.mean(x)), float(np.std(x)), _extreme_count(x)
            else:
                missing[u] = f"non-finite samples in {u}"
        T = run.signals["T"]
        slack = mean_T = offset = drift = None
        if not finite["T"]:
            missing["T"] = missing["tension_drift"] = "non-finite samples in T"
        else:
            mean_T = float(np.mean(T))
            trend = tension_trend(T, dataset.sample_rate_hz, None)
            drift = None if trend is None else trend.drift
            if trend is None:
                missing["tension_drift"] = "fewer than 128 samples"

            if tension is None:
                missing["slack_samples"] = missing["tension_offset"] = "[operating_point] has no tension"
            else:
                slack = int(np.count_nonzero(T < SLACK_LEVEL * float(tension)))
                offset = mean_T - float(tension)
        speed = None
        if finite["omega1"] and finite["omega2"] and np.all(np.isfinite(run.t)):
            speed = _finite(np.mean(run.tape_speed(dataset.plant.thickness)))
        if speed is None:
            missing["mean_speed"] = "non-finite samples in t, omega1 or omega2"
        out.append(RunSummary(i, run.label, run.kind, run.n_samples, run.n_samples / dataset.sample_rate_hz,
                              tuple(excited), tuple(rms), tuple(mean), tuple(std), tuple(sat), slack, mean_T,
                              offset, speed, missing, drift))
    return tuple(out)


def _saturated(x: np.ndarray) -> bool:
    for extreme in (x.max(), x.min()):
        if np.count_nonzero(np.abs(x - extreme) <= 1e-9 * max(abs(extreme), 1.0)) > SATURATION_FRACTION * len(x):
            return bool(np.ptp(x) > 0)
    return False


def _run_findings(run, tension: float | None) -> list[AssessmentFinding]:
    name = run.file.name
    out = []
    bad = [k for k, v in run.signals.items() if not np.all(np.isfinite(v))]
    if bad or not np.all(np.isfinite(run.t)):
        # where the logger wrote them (a NaN or inf sample): the user's way back to the file
        where = ""
        if bad:
            hit = np.flatnonzero(~np.isfinite(np.asarray(run.signals[bad[0]])))
            where = (f" ({hit.size} sample{'s' if hit.size > 1 else ''} of {bad[0]}, the first at "
                     f"t = {float(run.t[hit[0]]):.6g} s)")
        out.append(AssessmentFinding("non_finite", "excludes",
                                     f"non-finite samples in {', '.join(bad or ['t'])}{where}", name))
        return out
    if run.n_samples < MIN_SAMPLES:
        out.append(AssessmentFinding("too_short", "excludes",
                           f"too short ({run.n_samples} samples; at least {MIN_SAMPLES} are needed)", name))
    u = run.u
    for j in range(2):
        if _saturated(u[:, j]):
            out.append(AssessmentFinding("saturated", "excludes",
                               f"u{j + 1} is saturated (stuck at its extreme {u[:, j].max():.4g} V or "
                               f"{u[:, j].min():.4g} V for more than {SATURATION_FRACTION:.0%} of the samples)", name))
    if tension is not None:
        T = run.signals["T"]
        slack = int(np.count_nonzero(T < SLACK_LEVEL * tension))
        if slack > SLACK_FRACTION * len(T):
            out.append(AssessmentFinding("slack", "excludes", f"the tape is slack (T < {SLACK_LEVEL * tension:.3g} N) in "
                                                    f"{slack} of {len(T)} samples", name))
    if run.kind == "noise_injection" and run.has_excitation:
        quiet = [j for j in range(2) if np.ptp(run.d[:, j]) == 0]
        if len(quiet) == 2:
            out.append(AssessmentFinding("unexcited", "excludes", "unexcited: the injected noise d1 and d2 are both "
                                         "constant (neither u1 nor u2 is excited)", name))
        elif quiet:
            j = quiet[0]
            out.append(AssessmentFinding("one_input", "note", f"excites u{2 - j} only (d{j + 1} is constant)", name))
    return out


def _uses(run, dataset: Dataset) -> tuple[str, ...]:
    uses = []
    if run.kind == "noise_injection":
        uses.append("frequency_response")
    if run.kind in OPERATING_KINDS:
        uses.append("time_fit")
    if run.kind in ("steady", "startup", "noise_injection"):
        uses.append("steady_inputs")
    if run.kind in ("steady", "noise_injection") and run.n_samples >= MIN_SAMPLES:
        if abs(float(np.mean(run.tape_speed(dataset.plant.thickness)))) >= MIN_SPEED:
            uses.append("lines")
    return tuple(uses)


def operating_point(dataset: Dataset, runs: Sequence, check: bool = True) -> OperatingPoint:
    """Speed and tension from ``[operating_point]``, checked against ``runs`` (their mean encoder
    speed and measured tension); radii the mean over ``runs`` of each run's mean radii (eqs. (1)-(2)).

    A missing speed or tension, or one that contradicts the runs by more than `SPEED_TOLERANCE` /
    `TENSION_TOLERANCE`, is a `DatasetError` naming both values: the operating point sets the
    linearisation and the reported parameters (K_eff at its speed). ``check=False`` (the runs of a
    time-domain fit: start-ups accelerate through every speed, a steady run may hold another one)
    takes ``[operating_point]`` as written; the fit then says where its runs observe each parameter.
    """
    eps = dataset.plant.thickness
    toml = dataset.path / "dataset.toml"
    opt = dataset.operating_point or {}
    measured_speed = float(np.mean([np.mean(r.tape_speed(eps)) for r in runs]))
    measured_tension = float(np.mean([np.mean(r.signals["T"]) for r in runs]))
    for key, got, tol, unit in (("speed", measured_speed, SPEED_TOLERANCE, "m/s from the encoders"),
                                ("tension", measured_tension, TENSION_TOLERANCE, "N from the tension sensor")):
        if key not in opt:
            raise DatasetError(f"{toml}: [operating_point] has no {key}; the runs measure {got:.4g} {unit}: "
                               f"write {key} = ... (the {key} the controller held)")
        value = float(opt[key])
        if check and abs(got - value) > tol * max(abs(value), 1e-9):
            raise DatasetError(f"{toml}: [operating_point] {key} = {value:.4g} contradicts its runs: they measure "
                               f"{got:.4g} {unit} (more than {tol:.0%} apart)")
    r1 = float(np.mean([np.mean(r.radii(eps)[0]) for r in runs]))
    r2 = float(np.mean([np.mean(r.radii(eps)[1]) for r in runs]))
    plant = dataset.plant
    r1 = min(max(r1, plant.r_inner), plant.r_outer)
    r2 = min(max(r2, plant.r_inner), plant.r_outer)
    return OperatingPoint(r1, r2, float(opt["speed"]), float(opt["tension"])).validated(plant, source=str(toml))


def assess_dataset(dataset: Dataset, estimator: str = "auto") -> DataAssessment:
    """The assessment of ``dataset`` (module doc). ``estimator``: ``auto`` (instrumented when every
    usable noise run logs d1, d2, else direct), ``instrumented`` or ``direct``."""
    tension = (dataset.operating_point or {}).get("tension")
    runs = [RunAssessment(i, r.file.name, r.kind, _uses(r, dataset) if not _nonfinite(r) else (),
                          tuple(_run_findings(r, None if tension is None else float(tension))))
            for i, r in enumerate(dataset.runs)]
    # the sensor artefacts of the runs not excluded so far: trends first, then the hum lines
    runs = [dataclasses.replace(r, findings=r.findings + _trend_findings(dataset.runs[r.index], dataset.sample_rate_hz,
                                                                         tension)) if not r.excluded else r
            for r in runs]
    hum = hum_lines([dataset.runs[r.index] for r in runs if not r.excluded], dataset.sample_rate_hz,
                    _excited_hz(dataset))
    by_run: dict[str, list[HumLine]] = {}
    for line in hum:
        if line.run is not None:
            by_run.setdefault(line.run, []).append(line)
    runs = [dataclasses.replace(r, findings=r.findings + (_hum_finding(by_run[label], r.file),))
            if (label := dataset.runs[r.index].label) in by_run else r for r in runs]
    # the loader's records (`tapeid.data.Finding`: clock jitter, a gap that split a run, dropped
    # stamps, unused segments) as notes of the dataset, so that every output reports them
    findings = [AssessmentFinding(f.kind, "note", f.message, f.file) for f in dataset.findings]
    if estimator not in ("auto", "instrumented", "direct"):
        raise DatasetError(f"estimator = {estimator!r}; expected 'auto', 'instrumented' or 'direct'")
    noise = [r for r in runs if not r.excluded and r.kind == "noise_injection"]
    if estimator == "auto":
        estimator = "instrumented" if noise and all(dataset.runs[r.index].has_excitation for r in noise) else "direct"
    if estimator == "instrumented":
        bare = [r.file for r in noise if not dataset.runs[r.index].has_excitation]
        if bare:
            findings.append(AssessmentFinding("no_injection", "limits", f"the injected noise d1, d2 is not logged in "
                                    f"{', '.join(bare)}: the instrumented estimator cannot use them", None))
            runs = [dataclasses.replace(r, findings=r.findings + (AssessmentFinding(
                "no_injection", "excludes", "no injected noise d1, d2 logged (instrumented estimator)", r.file),))
                    if r.file in bare else r for r in runs]
    elif noise:
        findings.append(AssessmentFinding("direct_estimator", "limits",
                                "the injected noise d1, d2 is not logged: the frequency response uses the direct "
                                "estimator (Appendix B), biased under feedback (its bound is reported with the fit)"))
    together = [line for line in hum if line.run is None]
    if together:
        findings.append(_hum_finding(together, None))
    return _finish(dataset, tuple(runs), tuple(findings), estimator, hum)


def _excited_hz(dataset: Dataset) -> np.ndarray:
    """The frequencies [Hz] a multisine dataset excites on purpose (its ``[multisine]`` lines, every
    line of its period when they are not listed); none for noise injection."""
    table = dataset.multisine or {}
    if "period_samples" not in table:
        return np.zeros(0)
    period = int(table["period_samples"])
    lines = np.asarray(table.get("lines", np.arange(1, period // 2 + 1)), float)
    return lines * dataset.sample_rate_hz / period


def _hum_finding(lines: Sequence[HumLine], run: str | None) -> AssessmentFinding:
    """One ``hum`` finding (``limits``: its lines are left out of the fits and of the diagnosis's
    evidence) for the ``lines`` of one run, or of the runs together (``run`` None)."""
    per_signal: dict[str, list[HumLine]] = {}
    for line in sorted(lines, key=lambda x: (x.signal, x.nominal_hz)):
        per_signal.setdefault(line.signal, []).append(line)
    what = "; ".join(f"in {sig}: " + ", ".join(x.describe() for x in found) for sig, found in per_signal.items())
    where = "" if run is not None else f" (the {max(x.n_runs for x in lines)} runs together)"
    return AssessmentFinding("hum", "limits", f"mains hum{where} {what}: the frequency response's lines within "
                             f"{HUM_HALF_WIDTH_LINES} DFT lines of these frequencies are left out of the fits and of "
                             "the diagnosis", run)


def _trend_findings(run, fs: float, set_point) -> tuple[AssessmentFinding, ...]:
    """The ``tension_offset`` and ``tension_drift`` notes of a run that should hold its set point
    (module constants `TREND_NOTE_FRACTION`, `TREND_NOTE_SE`)."""
    if run.kind not in HELD_KINDS:
        return ()
    trend = tension_trend(run.signals["T"], fs, None if set_point is None else float(set_point))
    if trend is None:
        return ()
    level = float(set_point) if set_point is not None else abs(float(np.mean(run.signals["T"])))
    out = []
    if trend.offset is not None and abs(trend.offset) > max(TREND_NOTE_FRACTION * level,
                                                            TREND_NOTE_SE * trend.offset_se):
        out.append(AssessmentFinding("tension_offset", "note", f"the mean tension is {trend.offset * 1e3:+.3g} mN off "
                                     f"the set point {float(set_point):g} N (+-{trend.offset_se * 1e3:.2g} mN): a "
                                     "sensor offset or a loop that does not hold it; the frequency response does not "
                                     "see it (the DFT line 0 is not used)", run.file.name, trend.offset))
    change = abs(trend.drift) * trend.duration_s
    if change > TREND_NOTE_FRACTION * level and abs(trend.drift) > TREND_NOTE_SE * trend.drift_se:
        out.append(AssessmentFinding("tension_drift", "note", f"the tension drifts by {trend.drift * 1e3:+.3g} mN/s "
                                     f"(+-{trend.drift_se * 1e3:.2g} mN/s; {change * 1e3:.3g} mN over the run): the "
                                     "LPM's transient term absorbs a slow drift", run.file.name, trend.drift))
    return tuple(out)


def _nonfinite(run) -> bool:
    return not all(np.all(np.isfinite(v)) for v in run.signals.values())


def _finish(dataset: Dataset, runs: tuple[RunAssessment, ...], findings: tuple[AssessmentFinding, ...],
            estimator: str = "instrumented", hum: Sequence[HumLine] = ()) -> DataAssessment:
    kept = [r for r in runs if not r.excluded]
    noise = [r for r in kept if r.kind == "noise_injection"]
    operating = [r for r in kept if r.kind in OPERATING_KINDS]
    reduced = dataclasses.replace(dataset, runs=tuple(dataset.runs[r.index] for r in kept))
    refusal = None
    source = None
    excluded = [r for r in runs if r.excluded]
    why = "; ".join(f"{r.file}: {r.reason}" for r in excluded)
    if dataset.multisine:
        source = "multisine"
    elif len(noise) >= MIN_NOISE_RUNS:
        source = "frequency_response"
        if estimator == "instrumented":
            d = [dataset.runs[r.index].d for r in noise]
            for j in range(2):
                if all(np.ptp(x[:, j]) == 0 for x in d):
                    refusal = (f"{dataset.path}: input u{j + 1} is not excited (d{j + 1} is constant in every usable "
                               f"noise-injection run): the u{j + 1} columns of the 2x2 response cannot be measured, "
                               "so K, D, the delays and the lags cannot be identified from it; inject noise into "
                               "each input in some of the runs (Appendix B)" + (f"; excluded: {why}" if why else ""))
    elif operating:
        source = "time_fit"
        if any(r.kind == "noise_injection" for r in runs):
            findings = findings + (AssessmentFinding("too_few_noise_runs", "limits",
                                           f"{len(noise)} usable noise-injection run(s) (at least {MIN_NOISE_RUNS} "
                                           "give a frequency response): the operating runs are fitted in the time "
                                           "domain"),)
    else:
        n_all = sum(r.kind == "noise_injection" for r in runs)
        kinds = ", ".join(sorted({r.kind for r in runs})) or "none"
        refusal = (f"{dataset.path}: too few usable runs: {len(noise)} usable noise-injection run(s) of {n_all} "
                   f"(at least {MIN_NOISE_RUNS} give the frequency response) and no usable start-up, steady or "
                   f"other run (kinds present: {kinds})" + (f"; excluded: {why}" if why else ""))
    if len(noise) == 0 and estimator == "direct":
        estimator = None
    op = None
    if refusal is not None and any(r.kind == "noise_injection" or r.kind in OPERATING_KINDS for r in runs):
        # the runs' operating point all the same (every run, excluded or not), for a report that
        # says why the dataset is refused where it ran; None when that cannot be had either
        basis = [dataset.runs[r.index] for r in runs if r.kind == "noise_injection" and "non_finite"
                 not in {f.code for f in r.findings}] or [dataset.runs[r.index] for r in runs
                                                          if "non_finite" not in {f.code for f in r.findings}]
        try:
            op = operating_point(dataset, basis) if basis else None
        except DatasetError:
            op = None
    if refusal is None:
        basis = noise if source == "frequency_response" else (operating or kept)
        if source == "multisine":
            basis = [r for r in kept if dataset.runs[r.index].multisine_block is not None] or kept
        try:
            op = operating_point(dataset, [dataset.runs[r.index] for r in basis], check=source != "time_fit")
        except DatasetError as exc:
            refusal = str(exc)
    return DataAssessment(dataset.name, runs, source if refusal is None else None,
                          estimator if source == "frequency_response" else None, findings, refusal, reduced, op,
                          dataset, tuple(hum), _hum_bands(dataset, kept, hum))


def _hum_bands(dataset: Dataset, kept: Sequence[RunAssessment], hum: Sequence[HumLine]) -> tuple:
    """The bands [Hz] left out around the hum lines of the ``kept`` runs (and of the runs together):
    `HUM_HALF_WIDTH_LINES` DFT lines of the coarsest kept noise-injection run either side, merged."""
    labels = {dataset.runs[r.index].label for r in kept}
    lines = [x for x in hum if x.run is None or x.run in labels]
    if not lines:
        return ()
    noise = [dataset.runs[r.index].n_samples for r in kept if r.kind == "noise_injection"]
    spacing = dataset.sample_rate_hz / min(noise) if noise else max(x.resolution_hz for x in lines)
    half = HUM_HALF_WIDTH_LINES * spacing
    bands: list[list[float]] = []
    for f in sorted(x.freq_hz for x in lines):
        if bands and f - half <= bands[-1][1]:
            bands[-1][1] = max(bands[-1][1], f + half)
        else:
            bands.append([f - half, f + half])
    return tuple((float(lo), float(hi)) for lo, hi in bands)


__all__ = ["HUM_HALF_WIDTH_LINES", "MIN_NOISE_RUNS", "MIN_SAMPLES", "MIN_SPEED", "SEVERITIES", "USES", "AssessmentFinding",
           "DataAssessment",
           "RunAssessment", "RunSummary", "assess_dataset", "operating_point", "summarise_runs"]
