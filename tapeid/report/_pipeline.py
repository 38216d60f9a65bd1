"""The per-dataset pipeline: a list of stages, each a plain function of the earlier stages' results.

A `Stage` is ``(name, func, optional)``; ``func(ctx)`` receives a `Context` (the dataset folder,
the `Settings` and the immutable `StageOutput` of every earlier stage) and returns a
`StageOutput`: a JSON-able ``section`` (every number as ``{"value", "unit"}``), objects later
stages need (the dataset, the FRF, the fit), figures and warnings. `run_pipeline` runs the stages
in order and assembles the report document::

    {"schema", "dataset", "folder", "status": "ok" | "failed", "error", "tapeid_version",
     "settings", "stages": {name: section}, "warnings": [{"stage", "message"}], "figures": [...]}

A failing required stage ends the pipeline with ``status = "failed"`` and a one-line ``error``
naming the stage (never a traceback). An optional stage (``diagnose``, ``tune``) that is not
available or fails leaves a warning and the report goes on.

Stages: `validate` (read the dataset, operating point, excitation), `identify` (FRF with 95%
bands and the K, D, tau fit with standard errors and CRLB, residual checks), `diagnose` and `tune`
(`tapeid.diagnose` and ``tapeid.tune``; tune runs only with a tuning spec).
"""

from __future__ import annotations

__all__ = [
    "Context",
    "DEFAULT_STAGES",
    "PipelineResult",
    "Settings",
    "Stage",
    "StageOutput",
    "StageUnavailable",
    "failed_trial_message",
    "run_pipeline",
    "validate_stage",
]

import functools
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from tapeid import __version__
from tapeid.data import has_mat_table, load_dataset, load_mat_dataset
from tapeid.diagnose import diagnose
from tapeid.errors import DatasetError, ParameterError, SolverError, TapeidError
from tapeid.ident import (
    CHI2_2_95,
    DEFAULT_BAND_HZ,
    ESTIMATORS,
    analysis_band,
    assess_dataset,
    fitted_lines,
    identify,
    resolve_parameters,
)
from tapeid.model import PARAMETER_SPECS, PlantParameters
from tapeid.report._summary import clean_message

SCHEMA = "tapeid-report/1"
#: The report's ``--estimator`` settings: the FRF estimators, or "auto" (instrumented when the
#: injected signals d1, d2 are logged, else direct).
ESTIMATOR_CHOICES = ("auto", *ESTIMATORS)
FORMATS = ("html", "pdf", "json")


class StageUnavailable(TapeidError):
    """An optional stage that cannot run in this build or on these data (recorded as a warning)."""


def q(value: Any, unit: str) -> dict:
    """A reported quantity ``{"value": float | None, "unit": unit}``; non-finite values become None."""
    v = float(value)
    return {"value": v if math.isfinite(v) else None, "unit": unit}


