"""Read-only copies of arrays, for the immutable results each step hands to the next."""

from __future__ import annotations

from typing import Any

import numpy as np


def readonly(a: Any, dtype: Any = float) -> np.ndarray:
    """A copy of ``a`` as an array of ``dtype`` that cannot be written to (so that a frozen result
    stays frozen even when a caller keeps a reference to its arrays)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out
