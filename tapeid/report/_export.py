"""The fitted model and the estimated FRF in formats other tools read.

- python-control: `to_statespace` (``control.StateSpace``) and `to_transfer_function`
  (``control.TransferFunction``); the input delay is returned next to them (python-control has
  no pure delay) or, on request, folded in as a Pade approximant.
- MATLAB: `model_mat_bytes` gives a ``.mat`` file (v5) with ``A``, ``B``, ``C``, ``D`` (SI units),
  ``delay`` [s] (of both inputs), ``output_delay`` [s] (of T), the state/input/output names and the operating point.

The FRF's files (``frf.csv``, ``frf.npz``) are those of ``tapeid identify -o``: `tapeid.artefacts`.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from tapeid.errors import ParameterError


def _linear(fit: Any):
    if not hasattr(fit, "linear_model"):
        raise ParameterError(f"expected a FitResult (with linear_model()), got {type(fit).__name__}")
    return fit.linear_model()


def to_statespace(fit: Any):
    """``(sys, delay)``: the fitted model at its operating point as ``control.StateSpace`` and its input delay [s].

    A fit with a measurement delay (on T only) is refused: one input delay cannot carry it (the
    fit's own ``to_control()`` holds every delay).
    """
    lin = _linear(fit)
    if lin.output_delay:
        raise ParameterError(f"the fit has a measurement delay of {lin.output_delay * 1e3:.4g} ms on T besides the "
                             "input delay, which (sys, delay) cannot carry: use fit.to_control() (exact, discrete) "
                             "or fit.to_control(pade_order=N)")
    return lin.to_control(delays_apart=True), float(lin.delay)


def to_transfer_function(fit: Any, pade_order: int | None = None):
    """The fitted model as a MIMO ``control.TransferFunction``.

    Without ``pade_order`` returns ``(tf, delay)`` with the delay [s] apart; with an integer order
    returns ``(tf * pade(delay), 0.0)``, the delay replaced by its Pade approximant.
    """
    import control  # python-control loads on first use (0.5 s)

    if pade_order is None:
        ss, delay = to_statespace(fit)
        return control.ss2tf(ss), delay
    if not isinstance(pade_order, int) or pade_order < 1:
        raise ParameterError(f"pade_order must be a positive integer, got {pade_order!r}")
    return control.ss2tf(_linear(fit).to_control(pade_order=pade_order)), 0.0  # every delay as its approximant


def model_mat_bytes(fit: Any) -> bytes:
    """The fitted linear model as the bytes of a MATLAB v5 ``.mat`` file (scipy.io.savemat)."""
    import scipy.io  # only for MATLAB files

    lin = _linear(fit)
    op = lin.operating_point
    buf = io.BytesIO()
    scipy.io.savemat(buf, {
        "A": np.asarray(lin.A, float), "B": np.asarray(lin.B, float),
        "C": np.asarray(lin.C, float), "D": np.asarray(lin.D, float),
        "delay": float(lin.delay),
        "output_delay": float(lin.output_delay),  # the measurement delay of T [s], besides the input delay
        "state_names": np.array(lin.state_names, dtype=object),
        "input_names": np.array(lin.input_names, dtype=object),
        "output_names": np.array(lin.output_names, dtype=object),
        "operating_point": {"r1": op.r1, "r2": op.r2, "speed": op.speed, "tension": op.tension},
    }, do_compression=True, oned_as="column")
    return buf.getvalue()