def _finite_or_none(x: Any) -> float | None:
    """A float, or None when missing or not finite."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def failed_trial_message(t: Mapping[str, Any]) -> str:
    """The warning of a trial fit that failed (`tapeid.ident.Trial.to_json`)."""
    what = {"add": f"adding {t.get('effect')}", "drop": f"dropping {t.get('effect')}",
            "start": "the starting model"}.get(str(t.get("action")), str(t.get("effect")))
    structure = " + ".join(t.get("structure") or []) or "nominal"
    return (f"the fit {what} (model {structure}) failed: solver {t.get('solver_status')}"
            + (f" ({t['note']})" if t.get("note") else "") + "; it is left out of the comparison")


def count(n: int) -> dict:
    """A count as a quantity (unit ``"1"``)."""
    return {"value": int(n), "unit": "1"}


@dataclass(frozen=True)
class Settings:
    """Settings of a report run; part of the content hash that decides whether a report is up to date.

    Attributes
    ----------
    estimator : {"auto", "instrumented", "direct"}
        FRF estimator; ``auto`` uses the injected noise as instrument when it is logged.
    fit : tuple of str
        Parameters fitted (``auto``, or names as `tapeid.ident.identify` takes them).
    fmin_hz, fmax_hz : float
        Band of the fit [Hz].
    tune_spec : str or None
        A tuning spec (TOML) to tune against the fitted model.
    tune_spec_text : str
        Its contents (hashed, so a changed spec redoes the reports).
    formats : tuple of str
        Files written: any of ``html``, ``pdf``, ``json`` (report.json is always written: it is the
        record of the run).
    strict_clock : bool
        Refuse a dataset whose clock has jitter, gaps or repeated stamps instead of reading it as it
        is (`tapeid.data.load_dataset`'s ``strict_clock``).
    """

    estimator: str = "auto"
    fit: tuple[str, ...] = ("auto",)
    fmin_hz: float = DEFAULT_BAND_HZ[0]
    fmax_hz: float = DEFAULT_BAND_HZ[1]
    tune_spec: str | None = None
    tune_spec_text: str = ""
    formats: tuple[str, ...] = FORMATS
    strict_clock: bool = False

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATOR_CHOICES:
            raise ParameterError(f"estimator = {self.estimator!r}; expected one of {', '.join(ESTIMATOR_CHOICES)}")
        object.__setattr__(self, "fit", tuple(self.fit))
        object.__setattr__(self, "formats", tuple(self.formats))
        if not self.fit:
            raise ParameterError("fit: expected at least one parameter name, e.g. K,D,tau")
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise ParameterError(f"--format {','.join(self.formats)!r}: unknown format(s) {bad}; expected a "
                                 f"comma-separated list of {', '.join(FORMATS)}")
        if not (0.0 <= self.fmin_hz < self.fmax_hz) or not math.isfinite(self.fmax_hz):
            raise ParameterError(f"fit band [{self.fmin_hz}, {self.fmax_hz}] Hz; expected 0 <= fmin < fmax < inf")

    def to_json(self) -> dict:
        """The settings as recorded in report.json (the spec's path, not its text)."""
        return {"estimator": self.estimator, "fit": list(self.fit), "fit_band_hz": [self.fmin_hz, self.fmax_hz],
                "tune_spec": self.tune_spec,
                "formats": list(self.formats), **({"strict_clock": True} if self.strict_clock else {})}

    def hash_key(self) -> dict:
        """What of the settings changes a report's content (formats are checked file by file)."""
        d = self.to_json()
        d.pop("formats")
        d["tune_spec"] = self.tune_spec_text if self.tune_spec else None
        return d


@dataclass(frozen=True, eq=False)
class FigureOut:
    """A figure of a report: file stem, caption and the matplotlib Figure.

    ``draw`` is the Figure or a function of no argument that makes it: made when ``figure`` is
    first asked for (a report written as JSON alone draws nothing: neither the figures nor the
    import of matplotlib are paid for), once.
    """

    name: str
    caption: str
    draw: Any

    @functools.cached_property
    def figure(self) -> Any:
        return self.draw() if callable(self.draw) else self.draw


@dataclass(frozen=True, eq=False)
class StageOutput:
    """What a stage produced: the JSON-able ``section``, objects for later stages, figures, warnings."""

    section: Mapping[str, Any]
    objects: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    figures: tuple[FigureOut, ...] = ()
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "objects", MappingProxyType(dict(self.objects)))
        object.__setattr__(self, "figures", tuple(self.figures))
        object.__setattr__(self, "warnings", tuple(self.warnings))


@dataclass(frozen=True, eq=False)
class Context:
    """Input of a stage: the dataset folder, the settings and the earlier stages' outputs by name."""

    path: Path
    settings: Settings
    previous: Mapping[str, StageOutput]

    def need(self, stage: str, key: str) -> Any:
        """Object ``key`` of an earlier ``stage`` (a clear error if that stage did not run)."""
        try:
            return self.previous[stage].objects[key]
        except KeyError:
            raise ParameterError(f"stage order: {key!r} of stage {stage!r} is needed but that stage did not "
                                 f"run before") from None


@dataclass(frozen=True)
class Stage:
    """One step of the pipeline. ``optional`` stages leave a warning instead of failing the report;
    ``needs_tune`` stages run only with a tuning spec."""

    name: str
    func: Callable[[Context], StageOutput]
    optional: bool = False
    needs_tune: bool = False


@dataclass(frozen=True, eq=False)
class PipelineResult:
    """The report document (JSON-able), its figures and the objects exports need (``frf``, ``fit``)."""

    document: Mapping[str, Any]
    figures: tuple[FigureOut, ...]
    objects: Mapping[str, Any]

    @property
    def ok(self) -> bool:
        return self.document["status"] == "ok"


# ----------------------------------------------------------------------------------- stages


def open_dataset(path: Path, strict_clock: bool = False):
    """Load a dataset folder: CSV runs (`tapeid.data.load_dataset`) or a ``[mat]`` table (`load_mat_dataset`);
    ``strict_clock``: refuse a clock with jitter, gaps or repeated stamps."""

    if path.is_file():
        raise DatasetError(f"{path}: is a file; a dataset is a folder holding dataset.toml and its runs")
    if not (path / "dataset.toml").is_file():
        raise DatasetError(f"{path}: not a dataset (no dataset.toml in the folder)")
    load = load_mat_dataset if has_mat_table(path) else load_dataset
    return load(path, strict_clock=strict_clock)


def validate_stage(ctx: Context) -> StageOutput:
    """Read and check the dataset; the operating point of the fit; what data went in."""

    ds = open_dataset(ctx.path, ctx.settings.strict_clock)
    toml = ctx.path / "dataset.toml"
    plant = PlantParameters.from_table(ds.plant_table, source=f"{toml} [plant]")
    # the one assessment of the dataset (`tapeid.ident.assess_dataset`): the runs used and excluded,
    # the estimator, the operating point; the identify and diagnose stages read it, not the files
    assessment = assess_dataset(ds, ctx.settings.estimator)
    assessment.check()
    notes = list(assessment.notes)
    used = assessment.dataset
    runs = used.runs_of_kind("noise_injection")
    op = assessment.operating_point
    excitation: dict[str, Any] = {}
    if runs:
        # run by run: the segments of a run split at a gap differ in length from the whole runs
        u_std = np.mean([r.u.std(axis=0) for r in runs], axis=0)
        excitation.update(u1_std=q(u_std[0], "V"), u2_std=q(u_std[1], "V"))
    if runs and all(r.has_excitation for r in runs):
        d_std = np.mean([r.d.std(axis=0) for r in runs], axis=0)
        excitation.update(d1_std=q(d_std[0], "V"), d2_std=q(d_std[1], "V"))
    basis = runs or used.runs
    T = np.concatenate([r.signals["T"] for r in basis])
    if runs and np.min(T) <= 0.0:
        notes.append(f"the tension reaches {np.min(T):.3g} N <= 0: the tape went slack during a noise run, "
                     "the linear model does not hold there")
    if runs and np.min(np.concatenate([r.signals["T"] for r in runs])) <= 0.0:
        notes.append(f"the tension reaches {np.min(T):.3g} N <= 0 in a noise run: the tape went slack there, "
                     "the linear model does not hold")
    kinds = {k: sum(r.kind == k for r in ds.runs) for k in sorted({r.kind for r in ds.runs})}
    n = max(r.n_samples for r in basis)      # the whole runs' (a gap's segments are shorter): the FRF's lines
    section = {
        "name": ds.name, "notes": ds.notes, "format": "mat" if basis[0].file.suffix == ".mat" else "csv",
        "sample_rate_hz": q(ds.sample_rate_hz, "Hz"),
        "runs": count(len(ds.runs)), "noise_runs": count(len(runs)),
        "assessment": assessment.to_json(),
        "runs_by_kind": {k: count(v) for k, v in kinds.items()},
        "samples_per_run": count(n), "run_duration_s": q(n / ds.sample_rate_hz, "s"),
        "resolution_hz": q(ds.sample_rate_hz / n, "Hz"),
        "excitation": excitation,
        "tension_mean": q(T.mean(), "N"),
        "tension_std": q(np.mean([r.signals["T"].std() for r in basis]), "N"),
        "operating_point": {"r1": q(op.r1, "m"), "r2": q(op.r2, "m"), "speed": q(op.speed, "m/s"),
                            "tension": q(op.tension, "N")},
        "plant": {k: q(v, PARAMETER_SPECS[k].unit) for k, v in plant.as_dict().items()},
    }
    others = [r for r in ds.runs if r.kind != "noise_injection"][:3]
    figures = (FigureOut("signals", "Logged tape speed (top) and tension (bottom) of up to three runs other than "
                                    "noise injection, against time from each run's start",
                         lambda: _signals_figure(others, plant.thickness)),) if others else ()
    return StageOutput(section, {"dataset": ds, "plant": plant, "operating_point": op, "assessment": assessment},
                       figures, tuple(notes))


def _signals_figure(runs, thickness: float):
    from matplotlib.figure import Figure  # matplotlib only when a figure is drawn

    fig = Figure(figsize=(6.5, 4.0), layout="constrained")
    ax_v, ax_t = fig.subplots(2, 1, sharex=True)
    for r in runs:
        ax_v.plot(r.t - r.t[0], r.tape_speed(thickness), lw=0.9, label=f"{r.file.name} ({r.kind})")
        ax_t.plot(r.t - r.t[0], r.signals["T"], lw=0.9)
    ax_v.set_title("tape speed V", fontsize=10)
    ax_t.set_title("tension T", fontsize=10)
    ax_v.set_ylabel("tape speed V [m/s]")
    ax_t.set_ylabel("tension T [N]")
    ax_t.set_xlabel("time from the run's start [s]")
    for a in (ax_v, ax_t):
        a.grid(True, alpha=0.3)
    ax_v.legend(fontsize=9)
    return fig


def identify_stage(ctx: Context) -> StageOutput:
    """The identification job of ``tapeid identify`` (`tapeid.ident._identify`): FRF with
    95% bands, the fit (``settings.fit``; ``auto`` selects the lags by likelihood ratio) with
    standard errors and the Cramer-Rao bound; plus residual checks of the fitted model on the FRF."""
    s = ctx.settings
    ds = ctx.need("validate", "dataset")
    assessment = ctx.need("validate", "assessment")
    if assessment.source == "time_fit":
        return identify_logs(ctx)
    notes = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ident = identify(ds, estimator=s.estimator, parameters="auto" if s.fit == ("auto",) else s.fit,
                         band_hz=_band(s, ds), assessment=assessment)
    notes += sorted({str(w.message) for w in caught})
    frf, res = ident.frf, ident.fit
    fj = ident.to_json()
    params = _params_section(ident, fj, ds, notes)
    lin = res.linear_model()
    band = fitted_lines(frf, _band(s, ds), assessment.excluded_hz)  # the fitted lines: no hum band
    g_model = res.frequency_response(band.freqs_hz)  # as the FRF sees the model: exact hold, delays, encoders
    residuals = {}
    for ch in band.channels:
        o, i = band.channel_index(ch)
        r = g_model[:, o, i] - band.channel(ch)
        var = np.maximum(band.variance(ch), 1e-300)
        inside = np.abs(r) <= np.sqrt(CHI2_2_95 * var / 2.0)
        residuals[ch] = {"inside_95": q(inside.mean(), "1"),
                         "normalised_rms": q(np.sqrt(np.mean(np.abs(r) ** 2 / var)), "1")}
    coh = band.coherence
    section = {
        "frf": {"estimator": frf.estimator, "transient": frf.transient, "runs": count(frf.n_runs),
                "frequencies": count(frf.freqs_hz.size), "f_min": q(frf.freqs_hz.min(), "Hz"),
                "f_max": q(frf.freqs_hz.max(), "Hz"),
                "coherence_mean": {o: q(coh[:, k].mean(), "1") for k, o in enumerate(frf.outputs)},
                "coherence_min": {o: q(coh[:, k].min(), "1") for k, o in enumerate(frf.outputs)},
                "condition_number_max": q(band.condition_number.max(), "1")},
        "fit": {**_fit_section(fj, params, lin),
                "band": {"f_min": q(_band(s, ds)[0], "Hz"), "f_max": q(_band(s, ds)[1], "Hz")},
                "hold": q(res.hold, "s") if res.hold else None, "sampling": fj.get("sampling")},
        "residuals": residuals,
    }
    if ident.bias_bound is not None:
        section["direct_bias_bound"] = {o: q(v, "1") for o, v in ident.bias_bound.relative.items()}
    if ident.direct_bias is not None:
        b = ident.direct_bias
        section["direct_bias"] = {ch: {"gain": q(b.gain_db[ch], "dB"), "phase": q(b.phase_deg[ch], "deg")}
                                  for ch in b.gain_db}
    def bode():
        from tapeid import plotting  # matplotlib only when a figure is drawn

        return plotting.bode(frf.select(0.0, 150.0), models={"fitted model": res.frequency_response})

    def coherence():
        from tapeid import plotting  # matplotlib only when a figure is drawn

        return plotting.coherence_plot(frf)

    figures = (FigureOut("bode", "Frequency response of each channel u -> V, T (dots, 95% band shaded) with the "
                                 "fitted model (line); axis limits follow the coherent band, faded points have "
                                 "coherence below 0.5 and are not to be trusted", bode),
               FigureOut("coherence", "Multiple coherence of V and T against frequency: near 1 the estimate is "
                                      "reliable, in the grey band below 0.5 the points are mostly noise", coherence),
               FigureOut("residuals", "Model error divided by the FRF's own 95% radius per channel: values below "
                                      "the dashed line at 1 mean the model lies inside the data's uncertainty",
                         lambda: _residual_figure(band, g_model)))
    return StageOutput(section, {"frf": frf, "fit": res, "linear_model": lin, "identification": ident,
                                 "fit_json": fj},
                       figures, tuple(notes))


def _band(s: Settings, ds) -> tuple[float, float]:
    """The fitted band: the settings' when given, else the one band rule (`tapeid.ident.analysis_band`)."""
    given = (s.fmin_hz, s.fmax_hz) != tuple(DEFAULT_BAND_HZ)
    return analysis_band(ds.sample_rate_hz, (s.fmin_hz, s.fmax_hz) if given else None)


def _fit_section(fj: Mapping[str, Any], params: dict, lin) -> dict:
    """The fit's figures common to a frequency-response and a time-domain fit."""
    return {"params": params,
            "tension_mode_hz": q(fj["tension_mode_hz"], "Hz"),
            "phase_lag_at_mode_deg": q(fj["phase_lag_at_mode_deg"], "deg"),
            "cost": q(fj["cost"], "1"), "dof": count(fj["dof"]),
            "chi2_per_dof": q(2.0 * fj["cost"] / max(fj["dof"], 1), "1"),
            "solver_status": fj["solver_status"],
            "states": count(lin.A.shape[0]), "delay": q(lin.delay, "s"),
            "selection": fj.get("selection", []),
            "structure": fj.get("structure", []),
            "automatic_structure": fj.get("automatic_structure"),
            "adequate": fj.get("adequate"),
            "adequacy": fj.get("adequacy"),
            # what the verdict reads (`tapeid.ident.verdict_of`): the same in every output
            "identifiability": fj.get("identifiability", []),
            "model": fj["model"]}


def _params_section(ident, fj: Mapping[str, Any], ds, notes: list) -> dict:
    """The fitted parameters with their errors, Cramer-Rao bound and bounds; a note for each one at a
    bound or not identifiable, and for each failed trial."""
    res = ident.fit
    params = {}
    _, fitted, _, _ = resolve_parameters(list(res.names), (), ds.plant)
    bounds = {fp.name: fp for fp in fitted}
    for name, p in fj["params"].items():
        se = _finite_or_none(p.get("se"))
        fp = bounds.get(name)
        v = p["value"]
        side = None
        if fp is not None and v <= fp.lower + 1e-9 * max(abs(fp.lower), fp.scale):
            side = "lower"
        elif fp is not None and v >= fp.upper - 1e-9 * max(abs(fp.upper), fp.scale):
            side = "upper"
        elif p.get("at_bound"):
            side = "lower" if fp is None or abs(v - fp.lower) <= abs(v - fp.upper) else "upper"
        params[name] = {"value": v, "se": se, "se_fisher": _finite_or_none(p.get("se_fisher")),
                        "se_runs": _finite_or_none(p.get("se_runs")), "crlb_sd": _finite_or_none(ident.crlb.get(name)),
                        "unit": p["unit"], "at_bound": side is not None, "bound_side": side,
                        "bounds": [_finite_or_none(fp.lower), _finite_or_none(fp.upper)] if fp is not None else None}
        if side is not None:
            notes.append(f"{name} = {v:.6g} {p['unit']} sits at its {side} bound"
                         + (f" [{fp.lower:g}, {fp.upper:g}] {p['unit']}" if fp is not None else "")
                         + ": its standard error is not meaningful there (shown as a bound)")
        elif se is None:
            notes.append(f"{name} is not identifiable from these data (infinite standard error)")
    for t in fj.get("selection", []):
        if t.get("decision") == "failed":
            notes.append(failed_trial_message(t))
    return params


def identify_logs(ctx: Context) -> StageOutput:
    """The identification of a dataset without injection (start-up, steady, other runs): the
    time-domain output-error fit with its parameters, what the runs can and cannot identify, and
    the adequacy against the logged tension's noise floor."""
    s = ctx.settings
    ds = ctx.need("validate", "dataset")
    notes: list[str] = []
    ident = identify(ds, parameters="auto" if s.fit == ("auto",) else s.fit,
                     assessment=ctx.need("validate", "assessment"))
    res = ident.fit
    fj = ident.to_json()
    params = _params_section(ident, fj, ds, notes)
    for v in ident.identifiability:
        if not v.identifiable:
            notes.append(f"{v.name} is not identifiable from these runs: {v.reason}")
    lin = res.linear_model()
    section = {
        "method": "time",
        "fit": {**_fit_section(fj, params, lin), "runs": count(ident.runs),
                "identifiability": fj.get("identifiability", [])},
    }
    return StageOutput(section, {"fit": res, "linear_model": lin, "identification": ident, "fit_json": fj},
                       (), tuple(notes))


def _residual_figure(frf, g_model):
    from matplotlib.figure import Figure  # matplotlib only when a figure is drawn

    fig = Figure(figsize=(6.5, 3.0), layout="constrained")
    ax = fig.subplots()
    for ch in frf.channels:
        o, i = frf.channel_index(ch)
        rho = np.sqrt(CHI2_2_95 * np.maximum(frf.variance(ch), 1e-300) / 2.0)
        ax.semilogx(frf.freqs_hz, np.abs(g_model[:, o, i] - frf.channel(ch)) / rho, lw=0.9, label=ch)
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="95% radius")
    ax.set_yscale("log")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|model - data| / 95% radius")
    # y given: matplotlib's own placement measures every tick label at each draw (`tapeid.plotting.TITLE_Y`)
    ax.set_title("model error per channel, in units of the FRF's 95% radius", fontsize=10, y=1.0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=9, ncol=5)
    return fig


