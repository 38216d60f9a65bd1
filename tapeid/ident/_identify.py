"""The identification job: a dataset in, the MIMO FRF and a fitted model with its uncertainty out.

`identify` estimates the frequency response of the noise-injection runs (Appendix B; the
instrumented estimator by default) and fits the one CasADi model's exact sampled-data response to
it with the fitting engine (`tapeid.ident._engine`): K and D always, and the structure — the
input delay, the measurement delay, the sensor and amplifier lags, the torque-constant ratio, the
tension-sensor gain: every effect the registry says the response sees —
chosen by the engine's selection (`tapeid.ident._selection`: nested trials from the parent's
optimum, forward selection by a penalised likelihood ratio, backward elimination), or given by
the caller. The result says whether the fit is adequate (the chi-square gate), carries every
trial of the selection, and gives each parameter two standard errors: from the Fisher
information and from the scatter between runs (delete-one-run jackknife); ``se`` is the larger.

A multisine dataset (a ``[multisine]`` table, `tapeid excite`) gives its periodic FRF instead: the
periods averaged, the noise covariance from their scatter (no window, no leakage) and, with
several realisations, the covariance from the realisations' scatter; the same engine fits it, and
the jackknife leaves out one realisation at a time. A dataset without injection (start-up, steady
and other operating runs only) is fitted in the time domain (`tapeid.ident._fit_logs`), which also
says which parameters such runs can and cannot identify.
The edge writes the result (`tapeid.artefacts.write_identification`: the FRF as NPZ and CSV, the
fit as JSON and the figures of `Identification.bode_figure` and the FRF's coherence).
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_BAND_HZ",
    "DirectBound",
    "Identification",
    "analysis_band",
    "fitted_lines",
    "identify",
    "leave_one_out",
    "operating_point_of",
    "slots_of",
]

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tapeid.data import Dataset, load_dataset
from tapeid.errors import DatasetError, ParameterError
from tapeid.ident._assessment import DataAssessment, assess_dataset
from tapeid.ident._engine import (
    EngineProblem,
    ProblemData,
    Solution,
    engine_problem,
    engine_slots,
    inverse_fisher,
    plant_model_of,
    slot_bounds,
    slot_unit,
)
from tapeid.ident._estimators import estimate_frf, leave_one_out_arrays, run_arrays
from tapeid.ident._fit_result import PARAMETER_ALIASES, FitResult, display_name
from tapeid.ident._frf import FrequencyResponse
from tapeid.ident._periodic import analyze_multisine, analyze_periodic, multisine_arrays
from tapeid.ident._selection import COVARIANCE_FACTOR, Adequacy, Selector, assess_adequacy, candidate_slots
from tapeid.ident._summary import identification_summary
from tapeid.model import EFFECTS, OperatingPoint

#: Always fitted: the tape's spring constant and damping.
REQUIRED_SLOTS: tuple[str, ...] = ("K", "D")


def start_effects() -> tuple[str, ...]:
    """The structure the selection starts from: the input delay (every drive has some; the
    backward elimination drops it when the data do not ask for it)."""
    return tuple(name for name, cls in EFFECTS.items() if cls.input_delay and name in candidate_slots())


def candidates() -> tuple[str, ...]:
    """The effects the automatic selection may add: every candidate of the selection whose slots
    are not always fitted (K is, so air entrainment is no separate candidate here: the fitted K
    is the spring constant with the air film)."""
    return tuple(name for name, slots in candidate_slots().items() if not set(slots) <= set(REQUIRED_SLOTS))


#: The registry's start structure and candidates at import (`identify` asks when it runs).
START_EFFECTS: tuple[str, ...] = start_effects()
CANDIDATES: tuple[str, ...] = candidates()
#: Default fitted band [Hz]: below 2 Hz the loops' integrators reject the injection (the lines
#: carry little information and most of the LPM's edge effects); above 150 Hz the coherence of
#: the tension channels falls off on the paper's experiment.
DEFAULT_BAND_HZ = (2.0, 150.0)
#: Without a band given, its top stays below this fraction of the Nyquist frequency (the response
#: next to Nyquist is as much the sampling's as the plant's).
TOP_FRACTION = 0.8


def analysis_band(sample_rate_hz: float, band_hz: Sequence[float] | None = None) -> tuple[float, float]:
    """The one band rule of the analysis (identify's fit, the diagnosis's evidence): the caller's band
    as given, else `DEFAULT_BAND_HZ` with its top below `TOP_FRACTION` of the Nyquist frequency."""
    if band_hz is not None:
        return float(band_hz[0]), float(band_hz[1])
    lo, hi = DEFAULT_BAND_HZ
    return float(lo), float(min(hi, TOP_FRACTION * sample_rate_hz / 2))


def fitted_lines(frf: FrequencyResponse, band_hz: Sequence[float],
                 excluded_hz: Sequence[tuple[float, float]] = ()) -> FrequencyResponse:
    """The lines of ``frf`` the analysis fits and the diagnosis compares models with: those in
    ``band_hz`` (`analysis_band`) outside the assessment's ``excluded_hz`` (the mains-hum lines,
    `tapeid.ident.DataAssessment.excluded_hz`). The one selection of every fit's lines: identify's
    fit, its run replicates and the diagnosis's evidence (`tapeid.diagnose`)."""
    return frf.without(excluded_hz).select(float(band_hz[0]), float(band_hz[1]))


