"""Shared test fixtures: the repository's paths, the shipped datasets, the paper's design, its fitted plant, the model.

The paths are module constants: parametrisations, module-level tables and helpers need them at
collection time (``from conftest import PAPER_DESIGN``). The loaded objects are session fixtures: they
are frozen (a `Dataset`, a `ControllerDesign`, an `Identification`) or read only (the model), so one
instance serves every test.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import json
import multiprocessing
import os
import shutil
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from tapeid.workers import WORKER_ENV

# Every test process runs single-threaded BLAS and OpenMP, as the command line and the workers do
# (`tapeid.workers`): ``pytest -n auto`` runs one process per core, and the BLAS threads beyond
# them spin on the busy cores (tests/test_tune.py and test_diagnose.py under two workers: 193 ->
# 184 s CPU, 108 -> 98 s wall). Set before numpy is first imported (below), which reads it then;
# a user's own setting wins.
for _name, _value in WORKER_ENV.items():
    os.environ.setdefault(_name, _value)

from tapeid.control import load_design  # noqa: E402  (after the environment above)
from tapeid.data import load_dataset  # noqa: E402
from tapeid.ident import identify  # noqa: E402
from tapeid.model import TransportModel  # noqa: E402
from tapeid.workers import worker_environment  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT / "datasets"
DESIGNS = ROOT / "design"
#: The paper's controller design (section III) and the tuning spec of the tension loop.
PAPER_DESIGN = DESIGNS / "paper.toml"
TUNE_SPEC = DESIGNS / "tune.toml"
#: The shipped datasets: the Fig. 4 experiment on the calibrated lab, noise injection on the bare
#: model of section II, the start-up runs of Table I.
PAPER_FIG4 = DATASETS / "paper-fig4"
NOMINAL_NOISE = DATASETS / "nominal-noise"
PAPER_STARTUP = DATASETS / "paper-startup"
#: The stored fit of paper-fig4 (tests/data/README.md), the tuner's input.
PAPER_FIT_JSON = ROOT / "tests" / "data" / "fit-paper-fig4.json"
#: The calibration's parameters (tapeid/lab/_calibration.py) named explicitly: one fit instead of
#: the automatic selection's trials.
PAPER_FIT_PARAMETERS = ("K", "D", "tau", "sensor_lag", "amplifier_lag")


#: The values of ``$CI`` that mean "this is the CI run" (GitHub Actions, GitLab and ``.ci/run`` set ``CI=true``).
CI_VALUES = ("true", "1", "yes")


def tool(name: str):
    """A script of tools/ as a module (tools/ is not a package), loaded once: ``tool("readme_figures")``."""
    key = f"tools.{name}"
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module  # a dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def in_ci(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether this is a CI run (``CI=true``), where every tool the suite uses is installed by ``.ci/run``."""
    return environ.get("CI", "").strip().lower() in CI_VALUES


def absent_tool(tool: str, install: str, environ: Mapping[str, str] = os.environ) -> tuple[str, str]:
    """What a test does when ``tool`` is missing: ``("fail", reason)`` in CI, else ``("skip", reason)``.

    A fresh machine without the tool (the README's Quickstart) skips the test with its reason; CI,
    where ``.ci/run`` installs the tool, must run it, so there a missing tool is a failure.
    """
    where = "CI=true: .ci/run installs it, so it must be there" if in_ci(environ) else "set CI=true to require it"
    reason = f"{tool} is not installed ({install}); {where}"
    return ("fail" if in_ci(environ) else "skip"), reason


def require_tool(names, tool: str, install: str, environ: Mapping[str, str] = os.environ) -> str:
    """The path of the first of ``names`` on PATH; otherwise the test is skipped, or failed in CI
    (`absent_tool`)."""
    for name in names:
        if name and shutil.which(name):
            return shutil.which(name)
    outcome, reason = absent_tool(tool, install, environ)
    (pytest.fail if outcome == "fail" else pytest.skip)(reason)


#: Worker processes of `in_workers`: the cores of the machine the suite runs on (CI's has two).
WORKERS = 2


