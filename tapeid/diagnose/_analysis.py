"""One analysis of a dataset, rendered by every command.

dataset -> assessment (`tapeid.ident.assess_dataset`: the runs used and excluded, and why; the
estimator; the operating point) -> frequency response (estimated once, on the one band rule
`analysis_band`) -> structure selection (`tapeid.ident.identify`: one engine build) -> diagnosis
(`tapeid.diagnose.diagnose` with that identification: it reuses the response, the engine and
the selected structure and fit, so that one parameter has one value in every output).

``tapeid identify`` renders the identification of an analysis made without the diagnosis,
``tapeid diagnose`` and ``tapeid report`` the whole of it, and the blind check diagnoses
through it; none of them recomputes a part of it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tapeid.data import Dataset
from tapeid.diagnose._report import Diagnosis, diagnose
from tapeid.errors import SolverError
from tapeid.ident import DEFAULT_BAND_HZ, DataAssessment, Identification, assess_dataset, identify

#: The band's top stays below this fraction of the Nyquist frequency when the caller gives no band
#: (the response next to Nyquist is as much the sampling's as the plant's).
TOP_FRACTION = 0.8


def analysis_band(sample_rate_hz: float, band_hz: Sequence[float] | None = None) -> tuple[float, float]:
    """The one band rule: the caller's band as given, else `tapeid.ident.DEFAULT_BAND_HZ` with its top
    below `TOP_FRACTION` of the Nyquist frequency."""
    if band_hz is not None:
        return float(band_hz[0]), float(band_hz[1])
    lo, hi = DEFAULT_BAND_HZ
    return float(lo), float(min(hi, TOP_FRACTION * sample_rate_hz / 2))


@dataclass(frozen=True, eq=False)
class Analysis:
    """The assessment, the identification and (when asked for) the diagnosis of one dataset.

    ``identification`` is None when the fit failed (``identify_error`` says why); the diagnosis
    then makes its own selection on the same response band.
    """

    dataset: str
    assessment: DataAssessment
    identification: Identification | None
    diagnosis: Diagnosis | None = None
    identify_error: str | None = None

    def runs_json(self) -> dict:
        """The runs used and excluded, and why (the same object in every output)."""
        a = self.assessment
        return {"used": [r.file for r in a.used], "excluded": [{"run": r.file, "reason": r.reason} for r in a.excluded]}


def analyse(dataset: Dataset, *, estimator: str = "auto", parameters: Sequence[str] | str = "auto",
            band_hz: Sequence[float] | None = None, diagnosis: bool = True, jackknife: bool = True,
            progress: Callable[[str], None] | None = None) -> Analysis:
    """The one analysis of ``dataset`` (module doc).

    Raises
    ------
    DatasetError
        The assessment's refusal (too few usable runs, an input no run excites, a missing or
        contradicted operating point); with ``diagnosis`` a refusal for too few usable runs is the
        diagnosis's one problem instead (``tapeid diagnose`` exits 3 with its report).
    ParameterError
        A band outside (0, Nyquist), an unknown parameter name.
    """
    assessment = assess_dataset(dataset, estimator)
    if assessment.refusal is not None and diagnosis and assessment.operating_point is not None:
        # too few usable runs: no identification; the diagnosis reports the refusal as its problem
        return Analysis(dataset.name, assessment, None, diagnose(dataset, progress, assessment=assessment),
                        assessment.refusal)
    assessment.check()
    band = analysis_band(dataset.sample_rate_hz, band_hz)
    ident, error = None, None
    try:
        ident = identify(dataset, estimator=estimator, parameters=parameters, band_hz=band, progress=progress,
                         jackknife=jackknife, assessment=assessment)
    except SolverError as exc:
        if not diagnosis:
            raise
        error = str(exc)
    diag = diagnose(dataset, progress, assessment=assessment, identification=ident) if diagnosis else None
    return Analysis(dataset.name, assessment, ident, diag, error)


__all__ = ["TOP_FRACTION", "Analysis", "analyse", "analysis_band"]