@dataclass(frozen=True)
class DirectBias:
    """Median difference of the paper's direct estimator from the instrumented one over a band.

    ``gain_db`` and ``phase_deg`` per channel (``"u1->T"``, ...): direct minus instrumented.
    """

    band_hz: tuple[float, float]
    gain_db: dict
    phase_deg: dict


@dataclass(frozen=True)
class DirectBound:
    """The bound of the direct estimator's closed-loop bias, from the coherence (no injection logged).

    Under feedback the noise v at the outputs reaches the inputs, and the direct estimate
    S_yu/S_uu is off by S_vu/S_uu; by Cauchy-Schwarz abs(S_vu)^2 <= S_vv S_uu, and with S_vv the
    part of the output the inputs do not explain, (1 - gamma^2) S_yy, the relative error is at most
    sqrt((1 - gamma^2)/gamma^2) (gamma^2 the output's multiple coherence with the inputs).
    ``relative`` per output (``"V"``, ``"T"``): that bound's median over ``band_hz``.
    """

    band_hz: tuple[float, float]
    relative: dict

    def to_json(self) -> dict:
        return {"band_hz": list(self.band_hz), "relative": {k: float(v) for k, v in self.relative.items()},
                "rule": "median over the band of sqrt((1 - coherence)/coherence), coherence the output's "
                        "multiple coherence with u (Cauchy-Schwarz on the noise fed back)"}


def direct_bound(frf: FrequencyResponse, band_hz: tuple[float, float]) -> DirectBound:
    """The closed-loop bias bound of a direct estimate over ``band_hz`` (`DirectBound`)."""
    band = frf.select(*band_hz)
    coh = np.clip(np.asarray(band.coherence, float), 1e-6, 1.0)
    rel = np.sqrt((1.0 - coh) / coh)
    return DirectBound(tuple(float(b) for b in band_hz),
                       {o: float(np.median(rel[:, k])) for k, o in enumerate(band.outputs)})