def in_workers(function: Callable, items: Iterable, workers: int = WORKERS) -> list:
    """``[function(item) for item in items]``, computed in ``workers`` fresh (spawned) processes: the
    same results in the same order (to the last digits: a worker's BLAS runs one thread, which can
    change a sum's rounding, e.g. 01-model's figure in its 14th digit), in about half the time of
    the loop for independent datasets on a quiet two-core machine.

    ``function`` is a module-level function of an importable module (tests/ is on the workers'
    path, as on pytest's) and each item is self-contained: a worker shares nothing with the test
    process or the other worker but the compiled-function cache on disk (written atomically). What
    a worker keeps in memory from one item to its next is what the test process keeps from one
    test to the next (the fitting engine of a frequency grid, built once and balanced at the first
    dataset it meets: a difference in the last digits, as the order of the suite's tests makes).
    An exception in one item is raised here; results travel by pickle (an `Identification` does
    not: return what the test reads of it).
    """
    items = list(items)
    start = time.perf_counter()
    # each worker single-threaded BLAS, as the report's (`tapeid.workers`), forced: the same figures everywhere
    with worker_environment(force=True), ProcessPoolExecutor(
            max_workers=min(workers, len(items)) or 1, mp_context=multiprocessing.get_context("spawn")) as pool:
        timed = list(pool.map(functools.partial(_timed, function), items))
    # where the time went (pytest -s): on a loaded machine the wall time says little, the busiest
    # worker's CPU time is about what a quiet two-core machine takes (issue 22)
    cpu: dict[int, float] = {}
    for pid, seconds, _ in timed:
        cpu[pid] = cpu.get(pid, 0.0) + seconds
    print(f"\n{getattr(function, '__qualname__', function)}: {len(items)} items in {len(cpu)} worker processes, "
          f"{time.perf_counter() - start:.1f} s; CPU per worker " + ", ".join(f"{s:.1f} s" for s in cpu.values()))
    return [result for _, _, result in timed]


def _timed(function: Callable, item) -> tuple[int, float, object]:
    """``function(item)`` in a worker, with the worker's id and the CPU time it took."""
    t0 = time.process_time()
    result = function(item)
    return os.getpid(), time.process_time() - t0, result


def pytest_collection_modifyitems(config, items):
    """The modules that compute for minutes (a test marked ``slow`` or ``notebook``) run first, the
    rest after in their usual order: with ``-n auto`` each module stays on one worker (``--dist
    loadscope``, pyproject.toml), and a module of minutes started last would leave the other core
    idle to the end of the run (longest first: the usual remedy of a greedy schedule)."""
    long = {item.module.__name__ for item in items
            if item.get_closest_marker("slow") or item.get_closest_marker("notebook")}
    items.sort(key=lambda item: item.module.__name__ not in long)  # a stable sort: the order within stays


@pytest.fixture(scope="session")
def paper_design():
    """The paper's controller design, loaded once."""
    return load_design(PAPER_DESIGN)


@pytest.fixture(scope="session")
def paper_fig4():
    """The shipped paper-fig4 dataset (20 noise-injection runs on the calibrated lab)."""
    return load_dataset(PAPER_FIG4)


@pytest.fixture(scope="session")
def nominal_noise():
    """The shipped nominal-noise dataset (noise injection on the bare model)."""
    return load_dataset(NOMINAL_NOISE)


@pytest.fixture(scope="session")
def paper_plant():
    """paper-fig4 identified with the calibration's parameters: the fitted paper plant, fitted once."""
    return identify(PAPER_FIG4, parameters=list(PAPER_FIT_PARAMETERS))


@pytest.fixture(scope="session")
def transport_model():
    """The bare model of section II (no effects): the one CasADi model, built once."""
    return TransportModel()


# ------------------------------------------------------------------------------ one analysis per dataset

#: Where the one analysis's two computing stages are looked up by the commands (`tapeid.diagnose.analyse`
#: for ``identify`` and ``diagnose``, the report's stages, the diagnosis's own identification).
ANALYSIS_LOOKUPS = {"identify": ("tapeid.diagnose._analysis", "tapeid.diagnose._report", "tapeid.report._pipeline"),
                    "diagnose": ("tapeid.diagnose._analysis", "tapeid.report._pipeline")}