def diagnose_stage(ctx: Context) -> StageOutput:
    """The sim-to-real diagnosis (`tapeid.diagnose.diagnose`): where the nominal model misses, the
    chain of effects that explains it and how far the gap shrinks; the spec's report as the section."""
    ds = ctx.need("validate", "dataset")
    # the one analysis: the identify stage's response, engine and structure, the validate stage's assessment
    ident = ctx.previous["identify"].objects.get("identification") if "identify" in ctx.previous else None
    d = diagnose(ds, assessment=ctx.need("validate", "assessment"), identification=ident)
    section = d.to_json()
    section["values"] = _chain_values(section, ident)
    figures = ()
    if section.get("adequate", True):
        def plot(name: str):
            def draw():
                import tapeid.diagnose as diagnose_package  # its plots import matplotlib: only when drawn

                return getattr(diagnose_package, name)(d)
            return draw

        figures = (FigureOut("diagnosis-channels", "Measured response (dots) of each channel against the nominal "
                             "model, nominal + the best effect and nominal + the whole chain (lines); red shading marks "
                             "where the nominal model misses, faded points have low coherence", plot("plot_channels")),
                   FigureOut("diagnosis-shrink", "Shrink of the misfit when each effect alone is added to the nominal "
                             "model, in ranking order (by score, penalised for added parameters): the first bar is the "
                             "best effect, grey bars are not significant, the dashed line is the whole chain's shrink",
                             plot("plot_shrink")),
                   FigureOut("diagnosis-spectrum", "Each point is one run's tension line at a reel's rotation "
                             "frequency V/(2 pi r), as power over the neighbouring noise floor: points well above 1 "
                             "mean a reel is eccentric", plot("plot_residual_spectrum")))
    notes = [str(w) for w in section.get("warnings", ())]
    notes += [failed_trial_message(t) for t in section.get("selection", []) if t.get("decision") == "failed"]
    return StageOutput(section, {"diagnosis": d}, figures, tuple(notes))