@dataclass(frozen=True)
class Identification:
    """What `identify` produced.

    Attributes
    ----------
    dataset : str
        The dataset's name.
    frf : FrequencyResponse
        The estimate the fit used (``estimator``).
    fit : FitResult
        The fitted model (values, standard errors, covariance, cost, status).
    operating_point : OperatingPoint
        Speed and tension of the ``[operating_point]`` table, radii the mean over the runs.
    direct_bias : DirectBias or None
        The direct estimator's bias against the instrumented one (None when the runs carry no
        injected signal, so there is nothing to compare with).
    selection : tuple of Trial
        Every fit the structure selection made (start, additions, removals), with values, cost,
        status and decision; for a given structure, its one fit.
    crlb : dict
        Cramer-Rao lower bound of the standard error of each parameter for this experiment (the
        Fisher information at the estimate with the FRF's covariance).
    adequacy : Adequacy
        The adequacy gate of the final fit (``adequacy.adequate``; the reason when it is not).
    identifiability : tuple of Identifiability
        For a time-domain fit of runs without injection: whether the runs identify each probed
        parameter, with its Cramer-Rao bound and the reason (`tapeid.ident._fit_logs`); empty for
        a frequency response.
    structure : tuple of str
        The effects of the final model.
    automatic : bool
        The structure was selected (``parameters="auto"``), not given.
    """

    dataset: str
    frf: FrequencyResponse | None
    fit: FitResult
    operating_point: OperatingPoint
    direct_bias: DirectBias | None
    selection: tuple
    crlb: dict
    adequacy: Adequacy | None = None
    structure: tuple = ()
    automatic: bool = False
    identifiability: tuple = ()
    runs: int = 0
    observed: Mapping = field(default_factory=dict)  # time-domain fit: parameter -> where the runs observe it
    #: the dataset's assessment (runs used and excluded, and why; `tapeid.ident._assessment`)
    assessment: DataAssessment | None = None
    #: the direct estimator's closed-loop bias bound (runs without the injection logged)
    bias_bound: DirectBound | None = None
    #: the engine problem, its data and the selector the fit was made with (for the diagnosis, which
    #: reuses them: one response, one engine); not part of the JSON
    engine: tuple | None = None

    @property
    def adequate(self) -> bool:
        return bool(self.adequacy is None or self.adequacy.adequate)

    def __repr__(self) -> str:  # the verdict, structure and parameter table, not the arrays
        return identification_summary(self)

    def to_json(self) -> dict:
        """The JSON object of ``tapeid identify --json`` (without ``files``)."""
        doc = self.fit.to_json()
        doc["dataset"] = self.dataset
        doc["estimator"] = "output-error" if self.frf is None else self.frf.estimator
        # an infinite bound (the data carry nothing on the parameter) is null, and the params' se_reason says why
        doc["crlb"] = {k: float(v) if math.isfinite(v) else None for k, v in self.crlb.items()}
        doc["structure"] = list(self.structure)
        doc["automatic_structure"] = bool(self.automatic)
        doc["selection"] = [t.to_json() for t in self.selection]
        if self.adequacy is not None:
            doc["adequate"] = bool(self.adequacy.adequate)
            doc["adequacy"] = self.adequacy.to_json()
        if self.identifiability:
            doc["identifiability"] = [i.to_json() for i in self.identifiability]
        for name, where in self.observed.items():  # the operating point each parameter was observed at
            if name in doc["params"]:
                doc["params"][name]["observed_at"] = where.to_json()
        if self.direct_bias is not None:
            doc["direct_bias"] = {"band_hz": list(self.direct_bias.band_hz),
                                  "gain_db": self.direct_bias.gain_db, "phase_deg": self.direct_bias.phase_deg}
        if self.bias_bound is not None:
            doc["direct_bias_bound"] = self.bias_bound.to_json()
        op = self.operating_point
        doc["operating_point"] = {"r1": float(op.r1), "r2": float(op.r2), "speed": float(op.speed),
                                  "tension": float(op.tension)}
        if self.assessment is not None:
            doc["assessment"] = self.assessment.to_json()
            doc["notes"] = list(self.assessment.notes)
        return doc

    def bode_figure(self):
        """The measured FRF up to 150 Hz with its 95 % bands and the fitted model: a matplotlib Figure."""
        shown = self.frf.select(0.0, 150.0)
        fig = shown.plot(model={"fitted model": lambda f: self.fit.frequency_response(f)})
        fig.suptitle(f"{self.dataset}: measured FRF (95 % bands) and the fitted model")
        return fig


def operating_point_of(dataset: Dataset, runs: Sequence | None = None) -> OperatingPoint:
    """The operating point of ``runs`` (default: the noise-injection runs): set-points from the
    dataset, radii averaged over the runs."""
    runs = dataset.runs_of_kind("noise_injection") if runs is None else tuple(runs)
    if not runs:
        kinds = ", ".join(sorted({r.kind for r in dataset.runs})) or "none"
        raise DatasetError(f"{dataset.path}: no noise_injection runs (runs present: {kinds}); K, D, the delays, the "
                           "lags and the torque ratio are identified from the frequency response of noise-injection "
                           "runs (Appendix B), which these runs cannot give: record at least two with the injected "
                           "noise logged as d1, d2")
    op = dataset.operating_point or {}
    missing = [k for k in ("speed", "tension") if k not in op]
    if missing:
        raise DatasetError(f"{dataset.path / 'dataset.toml'}: [operating_point] lacks {', '.join(missing)}; "
                           f"expected the speed [m/s] and tension [N] the controller held")
    th = dataset.plant.thickness
    r1 = float(np.mean([r.radii(th)[0].mean() for r in runs]))
    r2 = float(np.mean([r.radii(th)[1].mean() for r in runs]))
    return OperatingPoint(r1=r1, r2=r2, speed=float(op["speed"]), tension=float(op["tension"])).validated(dataset.plant)


