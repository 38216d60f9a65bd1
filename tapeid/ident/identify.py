"""The identification job: a dataset in, the MIMO FRF and a fitted model with its uncertainty out.

`identify` estimates the frequency response of the noise-injection runs (Appendix B; the
instrumented estimator by default), fits the one CasADi model's sampled-data response to it
(`FrequencyDomainFit`), and measures the bias of the paper's direct estimator against the
instrumented one. `write_identification` saves the FRF (NPZ, CSV), the fit (JSON) and the figures.

Parameter selection. K, D and the delay tau are always fitted. With ``parameters="auto"`` (the
default) the optional lags of the tension path, ``sensor_lag`` and ``amplifier_lag``, are added
one at a time (forward selection) while each lowers the ML cost significantly: a likelihood-ratio
test, ``2 (cost_without - cost_with) > chi2(1 dof, 1 - ALPHA)``. A lag that the data do not ask
for is left out, so a nominal dataset gets K, D and tau only.
"""

from __future__ import annotations

import gc
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy import stats

from tapeid.atomic import atomic_open, write_json
from tapeid.data.dataset import Dataset, load_dataset
from tapeid.errors import DatasetError, ParameterError, SolverError
from tapeid.ident.fit import FitResult, FrequencyDomainFit
from tapeid.ident.frf import FrequencyResponse, estimate_frf
from tapeid.model.parameters import OperatingPoint

#: Always fitted.
BASE_PARAMETERS: tuple[str, ...] = ("K", "D", "tau")
#: Candidates of the automatic selection, tried in this order.
OPTIONAL_PARAMETERS: tuple[str, ...] = ("sensor_lag", "amplifier_lag")
#: Significance level of the likelihood-ratio test of the automatic selection.
ALPHA = 1e-3
#: Default fitted band [Hz]: below 2 Hz the loops' integrators reject the injection (the lines
#: carry little information and most of the LPM's edge effects); above 150 Hz the coherence of
#: the tension channels falls off on the paper's experiment.
DEFAULT_BAND_HZ = (2.0, 150.0)


