"""One analysis of a dataset, rendered by every command.

dataset -> assessment (`tapeid.ident.assess_dataset`: the runs used and excluded, and why; the
estimator; the operating point) -> frequency response (estimated once, on the one band rule
`tapeid.ident.analysis_band`) -> structure selection (`tapeid.ident.identify`: one engine build) -> diagnosis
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
from tapeid.ident import DataAssessment, Identification, analysis_band, assess_dataset, identify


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
    diag = diagnose(dataset, progress, assessment=assessment, identification=ident,
                    identify_first=error is None) if diagnosis else None
    return Analysis(dataset.name, assessment, ident, diag, error)


__all__ = ["Analysis", "analyse"]
