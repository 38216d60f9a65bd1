"""Frequency response measured on the nonlinear simulation (the paper's Fig. 3).

For every frequency and input a small sine is added to the trim input and the nonlinear model is
simulated next to an unperturbed twin from the same state; the difference of the two outputs is
the small-signal response along the (slowly drifting) trajectory, free of the drift itself. After
a pre-roll that lets the transient die out, the Fourier coefficient over a whole number of periods
gives G(j w) = Y/U. The input is held between samples, so the measured ratio carries the hold's
(1 - e^{-jwT})/(jwT); it is divided out. All runs go through one `Simulator.simulate_runs` call.

The radii drift during the record (eqs. (1)-(2)); the run starts where the radii reach the
operating point in the middle of the analysis window, so the comparison is with the linear model
at the window's centre.
"""

from __future__ import annotations

__all__ = ["simulated_frequency_response"]

import math

import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._linearize import trim
from tapeid.model._parameters import OperatingPoint, PlantParameters
from tapeid.model._physics import TransportModel
from tapeid.model._sampled import hold_factor
from tapeid.model._simulate import Simulator


def simulated_frequency_response(
    model: TransportModel,
    plant: PlantParameters,
    op: OperatingPoint,
    freqs_hz: np.ndarray,
    amplitude: float = 0.02,
    sample_time: float = 1e-4,
    pre_roll: float = 0.6,
    min_window: float = 1.0,
    effect_params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """G(j 2 pi f) of the nonlinear model by sine perturbation, shape (nf, 2, 2).

    Parameters
    ----------
    freqs_hz : array
        Test frequencies [Hz]; each is moved to the nearest whole number of periods in the window.
    amplitude : float
        Sine amplitude [V] on one input at a time; small, so the response stays linear.
    sample_time : float
        Integration and hold period [s]; 0.1 ms keeps aliasing negligible up to a few hundred Hz.
    pre_roll, min_window : float
        Seconds simulated before the analysis window, and its least length [s].

    Returns
    -------
    freqs_hz : ndarray
        The frequencies actually used [Hz].
    G : ndarray (nf, 2, 2) complex
    """
    freqs_hz = np.asarray(freqs_hz, dtype=float)
    if freqs_hz.ndim != 1 or np.any(freqs_hz <= 0) or np.any(freqs_hz >= 0.25 / sample_time):
        raise ParameterError(f"frequencies must be positive and below a quarter of the rate 1/{sample_time:g} s")
    p = model.parameter_vector(plant, effect_params)
    window = max(min_window, 1.0 / freqs_hz.min())
    n_pre = int(round(pre_roll / sample_time))
    n_win = int(round(window / sample_time))
    n_total = n_pre + n_win
    t = np.arange(n_total) * sample_time
    # Whole number of periods in the window, so the DFT bin is exact.
    cycles = np.maximum(1, np.round(freqs_hz * n_win * sample_time))
    f_used = cycles / (n_win * sample_time)

    t_centre = (n_pre + n_win / 2) * sample_time
    eps = plant.thickness
    r1_start = op.r1 + eps * (op.speed / op.r1) * t_centre / (2 * math.pi)  # eq. (1) run backwards
    r2_start = op.r2 - eps * (op.speed / op.r2) * t_centre / (2 * math.pi)  # eq. (2)
    start = OperatingPoint(r1_start, r2_start, op.speed, op.tension)
    x0, u0 = trim(model, plant, start, p)

    nf = len(f_used)
    U = np.repeat(u0[None, None, :], 2 * nf + 1, axis=0) * np.ones((1, n_total, 1))
    for j in range(2):
        for k, f in enumerate(f_used):
            U[1 + j * nf + k, :, j] += amplitude * np.sin(2 * np.pi * f * t)
    sim = Simulator(model, sample_time=sample_time, substeps=1)
    runs = sim.simulate_runs(np.repeat(x0[None], 2 * nf + 1, axis=0), U, p)
    y_nominal = runs[0].y

    win = slice(n_pre, n_total)
    G = np.empty((nf, 2, 2), dtype=complex)
    for j in range(2):
        for k, f in enumerate(f_used):
            e = np.exp(-2j * np.pi * f * t[win])
            dy = runs[1 + j * nf + k].y[win] - y_nominal[win]
            du = U[1 + j * nf + k, win, j] - u0[j]
            G[k, :, j] = (e @ dy) / (e @ du)
    w = 2 * np.pi * f_used
    return f_used, G / hold_factor(w, sample_time)[:, None, None]