@dataclass(frozen=True)
class DirectBias:
    """Median difference of the paper's direct estimator from the instrumented one over a band.

    ``gain_db`` and ``phase_deg`` per channel (``"u1->T"``, ...): direct minus instrumented.
    """

    band_hz: tuple[float, float]
    gain_db: dict
    phase_deg: dict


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
    selection : tuple of (str, float or None, str)
        The automatic selection's steps: the parameter tried, the likelihood-ratio statistic
        (None when the solver failed on it, which rejects it) and the solver status.
    crlb : dict
        Cramer-Rao lower bound of the standard error of each parameter for this experiment (the
        Fisher information at the estimate with the FRF's covariance).
    """

    dataset: str
    frf: FrequencyResponse
    fit: FitResult
    operating_point: OperatingPoint
    direct_bias: DirectBias | None
    selection: tuple
    crlb: dict

    def to_json(self) -> dict:
        """The JSON object of ``tapeid identify --json`` (without ``files``)."""
        doc = self.fit.to_json()
        doc["dataset"] = self.dataset
        doc["estimator"] = self.frf.estimator
        doc["crlb"] = {k: float(v) for k, v in self.crlb.items()}
        doc["selection"] = [{"parameter": p, "lr_statistic": None if lr is None else float(lr), "solver_status": st,
                             "taken": p in self.fit.names or f"{p}.tau" in self.fit.names}
                            for p, lr, st in self.selection]
        if self.direct_bias is not None:
            doc["direct_bias"] = {"band_hz": list(self.direct_bias.band_hz),
                                  "gain_db": self.direct_bias.gain_db, "phase_deg": self.direct_bias.phase_deg}
        return doc


def operating_point_of(dataset: Dataset) -> OperatingPoint:
    """The noise-injection runs' operating point: set-points from the dataset, radii averaged over the runs."""
    runs = dataset.runs_of_kind("noise_injection")
    if not runs:
        raise DatasetError(f"{dataset.path}: no noise_injection runs to identify from")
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


#: Alias terms of the sampled-data model either side: one changes the paper-fig4 estimates by
#: less than 1e-6 relative against two, for 25 % less time and memory (benchmarks/bench_identify.py).
ALIASES = 1


def _fit(frf, dataset, op, parameters, band) -> FrequencyDomainFit:
    return FrequencyDomainFit(parameters=list(parameters), fmin=band[0], fmax=band[1], aliases=ALIASES,
                              hold=1.0 / dataset.sample_rate_hz).fit(frf, dataset.plant, op)


def identify(dataset: Dataset | str | Path, estimator: str = "instrumented",
             parameters: Sequence[str] | str = "auto", band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
             progress: Callable[[str], None] | None = None) -> Identification:
    """Estimate the FRF of ``dataset``'s noise-injection runs and fit the model to it.

    Parameters
    ----------
    dataset : Dataset or path
    estimator : ``"instrumented"`` (uses the logged injection d; the default) or ``"direct"``
        (the paper's Appendix B estimator; biased under feedback).
    parameters : ``"auto"`` or names
        Fitted parameters (``K``, ``D``, ``tau``, ``sensor_lag``, ``amplifier_lag``,
        ``Kt_ratio``, ``beta``, ``T_gain``, any ``effect.param``); ``"auto"``: see the module.
    band_hz : (float, float)
        The fitted band [Hz].
    """
    say = progress or (lambda text: None)
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset)
    if estimator not in ("instrumented", "direct"):
        raise ParameterError(f"estimator = {estimator!r}; expected 'instrumented' or 'direct'")
    lo, hi = (float(b) for b in band_hz)
    if not (0 <= lo < hi and math.isfinite(hi)):
        raise ParameterError(f"band_hz = {band_hz!r}; expected 0 <= low < high [Hz]")
    op = operating_point_of(ds)
    say(f"{ds.name}: FRF ({estimator}) of {len(ds.runs_of_kind('noise_injection'))} noise-injection runs")
    frf = estimate_frf(ds, estimator=estimator)
    bias = direct_bias(ds, frf) if estimator == "instrumented" else None
    selection: list[tuple[str, float | None, str]] = []
    # Only results are kept: a fitted problem holds large expression graphs, so one at a time.
    if parameters == "auto":
        chosen = list(BASE_PARAMETERS)
        say(f"{ds.name}: fitting {', '.join(chosen)}")
        result = _fit(frf, ds, op, chosen, (lo, hi)).result_
        threshold = float(stats.chi2.isf(ALPHA, 1))
        for name in OPTIONAL_PARAMETERS:
            say(f"{ds.name}: trying {name}")
            gc.collect()
            try:
                trial = _fit(frf, ds, op, chosen + [name], (lo, hi)).result_
            except SolverError as exc:  # a candidate the solver cannot fit is not taken
                selection.append((name, None, exc.status))
                continue
            lr = 2.0 * (result.cost - trial.cost)
            selection.append((name, lr, trial.status))
            if lr > threshold:
                chosen.append(name)
                result = trial
    else:
        names = [parameters] if isinstance(parameters, str) else list(parameters)
        say(f"{ds.name}: fitting {', '.join(names)}")
        result = _fit(frf, ds, op, names, (lo, hi)).result_
    # The Cramer-Rao bound of this experiment (its frequencies and FRF covariance) evaluated at the
    # estimate: the inverse Fisher information, which is also the covariance of the ML estimate.
    crlb = {n: float(math.sqrt(max(result.covariance[i, i], 0.0))) for i, n in enumerate(result.names)}
    return Identification(ds.name, frf, result, op, bias, tuple(selection), crlb)


def write_identification(ident: Identification, outdir: str | Path) -> dict[str, str]:
    """Write the FRF (``frf.npz``, ``frf.csv``), the fit (``fit.json``) and the figures
    (``bode.png``: the FRF with 95 % bands and the fitted model; ``coherence.png``) into
    ``outdir``, each atomically. Returns the files written by role."""
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"output folder {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    files = {"frf_npz": out / "frf.npz", "frf_csv": out / "frf.csv", "fit": out / "fit.json",
             "bode": out / "bode.png", "coherence": out / "coherence.png"}
    with atomic_open(files["frf_npz"], "wb") as fh:
        ident.frf.save_npz(fh)
    with atomic_open(files["frf_csv"], "w") as fh:
        ident.frf.save_csv(fh)
    doc = ident.to_json()
    doc["files"] = {k: str(v) for k, v in files.items()}
    write_json(files["fit"], doc)
    shown = ident.frf.select(0.0, 150.0)
    fig = shown.plot(model={"fitted model": lambda f: ident.fit.frequency_response(f)})
    fig.suptitle(f"{ident.dataset}: measured FRF (95 % bands) and the fitted model")
    with atomic_open(files["bode"], "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    fig = ident.frf.plot_coherence()
    with atomic_open(files["coherence"], "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    return {k: str(v) for k, v in files.items()}
