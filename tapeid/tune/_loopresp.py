"""Loop transfer functions of the paper's two loops, each broken with the other closed (eq. (21)).

With D = G De (2x2, [V, T] from [v_i, t_i]), the velocity compensator C_vel acting on the speed
error [m/s] and the tension compensator C_ten acting on ``g_s`` times the tension error (g_s the
design's tension-sensor gain [V/N]), breaking one loop with the other closed gives

    L_ten = g_s C_ten (d22 - d21 d12 C_vel / (1 + d11 C_vel)),
    L_vel = C_vel (d11 - d12 g_s C_ten d21 / (1 + g_s C_ten d22)),

the loop-at-a-time check of section III ("breaking one loop at a time"). The same formulas serve
numpy complex arrays and `Cx`, the (re, im) pairs the CasADi problems are built from (CasADi has
no complex type).

`SymbolicLoop` writes a compensator's response with some of its numbers symbolic: each section
is evaluated exactly as its prewarped bilinear transform responds (`tapeid.control._discretize`:
``H_d(e^{jwT}) = H_c(j c tan(wT/2))``, ``c = w0/tan(w0 T/2)``), with the prewarp frequency w0
following the tuned numbers by the rule of `tapeid.control.Section`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from tapeid.control import LoopDesign, broken_loops
from tapeid.tune._structure import TunableParameter


class Cx:
    """A complex number (or vector) as a pair of real CasADi/numpy expressions."""

    __slots__ = ("re", "im")

    def __init__(self, re, im=0.0):
        self.re, self.im = re, im

    @staticmethod
    def of(v) -> Cx:
        if isinstance(v, Cx):
            return v
        v = np.asarray(v)
        if np.iscomplexobj(v) or v.dtype.kind in "fi":
            return Cx(ca.DM(np.real(v).astype(float)), ca.DM(np.imag(v).astype(float)))
        raise TypeError(f"cannot make a complex pair of {v!r}")

    def __add__(self, o):
        o = _cx(o)
        return Cx(self.re + o.re, self.im + o.im)

    __radd__ = __add__

    def __sub__(self, o):
        o = _cx(o)
        return Cx(self.re - o.re, self.im - o.im)

    def __rsub__(self, o):
        return _cx(o) - self

    def __mul__(self, o):
        o = _cx(o)
        return Cx(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = _cx(o)
        den = o.re * o.re + o.im * o.im
        return Cx((self.re * o.re + self.im * o.im) / den, (self.im * o.re - self.re * o.im) / den)

    def __rtruediv__(self, o):
        return _cx(o) / self

    def abs2(self):
        return self.re * self.re + self.im * self.im


def _cx(o) -> Cx:
    if isinstance(o, Cx):
        return o
    if isinstance(o, (int, float)):
        return Cx(o, 0.0)
    if isinstance(o, complex):
        return Cx(o.real, o.imag)
    if isinstance(o, (ca.SX, ca.MX, ca.DM)):
        return Cx(o, 0.0)
    return Cx.of(o)


def decoupled_loops(D, c_vel, c_ten, gs: float):
    """(L_ten, L_vel) of eq. (21)'s loops on the decoupled plant ``D``, one broken with the other
    closed (`tapeid.control.broken_loops`, the sensor gain ``gs`` on the tension compensator).

    ``D`` is a sequence-like with ``D[i][j]`` = d_{i+1, j+1} (arrays over frequency, or `Cx`).
    """
    return broken_loops(D[0][0], D[0][1], D[1][0], D[1][1], c_vel, c_ten * gs)


def loops_numeric(D: np.ndarray, c_vel: np.ndarray, c_ten: np.ndarray, gs: float):
    """`decoupled_loops` for a numpy D of shape (nw, 2, 2)."""
    return decoupled_loops([[D[:, 0, 0], D[:, 0, 1]], [D[:, 1, 0], D[:, 1, 1]]], c_vel, c_ten, gs)


def _factor_at(wn, zeta, nu) -> Cx:
    """A normalised factor at s = j nu: (s/wn + 1), s (wn = 0), or s^2/wn^2 + 2 zeta s/wn + 1."""
    if zeta is None:
        if isinstance(wn, (int, float)) and wn == 0.0:
            return Cx(0.0 * nu, nu)
        return Cx(1.0 + 0.0 * nu, nu / wn)
    return Cx(1.0 - nu * nu / (wn * wn), 2.0 * zeta * nu / wn)


class SymbolicLoop:
    """The discrete response C(e^{jwT}) of ``loop`` with the numbers of ``params`` given by ``values``.

    ``values`` are CasADi expressions (or floats) of the tuned numbers in their own units, in the
    order of ``params`` (only those with ``p.loop == loop.name`` are used).
    """

    def __init__(self, loop: LoopDesign, T: float, params: Sequence[TunableParameter], values: Sequence):
        self.loop, self.T = loop, T
        mine = [(p, v) for p, v in zip(params, values) if p.loop == loop.name]
        self.gain = next((v for p, v in mine if p.section is None), loop.gain)
        self.sections = []
        for s in loop.sections:
            groups = {}
            for kind in ("zeros", "poles"):
                fl = []
                for i, f in enumerate(getattr(s, kind)):
                    ch = {p.quantity: v for p, v in mine if p.section == s.name and p.kind == kind and p.index == i}
                    fl.append(self._factor(f, ch))
                groups[kind] = fl
            self.sections.append((s, groups["zeros"], groups["poles"], self._prewarp(s, groups)))

    @staticmethod
    def _factor(f, ch):
        if f.zeta is None:
            if "rad_s" in ch:
                return ch["rad_s"], None
            if "hz" in ch:
                return 2 * math.pi * ch["hz"], None
            return f.wn, None
        if "freq_hz" in ch or "re_over_im" in ch:
            root = math.sqrt(1.0 - f.zeta**2)
            fr = ch.get("freq_hz", f.wn * root / (2 * math.pi))
            q = ch.get("re_over_im", f.zeta / root)
            h = (1 + q * q) ** 0.5
            return 2 * math.pi * fr * h, q / h
        return ch.get("wn_rad_s", f.wn), ch.get("zeta", f.zeta)

    @staticmethod
    def _prewarp(s, groups):
        """The section's prewarp frequency [rad/s] (rule of `tapeid.control.Section`)."""
        if s.prewarp_given:
            return s.prewarp_rad_s
        for kind in ("zeros", "poles"):
            for wn, zeta in groups[kind]:
                if zeta is not None:
                    if isinstance(wn, (int, float)) and isinstance(zeta, (int, float)):
                        return wn * math.sqrt(1 - 2 * zeta**2) if zeta**2 < 0.5 else wn
                    return ca.if_else(zeta * zeta < 0.5, wn * ca.sqrt(ca.fmax(1 - 2 * zeta * zeta, 1e-12)), wn)
        corners = [wn for kind in ("zeros", "poles") for wn, zeta in groups[kind]
                   if zeta is None and not (isinstance(wn, (int, float)) and wn == 0.0)]
        if not corners:
            return 0.0
        if all(isinstance(c, (int, float)) for c in corners):
            return float(np.exp(np.mean(np.log(corners))))
        return ca.exp(sum(ca.log(c) for c in corners) / len(corners))

    def at(self, w) -> Cx:
        """C(e^{j w T}) at numeric or symbolic frequencies ``w`` [rad/s]."""
        T = self.T
        if isinstance(w, np.ndarray):
            w = ca.DM(w)
        half = w * (T / 2)
        tan_half = ca.tan(half) if isinstance(w, (ca.SX, ca.MX, ca.DM)) else math.tan(half)
        return self.at_tan(tan_half)

    def at_tan(self, tan_half) -> Cx:
        """C at ``tan(w T/2) = tan_half`` (numeric or symbolic): the prewarped biquads depend on w only so."""
        T = self.T
        out = Cx(self.gain * (1.0 + 0.0 * tan_half), 0.0 * tan_half)
        for _, zeros, poles, w0 in self.sections:
            if isinstance(w0, (int, float)) and w0 == 0.0:
                c = 2.0 / T
            else:
                c = w0 / ca.tan(w0 * T / 2) if not isinstance(w0, (int, float)) else w0 / math.tan(w0 * T / 2)
            nu = c * tan_half
            for wn, zeta in zeros:
                out = out * _factor_at(wn, zeta, nu)
            for wn, zeta in poles:
                out = out / _factor_at(wn, zeta, nu)
        return out


