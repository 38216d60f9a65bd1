"""A batch of reports: discovery, content hash, skip/force/resume, process pool or Dask cluster.

`run_batch` checks every argument before any work starts (a missing path, an output folder that is
a file), runs each dataset's pipeline in a worker (`process_item`: serial, a
``concurrent.futures.ProcessPoolExecutor`` with ``jobs`` workers, or a ``dask.distributed`` cluster
at ``scheduler``), and rewrites ``index.json``/``index.html`` after every dataset. A dataset
whose report is up to date (its ``.tapeid-state.json`` holds the same content hash of the data
files, the settings, the stages and the tapeid version, and every file it lists exists) is skipped
unless ``force``. A failing dataset becomes an index entry with its error and the batch goes on;
the number of failures is the CLI's exit code. An interrupted batch leaves every finished report
intact (files are renamed into place, report.json and the state file last) and the next run
redoes only the rest. A worker killed at any instant (SIGKILL, the OOM killer, a lost Dask
worker; the process pool also terminates every other worker when one dies) never blocks that
run: each file of a report is in its folder's manifest before it is in place, or still under a
temporary name (`tapeid.outputs.publish`), and each report folder is written by one worker at a
time under its lock, which first tidies what a dead writer left (`tapeid.outputs.settle`).

Workers stream: each one loads one dataset, writes its report and returns a small summary (the
index entry), so memory per worker is that of one dataset.
"""

from __future__ import annotations

__all__ = [
    "BatchResult",
    "STATE_FILE",
    "check_band",
    "check_outputs",
    "check_settings",
    "discover",
    "ignored_files",
    "run_batch",
]

import hashlib
import json
import math
import multiprocessing as mp
import os
import resource
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tapeid import __version__, outputs
from tapeid.errors import ParameterError
from tapeid.files import read_toml
from tapeid.ident import resolve_parameters
from tapeid.model import PlantParameters
from tapeid.report import _index
from tapeid.report._pipeline import DEFAULT_STAGES, Settings, Stage, error_message, run_pipeline
from tapeid.report._progress import NullProgress, Progress
from tapeid.report._writer import write_report
from tapeid.workers import worker_environment

STATE_FILE = ".tapeid-state.json"
_CHUNK = 1 << 20
#: The files of one report folder (`tapeid.report.write_report`; ``figures/`` besides).
REPORT_FILES = ("report.json", "report.html", "report.pdf", "frf.csv", "frf.npz", "model.mat", "fit.json", STATE_FILE)
INDEX_FILES = ("index.json", "index.html")


@dataclass(frozen=True)
class WorkItem:
    """One dataset of a batch: its report folder name, the dataset folder and the output folder."""

    name: str
    path: str
    out_dir: str


@dataclass(frozen=True)
class BatchResult:
    """What a batch did: the index document, failures, computed and skipped names, per-dataset outcomes."""

    index: Mapping[str, Any]
    failures: int
    computed: tuple[str, ...]
    skipped: tuple[str, ...]
    outcomes: tuple[Mapping[str, Any], ...]
    seconds: float


# ----------------------------------------------------------------------------------- discovery


def is_output_folder(path: str | os.PathLike) -> bool:
    """True for a folder tapeid wrote as an output (it holds tapeid's manifest) that is not a dataset:
    ``identify -o datasets/fit`` next to the datasets, which ``tapeid report datasets/*`` then leaves out."""
    p = Path(path)
    return p.is_dir() and (p / outputs.MANIFEST).is_file() and not (p / "dataset.toml").is_file()


def ignored_files(paths: Sequence[str | os.PathLike]) -> list[str]:
    """What `discover` leaves out of ``paths``: plain files (not dataset.toml) and tapeid's output
    folders (`is_output_folder`)."""
    return [str(p) for p in paths if Path(p).is_file() and Path(p).name != "dataset.toml" or is_output_folder(p)]


