"""The environment of worker processes (`tapeid.workers`): single-threaded BLAS while workers start,
the parent's own environment as it was after."""

import os

from tapeid.workers import WORKER_ENV, worker_environment


def test_a_users_setting_wins_unless_forced_and_the_environment_is_restored(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    with worker_environment():
        assert os.environ["OPENBLAS_NUM_THREADS"] == "4"  # the report's batch: the user's own setting
        assert os.environ["MKL_NUM_THREADS"] == "1"
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4" and "MKL_NUM_THREADS" not in os.environ
    with worker_environment(force=True):
        assert {k: os.environ[k] for k in WORKER_ENV} == dict(WORKER_ENV)  # the tests: the same everywhere
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4" and "MKL_NUM_THREADS" not in os.environ


def test_the_environment_is_restored_when_the_block_raises(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    try:
        with worker_environment(force=True):
            assert os.environ["OMP_NUM_THREADS"] == "1"
            raise RuntimeError("a worker failed")
    except RuntimeError:
        pass
    assert "OMP_NUM_THREADS" not in os.environ


def test_the_test_processes_themselves_run_single_threaded_blas():
    """tests/conftest.py sets `WORKER_ENV` before numpy is first imported (a user's own setting
    wins): one test process per core under ``pytest -n auto``, no BLAS threads spinning beyond them;
    numpy's OpenBLAS, read at its import, runs that many threads."""
    import ctypes
    import glob

    import numpy

    for name in WORKER_ENV:
        assert os.environ.get(name) is not None, name
    libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*"))
    getter = next((getattr(ctypes.CDLL(lib), n) for lib in libs for n in
                   ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads")
                   if hasattr(ctypes.CDLL(lib), n)), None)
    if getter is not None:  # numpy's own OpenBLAS (a pip wheel); another BLAS is not asked
        assert getter() == int(os.environ["OPENBLAS_NUM_THREADS"])