def direct_bias(dataset: Dataset, instrumented: FrequencyResponse, band_hz=(2.0, 100.0)) -> DirectBias:
    """The direct estimator's median gain [dB] and phase [deg] difference from the instrumented one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        direct = estimate_frf(dataset, estimator="direct")
    f = instrumented.freqs_hz
    common = np.intersect1d(f, direct.freqs_hz)
    sel = common[(common >= band_hz[0]) & (common <= band_hz[1])]
    ii, jd = np.searchsorted(f, sel), np.searchsorted(direct.freqs_hz, sel)
    gain, phase = {}, {}
    for ch in instrumented.channels:
        ratio = direct.channel(ch)[jd] / instrumented.channel(ch)[ii]
        gain[ch] = float(np.median(20 * np.log10(np.abs(ratio))))
        phase[ch] = float(np.median(np.angle(ratio, deg=True)))
    return DirectBias(tuple(band_hz), gain, phase)


def slots_of(parameters: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(slots, effects)`` for user-given parameter names (``K``, ``D``, ``tau``, ``sensor_lag``,
    ``amplifier_lag``, ``measurement_delay``, ``Kt_ratio``, ``sensor_gain``, ``beta``, ``Kt``,
    ``J_m`` or ``effect.param``); an unknown or unidentifiable name is refused with the valid list."""
    slots, effects = [], []
    all_slots = engine_slots()
    for name in parameters:
        if not isinstance(name, str):
            raise ParameterError(f"parameter name {name!r} is not a string")
        key = PARAMETER_ALIASES.get(name, name)
        if key not in all_slots:
            valid = sorted({display_name(s) for s in all_slots}
                           | {k for k, v in PARAMETER_ALIASES.items() if v in all_slots})
            raise ParameterError(f"parameter {name!r} cannot be identified from the frequency response; "
                                 f"valid names are {', '.join(valid)}")
        if key in slots:
            raise ParameterError(f"parameter {name!r} is listed twice")
        slots.append(key)
        effect = key.partition(".")[0] if "." in key else None
        if effect and effect not in effects:
            effects.append(effect)
    return slots, effects


def check_excitation(frf: FrequencyResponse, name: str) -> None:
    """Refuse a response that cannot identify the plant: no coherent line in the band."""
    coh = np.asarray(frf.coherence)
    if coh.size and np.all(~np.isfinite(coh) | (coh < 0.05)):
        raise DatasetError(f"{name}: no line of the fitted band has a coherence above 0.05; the injection does not "
                           "excite the plant there, so K, D and the delays cannot be identified (record noise-"
                           "injection runs with the injection switched on, Appendix B)")


def _result(problem: EngineProblem, data: ProblemData, sol: Solution, members: Sequence[str], hold: float,
            op: OperatingPoint, se_runs: np.ndarray | None) -> FitResult:
    from_slots = list(sol.free)
    cov = inverse_fisher(problem.fisher(sol, data))
    se_f = np.sqrt(np.maximum(np.diag(cov), 0.0))
    se_r = np.full(len(from_slots), np.nan) if se_runs is None else np.asarray(se_runs, float)
    se = np.where(np.isfinite(se_r), np.maximum(se_f, se_r), se_f)
    values = np.array([sol.value(s) for s in from_slots])
    at_bound = []
    for s, v in zip(from_slots, values):
        lo, hi = slot_bounds(s, data.plant)
        at_bound.append(bool(abs(v - lo) <= 1e-6 * max(abs(lo), abs(hi), 1e-12)
                             or abs(v - hi) <= 1e-6 * max(abs(lo), abs(hi), 1e-12)))
    pm = plant_model_of(sol, data.plant, op, hold, problem.velocity_average, members)
    return FitResult(tuple(display_name(s) for s in from_slots), values, se, tuple(slot_unit(s) for s in from_slots),
                     cov, float(sol.cost), problem.n_res - len(from_slots), sol.status, pm.plant, dict(pm.values),
                     tuple(pm.effects), pm.tension_gain, op, "frequency", hold, problem.velocity_average,
                     se_f, se_r, tuple(at_bound))


