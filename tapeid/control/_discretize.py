"""Continuous loop compensators -> cascaded biquads at the controller's sample rate.

Section III-B: "The z-transform of each biquadratic term ... was computed by frequency prewarping
at its notch frequency. The results were then cascaded". Each `Section` of a design is mapped by
its own bilinear transform

    s = c (z - 1)/(z + 1),   c = w0 / tan(w0 T / 2)

with ``w0`` the section's prewarp frequency (``c = 2/T``, plain Tustin, when ``w0 = 0``). Because
a section of equal-or-lower numerator order is mapped exactly,
``H_d(e^{j w T}) = H_c(j c tan(w T / 2))``: its response is the continuous one with the frequency
axis warped, and the warp is the identity at ``w0``. The integrator of a loop is discretised with
the section it sits in (for the paper's C_ten: with the 22 Hz notch, C_vel: with the PI zero); it
stays a pole at z = 1 with a low-frequency gain off by ``tan(w0 T/2)/(w0 T/2)`` (0.7 % at 22 Hz).
"""

from __future__ import annotations

__all__ = [
    "Agreement",
    "Biquad",
    "DiscreteDesign",
    "DiscreteLoop",
    "NotchCentre",
    "bilinear_section",
    "compare",
    "discretize",
    "discretize_loop",
    "notch_centres",
]

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from tapeid.control._design import LOOPS, ControllerDesign, LoopDesign, Section
from tapeid.errors import ParameterError


@dataclass(frozen=True)
class Biquad:
    """``(b0 + b1 z^-1 + b2 z^-2)/(1 + a1 z^-1 + a2 z^-2)``, realised in transposed direct form II.

    A first-order section has ``b2 = a2 = 0``. Two states per section either way.
    """

    name: str
    b: tuple[float, float, float]
    a: tuple[float, float]
    prewarp_rad_s: float

    def frequency_response(self, w_rad_s, T: float) -> np.ndarray:
        zi = np.exp(-1j * np.asarray(w_rad_s, dtype=float) * T)
        b0, b1, b2 = self.b
        a1, a2 = self.a
        return (b0 + b1 * zi + b2 * zi**2) / (1 + a1 * zi + a2 * zi**2)

    @property
    def dc_sum(self) -> tuple[float, float]:
        """(b0+b1+b2, 1+a1+a2): numerator and denominator at z = 1."""
        return sum(self.b), 1.0 + sum(self.a)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(np.trim_zeros(np.array(self.b), "b"))

    @property
    def poles(self) -> np.ndarray:
        return np.roots(np.trim_zeros(np.array((1.0,) + self.a), "b"))


