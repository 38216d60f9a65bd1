"""The environment of worker processes: the report's batch (`tapeid.report`) and the test suite's
parallel fits (tests/conftest.py) start their workers in it.

Each worker runs single-threaded BLAS and OpenMP: N workers of N BLAS threads each would
oversubscribe N cores. A spawned worker takes the environment it starts with, so the parent sets
it while it starts them and restores its own afterwards.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from types import MappingProxyType

#: What each worker process is given.
WORKER_ENV = MappingProxyType({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})


@contextlib.contextmanager
def worker_environment(force: bool = False) -> Iterator[None]:
    """``os.environ`` with `WORKER_ENV` while the block runs, as it was after. A user's own setting
    of a variable wins (the report's batch), unless ``force`` (the tests: the same figures on every
    machine)."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    for k, v in WORKER_ENV.items():
        if force:
            os.environ[k] = v
        else:
            os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


__all__ = ["WORKER_ENV", "worker_environment"]