def leave_one_out(problem: EngineProblem, data: ProblemData, dataset: Dataset, estimator: str,
                  select: Callable[[FrequencyResponse], FrequencyResponse]) -> tuple[ProblemData, ...]:
    """The dataset's FRF without each of its runs in turn, reduced by ``select`` to the fitted
    lines and packed for the engine (the jackknife's replicates); empty with fewer than 4 runs."""
    u, y, d = run_arrays(dataset, estimator)
    M = len(u)
    if M < 4:
        return ()
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        estimates = [select(f) for f in leave_one_out_arrays(u, y, d, dataset.sample_rate_hz, estimator)]
    for frf_i in estimates:
        if len(frf_i.freqs_hz) != len(problem.freqs) or not np.allclose(frf_i.freqs_hz, problem.freqs):
            return ()
        out.append(problem.with_response(data, frf_i.response, frf_i.covariance))
    return tuple(out)


def periodic_covariance_factor(realisations: int, n_channels: int) -> float | None:
    """The expected 2V/nu of a right model fitted with a periodic FRF's covariance.

    With two or more realisations the covariance is the sample covariance of the realisations'
    estimates (nu = M - 1 degrees of freedom, p = ``n_channels`` complex dimensions), independent of
    their mean; then E[r^H S^-1 r] = p nu/(nu - p) instead of p (the inverse complex Wishart).
    With one realisation it is the periods' scatter over many degrees of freedom: the
    noise-injection `COVARIANCE_FACTOR` is kept. None when nu <= p: the scatter of so few
    realisations does not fix the covariance well enough to judge a fit by (no adequacy gate).
    """
    if realisations < 2:
        return COVARIANCE_FACTOR
    nu = realisations - 1
    return nu / (nu - n_channels) if nu > n_channels else None


def multisine_runs(dataset: Dataset) -> tuple:
    """The runs of a multisine dataset that carry an excitation block (`tapeid.ident._periodic.multisine_arrays`)."""
    return tuple(r for r in dataset.runs if r.multisine_block is not None)


def leave_one_realisation_out(problem: EngineProblem, data: ProblemData, dataset: Dataset,
                              select: Callable[[FrequencyResponse], FrequencyResponse]) -> tuple[ProblemData, ...]:
    """The periodic FRF of a multisine dataset without each realisation (a set of random phases,
    one run per excitation block) in turn, packed for the engine: the jackknife's replicates over
    the independent parts of a multisine experiment; empty with fewer than 4 realisations."""
    u, y, d, period, blocks, reals = multisine_arrays(dataset)
    names = sorted(set(reals))
    if len(names) < 4:
        return ()
    lines = dataset.multisine.get("lines")
    out = []
    for m in names:
        keep = np.array([r != m for r in reals])
        frf_m = select(analyze_periodic(u[keep], y[keep], d[keep], period, dataset.sample_rate_hz, lines=lines,
                                        blocks=[b for b, k in zip(blocks, keep) if k],
                                        realisations=[r for r, k in zip(reals, keep) if k]).frf)
        if len(frf_m.freqs_hz) != len(problem.freqs) or not np.allclose(frf_m.freqs_hz, problem.freqs):
            return ()
        out.append(problem.with_response(data, frf_m.response, frf_m.covariance))
    return tuple(out)


