"""Features of a measured frequency response that the paper reads off its plots (Fig. 4).

The paper reports the run-time tension resonance (22 Hz) and the phase lag at it relative to the
low-frequency phase (128 deg, against the model's 65). On a closed-loop noise-injection record
the lowest lines are the least reliable (the loops' integrators reject the injection there), so
the low-frequency phase is taken from a straight line fitted to the unwrapped phase over a band
of well-excited lines (3-10 Hz by default) and extrapolated to 0 Hz: at low frequency the phase
of a plant with delays, lags and a resonance above the band is linear in frequency.
"""

from __future__ import annotations

__all__ = ["Resonance", "frf_resonance", "resonance"]

from dataclasses import dataclass

import numpy as np

from tapeid.errors import ParameterError


@dataclass(frozen=True)
class Resonance:
    """The peak of one channel's magnitude and the phase lag there.

    Attributes
    ----------
    channel : str
    peak_hz : float
        Frequency [Hz] of the largest magnitude inside the search band.
    peak_db : float
        The magnitude there [dB].
    lag_deg : float
        Phase at 0 Hz (extrapolated) minus the phase at the peak [deg]; positive is a lag.
    """

    channel: str
    peak_hz: float
    peak_db: float
    lag_deg: float


def resonance(freqs_hz, response, channel: str = "", band_hz=(5.0, 150.0),
              low_band_hz=(3.0, 10.0)) -> Resonance:
    """Peak and phase lag of one complex response ``response`` on the grid ``freqs_hz`` [Hz]."""
    f = np.asarray(freqs_hz, dtype=float)
    g = np.asarray(response, dtype=complex)
    if f.shape != g.shape or f.ndim != 1:
        raise ParameterError(f"resonance: frequencies {f.shape} and response {g.shape} must be equal 1-D arrays")
    in_band = (f >= band_hz[0]) & (f <= band_hz[1])
    low = (f >= low_band_hz[0]) & (f <= low_band_hz[1])
    if in_band.sum() < 3 or low.sum() < 2:
        raise ParameterError(f"resonance: the grid {f.min():g}-{f.max():g} Hz does not cover the search band "
                             f"{band_hz} Hz and the low-frequency band {low_band_hz} Hz")
    k = int(np.flatnonzero(in_band)[np.argmax(np.abs(g[in_band]))])
    phase = np.unwrap(np.angle(g)) * 180.0 / np.pi
    slope, phase0 = np.polyfit(f[low], phase[low], 1)
    return Resonance(channel, float(f[k]), float(20 * np.log10(np.abs(g[k]))), float(phase0 - phase[k]))


def frf_resonance(frf, channel: str, **kwargs) -> Resonance:
    """`resonance` of one channel (``"u2->T"``) of a measured `FrequencyResponse`."""
    return resonance(frf.freqs_hz, frf.channel(channel), channel, **kwargs)
