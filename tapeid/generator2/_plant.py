"""The paper's nonlinear plant, eqs. (1)-(11), written from the paper in plain numpy.

Independent of ``tapeid``: own state choice, own integrator.

State (one column per run, shape ``(NX, n_runs)``):

    S      tape stretch [m] (eq. 8; the tension is the output eq. 9, T = max(0, K S + D dS/dt))
    r1 r2  reel radii [m] (eqs. 1, 2)
    w1 w2  reel angular velocities [rad/s] (eqs. 6, 7, from eq. 4, 5 with J(r) of eq. 3)
    th1 th2 reel angles [rad]
    q1 q2  motor torques [N m] (a state only with ``amplifier_lag``; else it follows Kt*u)
    Lx     air-film extra span [m] (a state only with ``air_entrainment``; else 0)
    Sb wr thr  with ``idler_roller`` only (``NX_IDLER`` states): S is then the stretch of span a
           (reel 1 to roller), Sb that of span b (roller to reel 2), wr, thr the roller's angular
           velocity [rad/s] and angle [rad]

Integrator: fixed-step explicit trapezoidal rule (Heun, 2nd order) at ``DT_FINE`` = 0.2 ms,
the input held over each fine step (halving the step changes the logged tension by at most one
12-bit converter step, 0.24 mN).
"""

from __future__ import annotations

__all__ = ["TABLE_II"]

import math

import numpy as np

from ._effects import IDLER_RADIUS

#: Table II of the paper (the [plant] table of the dataset), SI units.
TABLE_II = {
    "density": 1607.0,
    "modulus": 8.29e9,
    "thickness": 10e-6,
    "width": 8e-3,
    "span": 0.33,
    "K": 2000.0,
    "D": 2.0,
    "r_inner": 9.75e-3,
    "r_outer": 21.2e-3,
    "J_m": 103.5e-7,
    "Kt": 24.8e-3,
    "beta": 1.03e-4,
}

DT_FINE = 2e-4

S, R1, R2, W1, W2, TH1, TH2, Q1, Q2, LX, SB, WR, THR = range(13)
NX = 10
NX_IDLER = 13
SIGN = np.array([[1.0], [-1.0]])


def K_J(p: dict) -> float:
    """K_J = t_rho t_w pi / 2 of eq. (3)."""
    return p["density"] * p["width"] * math.pi / 2.0


def inertia(p: dict, r):
    """Eq. (3): J(r) = J_m + K_J (r^4 - r_i^4)."""
    return p["J_m"] + K_J(p) * (r**4 - p["r_inner"] ** 4)