def _dataset_key(dataset) -> tuple:
    return (str(Path(dataset.path).resolve()) if getattr(dataset, "path", None) else None, dataset.name)


def _assessment_key(assessment) -> str | None:
    return None if assessment is None else json.dumps(assessment.to_json(), sort_keys=True, default=str)


def _replayed(compute, key, cache: dict):
    """``compute()`` once per ``key``; a later call gets the same object, and the Python warnings the
    first call gave are given again (the report turns them into notes)."""
    if key not in cache:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            value = compute()
        cache[key] = (value, [(w.message, w.category) for w in caught])
    value, given = cache[key]
    for message, category in given:
        warnings.warn(message, category, stacklevel=3)
    return value


@contextlib.contextmanager
def one_analysis_per_dataset() -> Iterator[dict]:
    """While open, the commands compute each dataset's identification and diagnosis once: a second
    command on the same dataset (same folder, same assessment, same settings) renders the objects
    the first one computed, as the one analysis means (issue 22), without paying for them again.

    Only for tests whose point is what the commands render of one analysis (they agree, they say
    the same). The cache is the context's own: nothing outlives it. Yields the cache.
    """
    import importlib

    from tapeid import diagnose as diagnose_package
    from tapeid import ident as ident_package

    real_identify, real_diagnose = ident_package.identify, diagnose_package.diagnose
    cache: dict = {}

    def identify(dataset, *args, **kw):
        if args or getattr(dataset, "path", None) is None or kw.get("frf") is not None:
            return real_identify(dataset, *args, **kw)  # a path, an in-memory dataset, a given response: as it is
        band = kw.get("band_hz")
        params = kw.get("parameters", "auto")
        key = ("identify", _dataset_key(dataset), kw.get("estimator", "auto"),
               params if isinstance(params, str) else tuple(params), None if band is None else tuple(band),
               kw.get("jackknife", True), _assessment_key(kw.get("assessment")))
        return _replayed(lambda: real_identify(dataset, **kw), key, cache)

    def diagnose(dataset, progress=None, **kw):
        ident = kw.get("identification")
        if getattr(dataset, "path", None) is None:
            return real_diagnose(dataset, progress, **kw)
        key = ("diagnose", _dataset_key(dataset), _assessment_key(kw.get("assessment")),
               None if ident is None else id(ident), kw.get("identify_first", True))
        if ident is not None:
            cache.setdefault(("keep", id(ident)), ident)  # its id stays its own while the cache lives
        return _replayed(lambda: real_diagnose(dataset, progress, **kw), key, cache)

    patches = [(importlib.import_module(m), "identify", identify) for m in ANALYSIS_LOOKUPS["identify"]]
    patches += [(importlib.import_module(m), "diagnose", diagnose) for m in ANALYSIS_LOOKUPS["diagnose"]]
    with pytest.MonkeyPatch.context() as mp:
        for module, name, value in patches:
            mp.setattr(module, name, value)
        yield cache


def assert_labels_fit(fig):
    """Every axes of ``fig`` with its tick labels, axis labels and title, and every figure legend,
    inside the figure, and no two of them overlapping (the figures are placed by fixed margins, not
    a layout engine)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # here: the collection does not pay for it

    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes] + [leg.get_window_extent(renderer) for leg in fig.legends]
    names = [ax.get_title() for ax in fig.axes] + [f"figure legend {k + 1}" for k in range(len(fig.legends))]
    page = fig.bbox
    for name, b in zip(names, boxes):
        assert b.x0 >= page.x0 - 0.5 and b.x1 <= page.x1 + 0.5 and b.y0 >= page.y0 - 0.5 and b.y1 <= page.y1 + 0.5, \
            (name, b, page)
    for i, a in enumerate(boxes):
        for j, b in enumerate(boxes[:i]):
            overlap = min(a.x1, b.x1) - max(a.x0, b.x0), min(a.y1, b.y1) - max(a.y0, b.y0)
            assert min(overlap) <= 0.5, (names[i], names[j], a, b)