def identify(dataset: Dataset | str | Path, estimator: str = "auto",
             parameters: Sequence[str] | str = "auto", band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
             progress: Callable[[str], None] | None = None, jackknife: bool = True,
             assessment: DataAssessment | None = None, frf: FrequencyResponse | None = None) -> Identification:
    """Estimate the FRF of ``dataset``'s noise-injection runs (or the periodic FRF of its multisine
    runs) and fit the model to it; a dataset without injection is fitted in the time domain
    (`identify_logs`).

    Parameters
    ----------
    dataset : Dataset or path
        A loaded dataset or its folder (read with `tapeid.data.load_dataset`).
    estimator : str
        ``"auto"`` (the default: instrumented when every usable noise run logs its injection d,
        else direct, as the assessment chooses), ``"instrumented"`` (uses the logged injection d)
        or ``"direct"`` (the paper's Appendix B estimator; biased under feedback, its bound reported).
    parameters : ``"auto"`` or names
        ``"auto"``: K, D and the structure the engine's selection finds (module doc). Names:
        exactly these (``K``, ``D``, ``tau``, ``measurement_delay``, ``sensor_lag``,
        ``amplifier_lag``, ``Kt_ratio``, ``sensor_gain``, ``beta``, ``Kt``, ``J_m``).
    band_hz : (float, float)
        The fitted band [Hz]; its top must lie below the Nyquist frequency of the dataset.
    progress : callable, optional
        Called with one line per stage.
    jackknife : bool
        Also estimate the standard errors from the scatter between runs (the automatic selection
        always uses that scatter to judge an effect's significance).
    assessment : DataAssessment, optional
        The dataset's assessment (`tapeid.ident.assess_dataset`), when the caller made it; by
        default it is made here. Excluded runs are left out; a refusal raises.
    frf : FrequencyResponse, optional
        The response of the assessment's noise runs, when the caller estimated it.

    Returns
    -------
    Identification
        The FRF, the fitted plant (values, standard errors, structure), its adequacy and the
        selection's trials.

    Raises
    ------
    DatasetError
        No usable run (no noise injection, no multisine table and no start-up, steady or other
        run), no operating point, no coherent line.
    ParameterError
        An unknown or unidentifiable parameter name, a band outside (0, Nyquist).
    SolverError
        The start structure could not be fitted from any start (the status is named).

    Examples
    --------
    The bare model of section II (its ``[plant]`` table: K = 2009.7 N/m, D = 2 N s/m) fitted for
    K and D alone; the engine is built once per frequency grid (about a second), the fit takes a
    fraction of that:

    >>> from tapeid.ident import identify
    >>> res = identify("datasets/nominal-noise", parameters=["K", "D"], jackknife=False)
    >>> round(res.fit.params["K"]), round(res.fit.params["D"], 2), res.structure, res.adequate
    (2011, 2.0, (), True)
    >>> res.fit.standard_errors["K"] < 1.0
    True
    """
    say = progress or (lambda text: None)
    loaded = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
    if estimator not in ("auto", "instrumented", "direct"):
        raise ParameterError(f"estimator = {estimator!r}; expected 'auto', 'instrumented' or 'direct'")
    lo, hi = (float(b) for b in band_hz)
    nyquist = loaded.sample_rate_hz / 2
    if not (0 <= lo < hi and math.isfinite(hi)):
        raise ParameterError(f"band_hz = {band_hz!r}; expected 0 <= low < high [Hz]")
    if hi >= nyquist:
        raise ParameterError(f"band_hz = ({lo:g}, {hi:g}) Hz: the top must lie below the Nyquist frequency "
                             f"{nyquist:g} Hz of {loaded.name} (sample rate {loaded.sample_rate_hz:g} Hz)")
    if parameters != "auto":
        names = [parameters] if isinstance(parameters, str) else list(parameters)
        slots, effects = slots_of(names)
    if assessment is None:
        assessment = assess_dataset(loaded, estimator)
    assessment.check()
    for line in assessment.notes:
        say(f"{loaded.name}: {line}")
    ds = assessment.dataset
    op = assessment.operating_point
    if assessment.source == "time_fit":
        return identify_logs(ds, parameters, say, assessment)
    periodic = assessment.source == "multisine"
    bound = None
    if frf is not None:
        bias = None
        factor = COVARIANCE_FACTOR
        estimator = frf.estimator
    elif periodic:
        # whole periods of a periodic excitation: the periods averaged, the noise covariance
        # from their scatter (no window, no leakage), the distortion from the unexcited lines
        runs = multisine_runs(ds)
        say(f"{ds.name}: periodic FRF of {len(runs)} multisine runs ({ds.multisine['period_samples']} samples a period)")
        analysis = analyze_multisine(ds)
        frf, bias = analysis.frf, None
        factor = periodic_covariance_factor(analysis.realisations, frf.n_inputs * frf.n_outputs)
    else:
        estimator = assessment.estimator
        say(f"{ds.name}: FRF ({estimator}) of {len(ds.runs_of_kind('noise_injection'))} noise-injection runs")
        frf = estimate_frf(ds, estimator=estimator)
        bias = direct_bias(ds, frf) if estimator == "instrumented" else None
        factor = COVARIANCE_FACTOR
    excluded = assessment.excluded_hz
    if frf.estimator == "direct" and not periodic:
        bound = direct_bound(frf.without(excluded), (lo, hi))
    band = fitted_lines(frf, (lo, hi), excluded)
    for a, b in excluded:
        say(f"{ds.name}: {a:.4g}-{b:.4g} Hz left out of the fit (mains hum)")
    if len(band.freqs_hz) < 8:
        raise ParameterError(f"band_hz = ({lo:g}, {hi:g}) Hz holds {len(band.freqs_hz)} lines of the FRF; "
                             "expected at least 8")
    check_excitation(band, ds.name)
    hold = 1.0 / ds.sample_rate_hz
    say(f"{ds.name}: building the fitting engine ({len(band.freqs_hz)} lines; once per grid)")
    problem = engine_problem(band.freqs_hz, hold, ds.plant, op)
    data = problem.data(band.response, band.covariance, ds.plant, op)
    replicates = ()
    if jackknife or parameters == "auto":
        def select(f: FrequencyResponse) -> FrequencyResponse:
            return fitted_lines(f, (lo, hi), excluded)

        replicates = leave_one_realisation_out(problem, data, ds, select) if periodic \
            else leave_one_out(problem, data, ds, estimator, select)
    if parameters == "auto":
        selector = Selector(problem, data, REQUIRED_SLOTS, progress=lambda t: say(f"{ds.name}: {t}"),
                            replicates=replicates)
        sel = selector.run(list(start_effects()), candidates())
        members, sol, trials = sel.members, sel.solution, sel.trials
    else:
        required = [s for s in slots if "." not in s]
        selector = Selector(problem, data, required, replicates=replicates)
        say(f"{ds.name}: fitting {', '.join(names)}")
        sel = selector.fit_given(effects, slots)
        members, sol, trials = sel.members, sel.solution, sel.trials
    adequacy = None if factor is None else assess_adequacy(problem, data, sol, problem.n_res - len(sol.free),
                                                           band.response, band.covariance, factor)
    se_runs = None
    if jackknife:
        say(f"{ds.name}: standard errors from the scatter between runs (jackknife)")
        se_runs = selector.jackknife(sol)
    result = _result(problem, data, sol, members, hold, op, se_runs)
    crlb = {n: float(math.sqrt(max(result.covariance[i, i], 0.0))) for i, n in enumerate(result.names)}
    return Identification(ds.name, frf, result, op, bias, tuple(trials), crlb, adequacy, tuple(members),
                          parameters == "auto", assessment=assessment, bias_bound=bound,
                          engine=(problem, data, replicates, sol))