@dataclass(frozen=True)
class DiscreteLoop:
    """A loop compensator at sample period ``T``: ``gain * prod(biquads)``."""

    name: str
    gain: float
    biquads: tuple[Biquad, ...]
    T: float

    @property
    def n_states(self) -> int:
        return 2 * len(self.biquads)

    def frequency_response(self, w_rad_s) -> np.ndarray:
        """C(e^{j w T}) [output units per error unit]."""
        h = np.full(np.shape(w_rad_s), self.gain, dtype=complex)
        for bq in self.biquads:
            h = h * bq.frequency_response(w_rad_s, self.T)
        return h

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of the cascade, states in the order used by the controller step.

        The input is the scaled error (``gain`` is applied at the input, as in the controller).
        """
        n = self.n_states
        A = np.zeros((n, n))
        B = np.zeros((n, 1))
        # y_i = b0 x_i + s1;  s1' = b1 x_i - a1 y_i + s2;  s2' = b2 x_i - a2 y_i;  x_{i+1} = y_i
        # Express x_i = Cx s + Dx e for each stage (e: cascade input).
        Cx = np.zeros((1, n))
        Dx = np.array([[self.gain]])
        for i, bq in enumerate(self.biquads):
            b0, b1, b2 = bq.b
            a1, a2 = bq.a
            j = 2 * i
            Cy = b0 * Cx.copy()
            Cy[0, j] += 1.0
            Dy = b0 * Dx
            A[j] = b1 * Cx[0] - a1 * Cy[0]
            A[j, j + 1] += 1.0
            B[j] = b1 * Dx[0] - a1 * Dy[0]
            A[j + 1] = b2 * Cx[0] - a2 * Cy[0]
            B[j + 1] = b2 * Dx[0] - a2 * Dy[0]
            Cx, Dx = Cy, Dy
        return A, B, Cx, Dx

    def steady_state(self, output: float) -> np.ndarray:
        """States that hold the cascade at constant ``output`` with zero input (the integrator holds it).

        Used to start the controller at a trim point without a bump. Raises `ParameterError`
        when the loop has no integrator and ``output`` is nonzero.
        """
        tol = 1e-9
        k_int = [i for i, bq in enumerate(self.biquads) if abs(bq.dc_sum[1]) < tol]
        if not k_int:
            if output != 0.0:
                raise ParameterError(f"loop '{self.name}' has no integrator: it cannot hold output {output:g} "
                                     "at zero error")
            return np.zeros(self.n_states)
        k = k_int[0]
        after = 1.0
        for bq in self.biquads[k + 1:]:
            num, den = bq.dc_sum
            after *= num / den
        x = 0.0  # input to each section in turn
        states = []
        for i, bq in enumerate(self.biquads):
            b0, b1, b2 = bq.b
            a1, a2 = bq.a
            if i < k:
                y = 0.0
            elif i == k:
                y = output / after
            else:
                num, den = bq.dc_sum
                y = x * num / den
            s2 = b2 * x - a2 * y
            s1 = y - b0 * x
            states += [s1, s2]
            x = y
        return np.asarray(states)


def bilinear_section(section: Section, T: float, prewarp: bool = True) -> Biquad:
    """The z-domain biquad of one section by the (prewarped) bilinear transform.

    Parameters
    ----------
    section : Section
    T : float
        Sample period [s].
    prewarp : bool
        Prewarp at ``section.prewarp_rad_s``; False gives plain Tustin (``c = 2/T``).
    """
    w0 = section.prewarp_rad_s if prewarp else 0.0
    if w0 * T / 2 >= math.pi / 2 * 0.999:
        raise ParameterError(f"section '{section.name}': prewarp frequency {w0:g} rad/s is at or beyond Nyquist "
                             f"({math.pi / T:g} rad/s)")
    c = w0 / math.tan(w0 * T / 2) if w0 > 0 else 2.0 / T
    num, den = section.numerator(), section.denominator()
    m = max(len(num), len(den)) - 1  # the section's order: multiply through by (z+1)^m
    zm1, zp1 = np.array([1.0, -1.0]), np.array([1.0, 1.0])

    def mapped(poly):
        out = np.zeros(m + 1)
        deg = len(poly) - 1
        for i, coef in enumerate(poly):
            k = deg - i  # power of s
            term = coef * c**k * np.polymul(np.poly1d(zm1) ** k, np.poly1d(zp1) ** (m - k)).coeffs
            out[m + 1 - len(term):] += term
        return out

    bz, az = mapped(num), mapped(den)
    bz, az = bz / az[0], az / az[0]
    bz = np.concatenate([bz, np.zeros(3 - len(bz))])
    az = np.concatenate([az, np.zeros(3 - len(az))])
    return Biquad(section.name, (float(bz[0]), float(bz[1]), float(bz[2])), (float(az[1]), float(az[2])), w0)


def discretize_loop(loop: LoopDesign, T: float, prewarp: bool = True) -> DiscreteLoop:
    """Cascade of prewarped biquads of ``loop`` at sample period ``T`` [s]."""
    return DiscreteLoop(loop.name, loop.gain, tuple(bilinear_section(s, T, prewarp) for s in loop.sections), T)


@dataclass(frozen=True)
class DiscreteDesign:
    """Both discretised loops of a design."""

    velocity: DiscreteLoop
    tension: DiscreteLoop

    @property
    def loops(self) -> Mapping[str, DiscreteLoop]:
        """The loops by name (`LOOPS`: tension, velocity), as `ControllerDesign.loops`."""
        return MappingProxyType(dict(zip(LOOPS, (self.tension, self.velocity))))


def discretize(design: ControllerDesign, prewarp: bool = True) -> DiscreteDesign:
    """Both loops of ``design`` at its sample rate."""
    T = design.sample_time
    return DiscreteDesign(discretize_loop(design.velocity_loop, T, prewarp),
                          discretize_loop(design.tension_loop, T, prewarp))


@dataclass(frozen=True)
class Agreement:
    """Where a discrete compensator parts from its continuous original on a frequency grid.

    Attributes
    ----------
    w_rad_s : ndarray
        The grid [rad/s], up to Nyquist.
    mag_db, phase_deg : ndarray
        Discrete minus continuous, magnitude [dB] and phase [deg].
    parts_at_rad_s : float
        The first grid frequency where ``|mag_db| > db_tol`` or ``|phase_deg| > deg_tol`` (inf if none).
    """

    w_rad_s: np.ndarray
    mag_db: np.ndarray
    phase_deg: np.ndarray
    parts_at_rad_s: float
    db_tol: float
    deg_tol: float


def compare(loop: LoopDesign, discrete: DiscreteLoop, n: int = 2000, db_tol: float = 1.0, deg_tol: float = 5.0,
            w_min: float = 0.1) -> Agreement:
    """Discrete vs continuous response on a log grid from ``w_min`` to just below Nyquist."""
    w = np.logspace(math.log10(w_min), math.log10(0.999 * math.pi / discrete.T), n)
    hc = loop.frequency_response(w)
    hd = discrete.frequency_response(w)
    mag = 20 * np.log10(np.abs(hd) / np.abs(hc))
    ph = np.degrees(np.angle(hd / hc))
    bad = np.nonzero((np.abs(mag) > db_tol) | (np.abs(ph) > deg_tol))[0]
    return Agreement(w, mag, ph, float(w[bad[0]]) if len(bad) else math.inf, db_tol, deg_tol)


@dataclass(frozen=True)
class NotchCentre:
    """Frequency of least gain [rad/s] of a loop near one of its notches, continuous and discrete."""

    section: str
    continuous_rad_s: float
    discrete_rad_s: float

    @property
    def relative_error(self) -> float:
        return abs(self.discrete_rad_s / self.continuous_rad_s - 1.0)


def notch_centres(loop: LoopDesign, discrete: DiscreteLoop, whole_loop: bool = True) -> tuple[NotchCentre, ...]:
    """The centre of each notch (section with complex zeros) of ``loop`` and of its discretisation.

    The centre is the local minimum of ``|C|`` within +-30 % of the section's notch frequency,
    found by a bounded scalar minimisation (scipy) of the whole loop's gain (``whole_loop``) or of
    the section's alone.
    """
    from scipy.optimize import minimize_scalar  # scipy.optimize loads on first use

    out = []
    for sec, bq in zip(loop.sections, discrete.biquads):
        pairs = [f for f in sec.zeros if f.zeta is not None]
        if not pairs:
            continue
        w0 = pairs[0].notch_rad_s
        if whole_loop:
            fc, fd = loop.frequency_response, discrete.frequency_response
        else:
            fc = lambda w, s=sec: np.polyval(s.numerator(), 1j * w) / np.polyval(s.denominator(), 1j * w)  # noqa: E731
            fd = lambda w, b=bq: b.frequency_response(w, discrete.T)  # noqa: E731
        hi = min(1.3 * w0, 0.999 * math.pi / discrete.T)
        bounds = (math.log(0.7 * w0), math.log(hi))
        cen = [float(np.exp(minimize_scalar(lambda lw, f=f: float(np.abs(f(np.exp(lw)))), bounds=bounds,
                                            method="bounded", options={"xatol": 1e-10}).x)) for f in (fc, fd)]
        out.append(NotchCentre(sec.name, cen[0], cen[1]))
    return tuple(out)
