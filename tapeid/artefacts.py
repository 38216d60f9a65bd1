"""The one writer of tapeid's files: results in, files out, each in one format.

The computing packages (model, control, lab, ident, tune, diagnose) return objects and never
write; `tapeid.commands` and `tapeid.report` hand those objects to this module, which turns them
into files through `tapeid.atomic` (a reader never sees a half-written file). The checks of an
output before the work, the manifest and the locks stay with `tapeid.outputs`; a file written
into an output folder goes through `tapeid.outputs.publish`, which records it in the folder's
manifest before it is in place (a kill at any instant leaves no file of tapeid's unrecorded).

One format per kind of file:

- a dataset folder (``shared/spec/dataset-format.md``): `write_dataset_folder`, from a `Dataset`;
- ``frf.csv``: `frf_csv_text`, one row per frequency with, per channel, the magnitude and phase,
  their 95 % bounds, then the coherence per output and the condition number;
- ``frf.npz``: `frf_npz_bytes`, every array of the `FrequencyResponse` (read back by
  ``FrequencyResponse.load_npz``);
- JSON: `tapeid.atomic.write_json` (strict: no NaN), used for every ``*.json`` file;
- a figure: `figure_png` / `write_figure`, PNG bytes without the software tag, so that the same
  figure gives the same bytes;
- a design file: `write_design` (``tapeid-design/1`` TOML, optionally with tapeid's ownership
  marker).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tapeid import atomic
from tapeid.data import write_dataset
from tapeid.errors import ParameterError
from tapeid.outputs import Publication, mark, publish

#: Resolution of the figures of ``identify -o`` and ``diagnose -o`` [dots per inch].
FIGURE_DPI = 110
#: Resolution of a report's figures (``figures/*.png``, and in the PDF) [dots per inch].
REPORT_FIGURE_DPI = 100
#: The files of ``tapeid identify -o`` by role (`write_identification`).
IDENTIFICATION_FILES = {"frf_npz": "frf.npz", "frf_csv": "frf.csv", "fit": "fit.json", "bode": "bode.png",
                        "coherence": "coherence.png"}
#: The figures of ``tapeid diagnose -o`` (`write_diagnosis_figures`), as ``diagnosis-NAME.png``.
DIAGNOSIS_FIGURES = ("channels", "shrink", "residual-spectrum")
#: The quantities of each channel in ``frf.csv``, in column order (`frf_csv_text`).
FRF_CSV_FIELDS = ("mag_db", "phase_deg", "mag_lo_db", "mag_hi_db", "phase_ci_deg")


# ----------------------------------------------------------------------------------- figures


def figure_png(fig: Any, dpi: int = FIGURE_DPI) -> bytes:
    """PNG bytes of a matplotlib Figure (no pyplot, no global state, no software tag)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