def identify_logs(ds: Dataset, parameters: Sequence[str] | str = "auto",
                  progress: Callable[[str], None] | None = None,
                  assessment: DataAssessment | None = None) -> Identification:
    """The time-domain output-error fit of a dataset without injection (start-up, steady and other
    operating runs; `tapeid.ident._fit_logs`), reported as `identify` reports a frequency response."""
    from tapeid.ident._fit_logs import fit_logs, fittable  # on first use: a response fit never needs it (~25 ms)
    from tapeid.ident._logs_problem import log_runs  # on first use, as _fit_logs
    runs = log_runs(ds)
    steady = [r for r in runs if r.kind == "steady"]
    op = assessment.operating_point if assessment is not None else operating_point_of(ds, steady or runs)
    if parameters != "auto":
        names = [parameters] if isinstance(parameters, str) else list(parameters)
        for name in names:
            key = PARAMETER_ALIASES.get(name, name) if isinstance(name, str) else name
            if key not in fittable():
                raise ParameterError(f"parameter {name!r} cannot be identified from runs without injection; valid "
                                     f"names are {', '.join(sorted(display_name(k) for k in fittable()))}")
        parameters = names
    res = fit_logs(ds, op, parameters, progress)
    crlb = {n: float(s) for n, s in zip(res.fit.names, res.fit.se_fisher)}
    return Identification(ds.name, None, res.fit, op, None, res.trials, crlb, res.adequacy, res.structure,
                          parameters == "auto", res.identifiability, len(res.runs), observed=res.observed,
                          assessment=assessment)