def discover(paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike) -> list[WorkItem]:
    """The datasets of a batch, refusing bad arguments before any work.

    A path holding ``dataset.toml`` (or that file itself) is a dataset. A folder without one whose
    subfolders hold datasets stands for all its (non-hidden) subfolders. Any other folder is kept
    as an item and fails as "not a dataset"; other plain files (what ``datasets/*`` also expands
    to: a README, a script) and tapeid's own output folders (``-o datasets/fit``: `is_output_folder`)
    are left out, and `ignored_files` names them. Names are the folder
    names, made unique with ``-2``, ``-3``...

    Raises
    ------
    ParameterError
        No paths, a path that does not exist, only plain files, or an output folder that is a file.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"-o {out}: the output folder is a file; give a folder (created if missing)")
    if not paths:
        raise ParameterError("no datasets given; expected one or more dataset folders")
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise ParameterError(f"dataset path(s) do not exist: {', '.join(missing)}")
    if not any(p.is_dir() and not is_output_folder(p) or p.name == "dataset.toml" for p in map(Path, paths)):
        raise ParameterError(f"no dataset among the paths given ({', '.join(map(str, paths))}): they are files "
                             f"or tapeid's output folders; expected dataset folders (holding dataset.toml)")
    folders: list[Path] = []
    for p in map(Path, paths):
        if p.is_file() and p.name != "dataset.toml" or is_output_folder(p):
            continue  # a README or a script next to the datasets, an output of tapeid's (see ignored_files)
        if p.is_dir() and not (p / "dataset.toml").is_file():
            subs = sorted(c for c in p.iterdir()
                          if c.is_dir() and not c.name.startswith(".") and not is_output_folder(c))
            if any((c / "dataset.toml").is_file() for c in subs):
                folders += subs
                continue
        folders.append(p)
    items, seen = [], set()
    out_abs = out.resolve()
    for f in folders:
        if f.resolve() == out_abs:
            continue
        base = f.resolve().name or "dataset"
        name, k = base, 2
        while name in seen or name.startswith("index."):
            name, k = f"{base}-{k}", k + 1
        seen.add(name)
        items.append(WorkItem(name, str(f.resolve()), str(out_abs)))
    return items


def check_outputs(items: Sequence[WorkItem], out_dir: str | os.PathLike, datasets: Sequence[str | os.PathLike] = (),
                  flag: str = "-o") -> None:
    """Refuse, before any work, an output folder tapeid must not write (`tapeid.outputs.check_folder`):
    unwritable, inside a dataset of the batch, or holding an index or report file tapeid did not
    write (a hand-written ``index.html`` or ``<dataset>/report.html`` is named, never replaced)."""
    out = Path(out_dir)
    inputs = [*datasets, *(it.path for it in items)]
    outputs.check_folder(flag, out, INDEX_FILES, inputs=inputs, resumable=True)
    for it in items:
        outputs.check_folder(flag, out / it.name, REPORT_FILES, prefixes=("figures",), resumable=True)


def check_band(items: Sequence[WorkItem], settings: Settings) -> None:
    """Refuse an ``fmax`` at or above the Nyquist frequency of a dataset of the batch, or at or
    below the band's lower end (`ParameterError`, before any work). A dataset whose sample rate
    cannot be read is left to its own report (it fails there, named)."""
    fmax = settings.fmax_hz
    for it in items:
        toml = Path(it.path) / "dataset.toml"
        try:
            fs = read_toml(toml, "dataset description", ParameterError).get("sample_rate_hz")
        except ParameterError:
            continue
        if isinstance(fs, (int, float)) and not isinstance(fs, bool) and math.isfinite(fs) and fs > 0 \
                and fmax >= fs / 2:
            rel = os.path.relpath(it.path)
            shown = it.path if rel.startswith("..") else rel
            raise ParameterError(f"--fmax {fmax:g} Hz: at or above the Nyquist frequency {fs / 2:g} Hz of "
                                 f"{shown} (sample_rate_hz = {fs:g}); give --fmax below {fs / 2:g}")


def content_hash(path: Path, settings: Settings, stages: Sequence[Stage]) -> str:
    """SHA-256 of the dataset's files (names and bytes), the settings, the stage list and tapeid's version."""
    h = hashlib.sha256()
    key = {"tapeid": __version__, "settings": settings.hash_key(), "formats": list(settings.formats),
           "stages": [f"{s.name}:{s.func.__module__}.{s.func.__qualname__}" for s in stages]}
    h.update(json.dumps(key, sort_keys=True).encode())
    files = sorted(p for p in path.rglob("*") if p.is_file()
                   and not any(part.startswith(".") for part in p.relative_to(path).parts)) if path.is_dir() else []
    for f in files:
        h.update(b"\0file\0" + str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(_CHUNK), b""):
                h.update(chunk)
    return h.hexdigest()


def up_to_date(report_dir: Path, digest: str) -> dict | None:
    """The report document when ``report_dir`` holds a complete, successful report of ``digest``."""
    try:
        state = json.loads((report_dir / STATE_FILE).read_text(encoding="utf-8"))
        doc = json.loads((report_dir / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if state.get("hash") != digest or doc.get("status") != "ok" or state.get("status") != "ok":
        return None
    if not all((report_dir / f).is_file() for f in doc.get("files", {})):
        return None
    return doc


# ----------------------------------------------------------------------------------- one dataset


def _peak_rss_mb() -> float:
    """Peak resident memory of this process [MB]: VmHWM on Linux (reset by exec, so a spawned worker
    reports its own peak, not its parent's), else ``ru_maxrss``."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return r / (1024.0 * 1024.0) if sys.platform == "darwin" else r / 1024.0


def process_item(item: WorkItem, settings: Settings, stages: Sequence[Stage] = DEFAULT_STAGES,
                 force: bool = False, events: Any = None) -> dict:
    """Report one dataset (in a worker); returns ``{"name", "entry", "skipped", "seconds", "peak_rss_mb"}``.

    ``events``: a queue receiving ``("stage", name, stage, k, n)`` before each stage.
    Never raises for bad data or a failed write: the failure becomes the entry's error.
    """
    import matplotlib  # in the worker process, before any figure

    matplotlib.use("Agg", force=False)  # figures are drawn off-screen
    t0 = time.perf_counter()
    report_dir = Path(item.out_dir) / item.name
    path = Path(item.path)
    skipped = False
    try:
        # One writer per report folder (a Dask task retried elsewhere while a lost worker still runs);
        # under the lock, what a killed earlier writer left is tidied first (outputs.settle).
        with outputs.lock("-o", report_dir):
            outputs.settle(report_dir, ("figures",))
            digest = content_hash(path, settings, stages)
            doc = None if force else up_to_date(report_dir, digest)
            if doc is not None:
                skipped = True
            else:
                def on_stage(stage: str, k: int, n: int) -> None:
                    if events is not None:
                        events.put(("stage", item.name, stage, k, n))

                result = run_pipeline(path, settings, stages, label=item.name, on_stage=on_stage)
                # every file is in the manifest before it is in place; the state file comes last
                with outputs.publish(report_dir) as pub:
                    doc = write_report(result, report_dir, settings, pub)
                    pub.write_json(STATE_FILE, {"hash": digest, "status": doc["status"],
                                                "tapeid_version": __version__})
        entry = _index.entry(doc, item.name)
    except Exception as exc:  # noqa: BLE001 - e.g. an unwritable output folder: a line in the index
        entry = _index.failure_entry(item.name, item.path, f"report not written: {error_message(exc)}")
    return {"name": item.name, "entry": entry, "skipped": skipped,
            "seconds": time.perf_counter() - t0, "peak_rss_mb": _peak_rss_mb(), "pid": os.getpid()}


# ----------------------------------------------------------------------------------- the batch


def earlier_entries(out_dir: Path) -> list[dict]:
    """The entries of the index already in ``out_dir`` (from earlier runs into the folder) whose
    report is still there (failed entries are kept too); [] without a readable index."""
    try:
        doc = json.loads((out_dir / "index.json").read_text(encoding="utf-8"))
        entries = [e for e in doc["datasets"] if isinstance(e, dict) and isinstance(e.get("dataset"), str)]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [e for e in entries
            if e.get("status") != "pending" and (e.get("report") is None or (out_dir / str(e["report"])).is_file())]


class _Batch:
    def __init__(self, items: list[WorkItem], out_dir: Path, progress: Progress):
        self.items, self.out_dir, self.progress = items, out_dir, progress
        self.entries: dict[str, dict] = {}
        self.outcomes: list[dict] = []
        names = {it.name for it in items}
        #: datasets that earlier runs into this folder reported and this run does not: kept in the index
        self.earlier = [e for e in earlier_entries(out_dir) if e["dataset"] not in names]

    def record(self, outcome: dict) -> None:
        e = outcome["entry"]
        self.entries[outcome["name"]] = e
        self.outcomes.append(outcome)
        self.progress.done(outcome["name"], e["status"], e.get("error"), outcome["skipped"], outcome["seconds"],
                           e["warnings"]["value"])
        self.write_index(final=False)

    def fail(self, item: WorkItem, message: str) -> None:
        self.record({"name": item.name, "entry": _index.failure_entry(item.name, item.path, message),
                     "skipped": False, "seconds": 0.0, "peak_rss_mb": 0.0, "pid": None})

    def lost(self, item: WorkItem, message: str, settings: Settings, stages: Sequence[Stage]) -> None:
        """A worker died with ``item`` (or its result was lost): its entry is that of the report on
        disk when the worker had finished it (complete and up to date), else a failure with ``message``."""
        try:
            doc = up_to_date(Path(item.out_dir) / item.name, content_hash(Path(item.path), settings, stages))
        except OSError:
            doc = None
        if doc is None:
            self.fail(item, message)
            return
        self.record({"name": item.name, "entry": _index.entry(doc, item.name), "skipped": False, "seconds": 0.0,
                     "peak_rss_mb": 0.0, "pid": None})

    def write_index(self, final: bool) -> dict:
        entries = list(self.earlier)
        for it in self.items:
            if it.name in self.entries:
                entries.append(self.entries[it.name])
            elif not final:
                entries.append({"dataset": it.name, "folder": it.path, "status": "pending", "error": None,
                                "report": None, "warnings": {"value": 0, "unit": "1"}})
        return _index.write(self.out_dir, entries)


def _pool_item(*args: Any) -> dict:
    """`process_item` in a pool's worker: on Ctrl-C (or the parent's SIGINT, `_stop_workers`) its
    writes unwind, and the worker ends rather than take the next dataset off the queue."""
    try:
        return process_item(*args)
    except KeyboardInterrupt:
        os._exit(130)


def _drain(events: Any, progress: Progress) -> None:
    while True:
        try:
            kind, *rest = events.get_nowait()
        except Exception:  # queue.Empty (or a closed manager at shutdown)
            return
        if kind == "stage":
            progress.stage(*rest)


def run_batch(paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike, settings: Settings = Settings(),
              jobs: int = 1, scheduler: Any = None, force: bool = False,
              stages: Sequence[Stage] = DEFAULT_STAGES, progress: Progress | None = None) -> BatchResult:
    """Report every dataset of ``paths`` into ``out_dir`` (see the module docstring).

    Parameters
    ----------
    jobs : int
        Worker processes (1: in this process).
    scheduler : str or dask.distributed.Client, optional
        Address of a Dask scheduler (``tcp://host:8786``) or a Client; the datasets and ``out_dir``
        must be on a file system the workers share.
    force : bool
        Redo up-to-date reports too.
    stages : sequence of Stage
        The pipeline (default `DEFAULT_STAGES`).

    Raises
    ------
    ParameterError
        Bad arguments, before any work. KeyboardInterrupt passes through after the index of the
        finished datasets is written.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ParameterError(f"--jobs {jobs!r}: expected a positive integer")
    items = discover(paths, out_dir)
    check_settings(settings)
    check_band(items, settings)
    check_outputs(items, out_dir, paths)
    with outputs.claim_folder("-o", out_dir, INDEX_FILES, inputs=[*paths, *(it.path for it in items)],
                              resumable=True) as out:
        return _run_batch(items, out, settings, jobs, scheduler, force, stages, progress)


def _run_batch(items, out: Path, settings: Settings, jobs: int, scheduler: Any, force: bool, stages,
               progress: Progress | None) -> BatchResult:
    progress = progress or NullProgress(len(items))
    batch = _Batch(items, out, progress)
    t0 = time.perf_counter()
    stages = tuple(stages)
    try:
        if scheduler is not None:
            _run_dask(batch, scheduler, settings, stages, force)
        elif jobs == 1 or len(items) <= 1:
            for it in items:
                batch.record(process_item(it, settings, stages, force,
                                          _DirectEvents(progress)))
        else:
            _run_pool(batch, jobs, settings, stages, force)
    finally:
        doc = batch.write_index(final=len(batch.entries) == len(items))
    failures = sum(e["status"] != "ok" for e in batch.entries.values())
    skipped = tuple(o["name"] for o in batch.outcomes if o["skipped"])
    computed = tuple(o["name"] for o in batch.outcomes if not o["skipped"])
    progress.close(failures, len(skipped))
    return BatchResult(doc, failures, computed, skipped, tuple(batch.outcomes), time.perf_counter() - t0)


def check_settings(settings: Settings) -> None:
    """Refuse fitted-parameter names the fit does not know, before any work (`ParameterError`)."""
    if settings.fit == ("auto",):
        return
    try:
        resolve_parameters(settings.fit, (), PlantParameters())
    except ParameterError as exc:
        raise ParameterError(f"--fit {','.join(settings.fit)}: {exc}") from None


class _DirectEvents:
    """A queue-like object that forwards events straight to the progress display (serial runs)."""

    def __init__(self, progress: Progress):
        self.progress = progress

    def put(self, event: tuple) -> None:
        if event[0] == "stage":
            self.progress.stage(*event[1:])


#: How the worker processes of ``jobs > 1`` start: spawn, not fork, so that no process holding threads
#: (BLAS, CasADi, a Dask client) is forked. A caller that is itself a fresh single-threaded process
#: may set "fork" (tests/test_report.py's kill trials do, to start hundreds of pools cheaply).
START_METHOD = "spawn"


def _run_pool(batch: _Batch, jobs: int, settings: Settings, stages: tuple, force: bool) -> None:
    # the workers run single-threaded BLAS, inherited by the spawned workers (a user's own setting wins)
    with worker_environment():
        _pool(batch, jobs, settings, stages, force, mp.get_context(START_METHOD))


def _pool(batch: _Batch, jobs: int, settings: Settings, stages: tuple, force: bool, ctx) -> None:
    with ctx.Manager() as manager:
        events = manager.Queue()
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(batch.items)), mp_context=ctx)
        try:
            futures = {pool.submit(_pool_item, it, settings, stages, force, events): it for it in batch.items}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(events, batch.progress)
                for fut in done:
                    try:
                        batch.record(fut.result())
                    except BrokenProcessPool:  # the pool terminates every worker when one dies
                        batch.lost(futures[fut], "worker process died (killed or out of memory) before the "
                                   "report was finished; rerun to resume", settings, stages)
                    except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                        batch.fail(futures[fut], f"worker error: {error_message(exc)}")
        except BaseException:  # e.g. Ctrl-C: the running reports stop too, not only the queued ones
            workers = list((getattr(pool, "_processes", None) or {}).values())  # CPython's own table
            pool.shutdown(wait=False, cancel_futures=True)
            _stop_workers(workers)
            raise
        _end_pool(pool)


#: Seconds an idle worker is given to exit once every result is in (it has nothing left to write).
WORKER_EXIT_S = 10.0


def _end_pool(pool: ProcessPoolExecutor) -> None:
    """Shut the pool down once every result is in, without hanging on a worker that a dead sibling blocks.

    A worker killed while idle dies holding the lock of the pool's task queue (it was waiting there
    for the next task); the pool does not see it (no task was lost) and its shutdown waits for ever
    on the other workers, which wait for that lock. They have nothing left to do, so a worker still
    there after `WORKER_EXIT_S` (at once when a sibling is already dead) is terminated.
    """
    workers = list((getattr(pool, "_processes", None) or {}).values())  # private, but the only handle on them
    pool.shutdown(wait=False, cancel_futures=True)
    for p in workers:
        dead = any(q.exitcode not in (None, 0) for q in workers)
        p.join(timeout=0.5 if dead else WORKER_EXIT_S)
        if p.is_alive():
            p.terminate()
            p.join()


#: Time [s] the workers of an interrupted pool have to unwind before they are terminated.
WORKER_STOP_S = 0.3


def _stop_workers(workers: Sequence[Any]) -> None:
    """Stop a pool's worker processes: SIGINT (each unwinds its writes and exits, `process_item`),
    then SIGTERM for one still running after `WORKER_STOP_S` (inside a long library call)."""
    for proc in workers:
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGINT)
    deadline = time.monotonic() + WORKER_STOP_S
    for proc in workers:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.terminate()


def _run_dask(batch: _Batch, scheduler: Any, settings: Settings, stages: tuple, force: bool) -> None:
    try:
        from distributed import Client, as_completed  # optional: dask.distributed
    except ImportError:
        raise ParameterError("--scheduler needs dask.distributed: pip install 'tapeid[dask]'") from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler, timeout=30) if own else scheduler
    except (OSError, TimeoutError, ValueError) as exc:
        raise ParameterError(f"--scheduler {scheduler}: cannot connect to the Dask scheduler ({exc})") from None
    try:
        futures = client.map(process_item, batch.items, settings=settings, stages=stages, force=force,
                             pure=False, key=[f"tapeid-report-{it.name}-{id(batch)}" for it in batch.items])
        by_key = {f.key: it for f, it in zip(futures, batch.items)}
        try:
            for fut in as_completed(futures):
                try:
                    batch.record(fut.result())
                except Exception as exc:  # noqa: BLE001 - a worker that died, a lost task
                    batch.lost(by_key[fut.key], f"dask worker error: {error_message(exc)}; rerun to resume",
                               settings, stages)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if own:
            client.close()