def write_figure(path: str | os.PathLike, fig: Any, dpi: int = FIGURE_DPI) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically."""
    return atomic.write_bytes(path, figure_png(fig, dpi))


# ----------------------------------------------------------------------------------- FRF


def frf_csv_text(frf: Any) -> str:
    """The one ``frf.csv``: CSV text of a `FrequencyResponse`, one row per frequency.

    Columns: ``f_hz``; per channel ``<ch>_mag_db``, ``<ch>_phase_deg`` (unwrapped),
    ``<ch>_mag_lo_db``, ``<ch>_mag_hi_db`` (95 % bounds of the magnitude; ``-inf`` where the 95 %
    circle holds the origin) and ``<ch>_phase_ci_deg`` (95 % half-width, 180 there);
    ``coherence_<output>`` per output; ``condition_number``. A response that is zero or not
    finite is refused (`ParameterError`): no -inf or NaN is written as a magnitude or a phase.
    """
    cols, header = [np.asarray(frf.freqs_hz, float)], ["f_hz"]
    for ch in frf.channels:
        mag, phase = frf.magnitude_db(ch), frf.phase_deg(ch)
        if not (np.all(np.isfinite(mag)) and np.all(np.isfinite(phase))):
            raise ParameterError(f"the FRF's channel {ch} holds a zero or non-finite response; refusing to write "
                                 f"-inf/NaN to CSV")
        lo, hi, half = frf.bounds95(ch)
        cols += [mag, phase, lo, hi, half]
        header += [f"{ch}_{s}" for s in FRF_CSV_FIELDS]
    for o, name in enumerate(frf.outputs):
        cols.append(frf.coherence[:, o])
        header.append(f"coherence_{name}")
    cols.append(frf.condition_number)
    header.append("condition_number")
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), fmt="%.10g", delimiter=",", header=",".join(header), comments="")
    return buf.getvalue()


def frf_npz_bytes(frf: Any) -> bytes:
    """The bytes of ``frf.npz``: every array and label of ``frf`` (exact round trip by
    ``FrequencyResponse.load_npz``, no pickle)."""
    buf = io.BytesIO()
    np.savez(buf, freqs_hz=frf.freqs_hz, response=frf.response, covariance=frf.covariance,
             coherence=frf.coherence, condition_number=frf.condition_number, estimator=np.array(frf.estimator),
             transient=np.array(frf.transient), n_runs=np.array(frf.n_runs), outputs=np.array(frf.outputs),
             inputs=np.array(frf.inputs), output_units=np.array(frf.output_units),
             input_units=np.array(frf.input_units))
    return buf.getvalue()


def write_frf(folder: str | os.PathLike, frf: Any, publication: Publication | None = None) -> dict[str, Path]:
    """``frf.csv`` and ``frf.npz`` of ``frf`` in ``folder`` (recorded in its manifest, `tapeid.outputs.publish`,
    or staged into ``publication``); returns them by role."""
    if publication is None:
        with publish(folder) as pub:
            return write_frf(folder, frf, pub)
    return {"frf_npz": publication.write_bytes("frf.npz", frf_npz_bytes(frf)),
            "frf_csv": publication.write_text("frf.csv", frf_csv_text(frf))}


# ----------------------------------------------------------------------------------- results


def write_identification(ident: Any, folder: str | os.PathLike) -> dict[str, str]:
    """The files of ``tapeid identify -o`` from an `Identification`: the FRF (``frf.npz``,
    ``frf.csv``), the fit (``fit.json``, with the files listed) and the figures (``bode.png``:
    the FRF with 95 % bands and the fitted model; ``coherence.png``); only ``fit.json`` for a
    time-domain fit (no FRF). Every file is recorded in the folder's manifest before it is in
    place (`tapeid.outputs.publish`). Returns the files by role."""
    folder = Path(folder)
    with publish(folder) as pub:
        if ident.frf is None:  # a time-domain fit of logs without injection: no frequency response to write
            fit = folder / IDENTIFICATION_FILES["fit"]
            doc = ident.to_json()
            doc["files"] = {"fit": str(fit)}
            pub.write_json(IDENTIFICATION_FILES["fit"], doc)
            return {"fit": str(fit)}
        files = {role: folder / name for role, name in IDENTIFICATION_FILES.items()}
        write_frf(folder, ident.frf, pub)
        doc = ident.to_json()
        doc["files"] = {k: str(v) for k, v in files.items()}
        pub.write_json(IDENTIFICATION_FILES["fit"], doc)
        pub.write_bytes(IDENTIFICATION_FILES["bode"], figure_png(ident.bode_figure()))
        pub.write_bytes(IDENTIFICATION_FILES["coherence"], figure_png(ident.frf.plot_coherence()))
    return {k: str(v) for k, v in files.items()}


def write_diagnosis_figures(diagnosis: Any, folder: str | os.PathLike,
                            publication: Publication | None = None) -> list[Path]:
    """The three figures of a diagnosis (`tapeid.diagnose._plots`) as ``diagnosis-NAME.png`` in ``folder``
    (recorded in its manifest, `tapeid.outputs.publish`, or staged into ``publication``)."""
    from tapeid.diagnose import (  # here, not at the top: the diagnosis pulls in CasADi and matplotlib
        plot_channels,
        plot_residual_spectrum,
        plot_shrink,
    )

    if publication is None:
        with publish(folder) as pub:
            return write_diagnosis_figures(diagnosis, folder, pub)
    drawn = {"channels": plot_channels, "shrink": plot_shrink, "residual-spectrum": plot_residual_spectrum}
    return [publication.write_bytes(f"diagnosis-{name}.png", figure_png(drawn[name](diagnosis)))
            for name in DIAGNOSIS_FIGURES]


def write_design(design: Any, path: str | os.PathLike, owner: str | None = None) -> Path:
    """Write ``design`` as its TOML file (`tapeid.control.design_toml`) atomically.

    ``owner`` (e.g. ``"tapeid tune"``) puts tapeid's ownership marker on the first line
    (`tapeid.outputs.mark`), so that a later run may replace this file and no other. The file
    gets the mode of the umask (``0666 & ~umask``).
    """
    from tapeid.control import design_toml  # here, not at the top: tapeid.control imports python-control

    path = Path(path)
    text = design_toml(design, str(path))
    return atomic.write_text(path, mark(text, owner) if owner else text)


# ----------------------------------------------------------------------------------- datasets


def write_dataset_folder(dataset: Any, folder: str | os.PathLike, *, overwrite: bool = False,
                         digits: int = 12) -> Path:
    """Write a `Dataset` (one the lab returned, or one loaded) as a dataset folder.

    Every ``[[run]]`` table is written as the run holds it (`Run.table`), the signals with
    ``digits`` significant digits (``t`` with 17); the folder is written beside its destination,
    validated and renamed into place with its manifest (`tapeid.data.write_dataset`).
    """
    runs = []
    for run in dataset.runs:
        table = dict(run.table) or {"file": run.file.name, "kind": run.kind, "r1": run.r1, "r2": run.r2}
        runs.append((table, {"t": run.t, **run.signals}))
    return write_dataset(folder, dataset.name, dataset.sample_rate_hz, runs, plant=dataset.plant_table,
                         operating_point=dataset.operating_point, truth=dataset.truth, notes=dataset.notes or None,
                         overwrite=overwrite, digits=digits, multisine=dataset.multisine)


def csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A small CSV table: a header row, then ``rows``."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def write_csv_table(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """A small CSV table (a header row, then ``rows``) written atomically."""
    return atomic.write_text(path, csv_text(header, rows))


def write_fault_dataset(result: Any, folder: str | os.PathLike, *, overwrite: bool = False, digits: int = 12) -> Path:
    """A fault experiment's dataset (`tapeid.lab.FaultResult`) with its ``events.csv``:
    columns ``t`` [s], ``test``, ``fault``, ``action``, one row per check that fired."""
    from tapeid.lab import EVENT_COLUMNS  # here, not at the top: the lab pulls in CasADi

    path = write_dataset_folder(result.dataset, folder, overwrite=overwrite, digits=digits)
    with publish(path) as pub:  # recorded before it is in place: a later --overwrite may replace it
        pub.write_text("events.csv", csv_text(EVENT_COLUMNS, ([f"{e.t:.6f}", e.test, e.fault, e.action]
                                                              for e in result.events)))
    return path