def _chain_values(section: Mapping[str, Any], ident) -> dict:
    """Each chain parameter with the fit's value of the same quantity: ``{effect: {param: {"chain",
    "fit", "fit_name"}}}``. The fit's value is the one the report shows; the chain's is the
    diagnosis's joint refit (with K at the [plant] value when there is no air film, and with the
    effects seen outside the response), used for its misfit."""
    fit = dict(zip(ident.fit.names, map(float, ident.fit.values))) if ident is not None else {}
    out: dict[str, dict] = {}
    for effect, params in (section.get("chain") or {}).get("params", {}).items():
        for k, v in params.items():
            name = "K" if (effect, k) == ("air_entrainment", "K_eff") else \
                "tau" if (effect, k) == ("transport_delay", "tau") else f"{effect}.{k}"
            out.setdefault(effect, {})[k] = {"chain": v, "fit": fit.get(name), "fit_name": name if name in fit else None}
    return out


def tune_stage(ctx: Context) -> StageOutput:
    """Tuning against the fitted model (`tapeid.tune`): the spec ``--tune SPEC.toml`` on the
    plant set of the identify stage's fit, verified independently; the tuned design's loops
    (numerator and denominator in s) go into the section."""
    from tapeid.control import design_to_dict  # only with --tune: identify and diagnose never need tapeid.control
    from tapeid.tune import load_spec, plant_set_for, tune  # only with --tune: its import is a fifth of a second

    spec = load_spec(ctx.settings.tune_spec)
    fit = ctx.need("identify", "fit")
    result = tune(spec, plant_set_for(spec, fit, str(ctx.path)))
    doc = result.to_json()
    cross = doc["crossover_rad_s"]
    section = {"crossover_rad_s": cross["tension_loop"], "crossover_by_loop": cross,
               "start_crossover_rad_s": doc["start_crossover_rad_s"], "margins": doc["margins"],
               "start_margins": doc["start_margins"], "stable": doc["stable"],
               "solver_status": doc["solver_status"], "iterations": doc["iterations"],
               "elapsed_s": doc["elapsed_s"], "design": design_to_dict(result.tuned)}
    return StageOutput(section, {"tuned": result})