def plant_at_symbolic(plant, w) -> list[list[Cx]]:
    """D(e^{j w T}) of a `RadiusPlant` at a symbolic frequency ``w`` [rad/s] (exact, real-ified solve)."""
    Phi, G1, G0, C = plant.Phi, plant.Gamma1, plant.Gamma0, plant.C
    n = Phi.shape[0]
    cw, sw = ca.cos(w * plant.T), ca.sin(w * plant.T)
    eye = ca.DM.eye(n)
    Mr, Mi = cw * eye - ca.DM(Phi), sw * eye
    Mbig = ca.vertcat(ca.horzcat(Mr, -Mi), ca.horzcat(Mi, Mr))
    Gr = ca.DM(G1) + ca.DM(G0) * cw  # G1 + G0 z^-1, z^-1 = cw - j sw
    Gi = -ca.DM(G0) * sw
    X = ca.solve(Mbig, ca.vertcat(Gr, Gi))
    Xr, Xi = X[:n, :], X[n:, :]
    Yr, Yi = ca.DM(C) @ Xr, ca.DM(C) @ Xi
    k = plant.n_delay
    dr, di = ca.cos(k * w * plant.T), -ca.sin(k * w * plant.T)  # z^-n
    return [[Cx(Yr[i, j] * dr - Yi[i, j] * di, Yr[i, j] * di + Yi[i, j] * dr) for j in range(2)] for i in range(2)]