class Plant:
    """Right-hand side of the nonlinear model with the effects hooked in (see ``effects.Effects``)."""

    def __init__(self, params: dict, fx):
        self.p = dict(params)
        self.fx = fx  # effects.Effects
        self.kj = K_J(self.p)
        self.eps = self.p["thickness"]
        self.K = self.p["K"]
        self.EA = self.p["K"] * self.p["span"]  # so that EA/span = K exactly
        self.L = self.p["span"]
        self.J_m = self.p["J_m"]
        self.ri4 = self.p["r_inner"] ** 4
        self.g = 4.0 * self.eps * self.kj / (2.0 * math.pi)
        self.kt_col = np.array([[self.p["Kt"]], [self.p["Kt"] * fx.kt_ratio]])
        self.rdot_col = np.array([[-self.eps / (2.0 * math.pi)], [self.eps / (2.0 * math.pi)]])
        self.nx = NX
        if fx.idler_f > 0.0:  # _effects.py, idler_roller
            self.nx = NX_IDLER
            self.L_a, self.L_b = fx.idler_split * self.L, (1.0 - fx.idler_split) * self.L
            self.K_a, self.K_b = self.EA / self.L_a, self.EA / self.L_b
            self.D_a, self.D_b = self.p["D"] * self.L / self.L_a, self.p["D"] * self.L / self.L_b
            self.r_r = IDLER_RADIUS
            self.J_r = self.r_r**2 * (self.K_a + self.K_b) / (2.0 * math.pi * fx.idler_f) ** 2

    def span_tensions(self, x, a):
        """With the idler roller: tensions of spans a and b, and their stretch rates."""
        Sa_dot = self.r_r * x[WR] - a[0] * x[W1]
        Sb_dot = a[1] * x[W2] - self.r_r * x[WR]
        kb = self.EA / (self.L_b + x[LX]) if self.fx.air_dL > 0.0 else self.K_b
        Ta = np.maximum(0.0, self.K_a * x[S] + self.D_a * Sa_dot)
        Tb = np.maximum(0.0, kb * x[SB] + self.D_b * Sb_dot)
        return Ta, Tb, Sa_dot, Sb_dot

    def arms(self, x):
        """Moment arms / tape-feed radii of the two reels, shape (2, n) (eccentricity modulates one)."""
        return self.fx.contact_radii(x[R1:R2 + 1], x[TH1:TH2 + 1])

    def tension(self, x, a=None):
        """Eq. (9) with the slack clamp: T = max(0, K S + D dS/dt), dS/dt = a2 w2 - a1 w1 (eq. 8)."""
        if a is None:
            a = self.arms(x)
        if self.nx == NX_IDLER:  # the sensor is on span b
            _, Tb, _, Sb_dot = self.span_tensions(x, a)
            return Tb, Sb_dot
        Sdot = a[1] * x[W2] - a[0] * x[W1]
        k = self.EA / (self.L + x[LX]) if self.fx.air_dL > 0.0 else self.K
        return np.maximum(0.0, k * x[S] + self.p["D"] * Sdot), Sdot

    def deriv(self, x, u):
        """dx/dt for commands u (2, n) [V] already delayed (the torque path starts here).

        Reel 1 and reel 2 are handled as the two rows of (2, n) slices; ``SIGN`` = (+1, -1) carries
        the opposite signs of the tension and dJ/dt terms in eqs. (6) and (7).
        """
        if self.nx == NX_IDLER:
            return self._deriv_idler(x, u)
        a = self.arms(x)
        T, Sdot = self.tension(x, a)
        dx = self._reel_rates(x, u, a, T, T)
        dx[S] = Sdot
        return dx

    def _deriv_idler(self, x, u):
        """`deriv` with the idler roller: reel 1 pulled by span a, reel 2 by span b, the roller between."""
        a = self.arms(x)
        Ta, Tb, Sa_dot, Sb_dot = self.span_tensions(x, a)
        dx = self._reel_rates(x, u, a, np.stack([Ta, Tb]), Tb)
        dx[S] = Sa_dot
        dx[SB] = Sb_dot
        dx[WR] = self.r_r * (Tb - Ta) / self.J_r
        dx[THR] = x[WR]
        return dx

    def _reel_rates(self, x, u, a, T, T_sensed):
        """dx/dt of the rows both tape paths share: the radii, speeds and angles of the reels, the
        amplifier lag and the air film's span; ``T`` pulls the reels (one tension, or one per span),
        ``T_sensed`` sets the air film's span. The span rows are the caller's."""
        p, fx = self.p, self.fx
        r = x[R1:R2 + 1]
        w = x[W1:W2 + 1]
        c = self.kt_col * u
        tq = x[Q1:Q2 + 1] if fx.amp_tau > 0.0 else c
        J = self.J_m + self.kj * (r**4 - self.ri4)
        dx = np.zeros_like(x)
        dx[R1:R2 + 1] = self.rdot_col * w  # eqs. (1), (2)
        # eqs. (6), (7) with the tension acting on the contact radius, plus the friction effect
        dx[W1:W2 + 1] = (tq - p["beta"] * w - fx.friction(w) + SIGN * (T * a + self.g * r**3 * w * w)) / J
        dx[TH1:TH2 + 1] = w
        if fx.amp_tau > 0.0:
            dx[Q1:Q2 + 1] = (c - tq) / fx.amp_tau
        if fx.air_dL > 0.0:
            V = 0.5 * (a[0] * w[0] + a[1] * w[1])
            dx[LX] = (fx.air_span_steady(V, T_sensed) - x[LX]) / fx.air_tau
        return dx

    def heun(self, x, u, dt=DT_FINE):
        """One explicit-trapezoid (Heun) step, input u (2, n) held."""
        k1 = self.deriv(x, u)
        xp = x + dt * k1
        k2 = self.deriv(xp, u)
        return x + (0.5 * dt) * (k1 + k2)

    def equilibrium_inputs(self, r1, r2, V, T):
        """Commands [V] that hold speed V and tension T at radii r1, r2 with the true effects.

        From eqs. (6), (7) with d(omega)/dt = 0 (the slow radius drift ignored), used to warm-start
        the controller integrators as if the transport had been running for a long time.
        """
        p, fx = self.p, self.fx
        w1, w2 = V / r1, V / r2
        g = 4.0 * self.eps * self.kj / (2.0 * math.pi)
        tq1 = p["beta"] * w1 + fx.friction(w1) - T * r1 - g * r1**3 * w1**2
        tq2 = p["beta"] * w2 + fx.friction(w2) + T * r2 + g * r2**3 * w2**2
        return tq1 / p["Kt"], tq2 / (p["Kt"] * fx.kt_ratio), tq1, tq2