DEFAULT_STAGES: tuple[Stage, ...] = (
    Stage("validate", validate_stage),
    Stage("identify", identify_stage),
    Stage("diagnose", diagnose_stage, optional=True),
    Stage("tune", tune_stage, optional=True, needs_tune=True),
)


# ----------------------------------------------------------------------------------- runner


def error_message(exc: BaseException) -> str:
    """One line for the user: the message of a tapeid error, or the type and message of a bug."""
    if isinstance(exc, (SolverError, TapeidError)):
        return clean_message(str(exc))
    if isinstance(exc, (OSError, MemoryError)):
        return clean_message(f"{type(exc).__name__}: {exc}")
    return clean_message(f"internal error ({type(exc).__name__}): {exc}")


def run_pipeline(path: str | Path, settings: Settings = Settings(), stages: Sequence[Stage] = DEFAULT_STAGES,
                 label: str | None = None,
                 on_stage: Callable[[str, int, int], None] | None = None) -> PipelineResult:
    """Run ``stages`` on the dataset folder ``path``; never raises for bad data (see the module docstring).

    ``on_stage(name, index, total)`` is called before each stage (progress reporting).
    KeyboardInterrupt and SystemExit pass through.
    """
    path = Path(path)
    active = [st for st in stages if not st.needs_tune or settings.tune_spec]
    done: dict[str, StageOutput] = {}
    sections: dict[str, Any] = {}
    notes: list[dict] = []
    figures: list[FigureOut] = []
    status, error = "ok", None
    for k, st in enumerate(active):
        if on_stage is not None:
            on_stage(st.name, k, len(active))
        try:
            out = st.func(Context(path, settings, MappingProxyType(dict(done))))
        except StageUnavailable as exc:
            sections[st.name] = {"available": False, "reason": str(exc)}
            notes.append({"stage": st.name, "message": str(exc)})
            continue
        except Exception as exc:  # noqa: BLE001 - every failure becomes a line in the report
            if st.optional:
                sections[st.name] = {"available": False, "reason": error_message(exc)}
                notes.append({"stage": st.name, "message": f"{st.name} failed: {error_message(exc)}"})
                continue
            status, error = "failed", f"{st.name}: {error_message(exc)}"
            break
        done[st.name] = out
        sections[st.name] = dict(out.section)
        notes += [{"stage": st.name, "message": clean_message(m)} for m in out.warnings]
        figures += out.figures
    name = label or path.name
    val = done.get("validate")
    doc = {"schema": SCHEMA, "dataset": name, "name": val.section["name"] if val else name,
           "folder": str(path), "status": status, "error": error, "tapeid_version": __version__,
           "settings": settings.to_json(), "stages": sections, "warnings": notes,
           "figures": [{"name": f.name, "caption": f.caption, "file": f"figures/{f.name}.png"} for f in figures
                       if {"html", "pdf"} & set(settings.formats)]}
    objects = {k: v for out in done.values() for k, v in out.objects.items()}
    return PipelineResult(doc, tuple(figures), MappingProxyType(objects))
