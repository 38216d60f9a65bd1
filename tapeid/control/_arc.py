"""Adaptive ripple cancellation (ARC, section IV, Fig. 8): settings, the plant it sees, its
stability region, and the automatic regressor phase.

For each reel i the feedforward ``u_ff,i = a_i cos(theta_i) + b_i sin(theta_i)`` is added to that
reel's command, with ``theta_i`` the encoder angle, and the pair adapts on the tension error
``e = g_s (T_ref - T_meas)`` [V] (``g_s`` the tension-sensor gain) as

    a_i[k+1] = a_i[k] + k_i e[k] cos(theta_i[k] + phi_i)
    b_i[k+1] = b_i[k] + k_i e[k] sin(theta_i[k] + phi_i)

which is a gradient step on e^2 when ``phi_i`` is the phase of the plant ``P_i`` from u_i to
T_meas at reel i's rotation frequency ``f_i = V/(2 pi r_i)``, the loops closed. Averaged over a
revolution the coefficients obey ``x[k+1] = x[k] - (k_i g_s |P_i|/2) e^{j(psi_i - phi_i)} x[k]``:
stable when ``|phi_i - psi_i| < 90 deg`` and the gain is small (section IV, [6]).

The region is computed exactly rather than averaged: with ``w_i = (a_i - j b_i) e^{j theta_i}``
the update is linear time-invariant, ``w_i[k+1] = e^{j omega_i T} (w_i[k] + k_i e^{-j phi_i}
e[k])``, ``u_ff,i = Re w_i`` (the internal-model equivalence of [6]), so ARC with the
linearised, held plant and the discrete loops is one LTI system; it is stable when its
spectral radius is below 1 (`ArcPlant.spectral_radius`). `ArcPlant.check` refuses a setting
that is not, and names the phases (at the setting's k) and the largest k (at its phase) that
are. ARC adapts only in steady running and feeds forward only while moving (section IV:
suspended at rest and in start and stop transitions).

The convention (regressor ``theta_i + phi_i``, error ``T_ref - T_meas``, u_ff added to the motor
command u_i after the decoupling, ``psi_i`` the phase from u_i to T_meas with the loops closed,
conjugated when the reels turn backwards) is checked on the lab by the paper's own procedure
(`tapeid.lab.search_arc_phase`): the average of the lab's two instability
boundaries lies within 12 deg of ``psi_i`` at the paper's radii, and the paper's 44/180 deg lie
inside the lab's regions, which no sign flip of phi or of the error would give.

`arc_plant` evaluates ``P_i(e^{j 2 pi f_i T})`` on the linearised lab plant (exact Jacobians of
the one model, zero-order hold with its delay, the discrete loops of the design with their steady
gains); `automatic_arc` schedules ``phi_i = psi_i`` over the radii of a whole reel (the paper's
"this data could be used to set the phi_i parameters in the ARC block automatically").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.control._design import ControllerDesign
from tapeid.control._discretize import discretize
from tapeid.control._loops import zoh_frequency_response, zoh_plant
from tapeid.errors import ParameterError
from tapeid.model import OperatingPoint, PlantParameters, TransportModel, decoupling_matrix, linearise

#: Points of the radius schedule of the automatic phase (interpolated linearly in r1).
ARC_TABLE_POINTS = 12
#: Numbers of an `ArcSettings` in the controller's parameter vector.
ARC_VECTOR_SIZE = 8 + 7 * ARC_TABLE_POINTS


@dataclass(frozen=True)
class ArcSettings:
    """ARC of Fig. 8 for both reels.

    Attributes
    ----------
    enabled : bool
    phi_deg : (float, float)
        Regressor phases phi_1, phi_2 [deg] (used when ``schedule`` is None).
    k : (float, float)
        Adaptation gains k_1, k_2 [1/(V sample)] on the error in sensor volts.
    schedule : tuple of (r1 [m], phi_1 [deg], phi_2 [deg]) or (r1, phi_1, phi_2, k_1, k_2), optional
        Phases (and gains) by reel-1 radius, increasing r1 (`automatic_arc`); linear in r1
        between points (on cos and sin of the phase) and held beyond the ends; rows without
        gains use ``k``.
    """

    enabled: bool = True
    phi_deg: tuple[float, float] = (44.0, 180.0)
    k: tuple[float, float] = (0.06, 0.06)
    schedule: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        for name, pair in (("phi_deg", self.phi_deg), ("k", self.k)):
            if not (isinstance(pair, tuple) and len(pair) == 2) or any(
                    isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in pair):
                raise ParameterError(f"ARC {name} = {pair!r}; expected a pair of finite numbers (reel 1, reel 2)")
        if any(not 0 <= k <= 10 for k in self.k):
            raise ParameterError(f"ARC k = {self.k!r}; expected adaptation gains in [0, 10]")
        if self.schedule is not None:
            r = [row[0] for row in self.schedule]
            if len(self.schedule) < 2 or any(len(row) not in (3, 5) for row in self.schedule) \
                    or np.any(np.diff(r) <= 0):
                raise ParameterError("ARC schedule: expected at least two rows (r1 [m], phi_1 [deg], phi_2 [deg]"
                                     "[, k_1, k_2]) with increasing r1")
            if any(not 0 <= k <= 10 for row in self.schedule for k in row[3:]):
                raise ParameterError("ARC schedule: adaptation gains must lie in [0, 10]")
            if len(self.schedule) > ARC_TABLE_POINTS:
                raise ParameterError(f"ARC schedule: {len(self.schedule)} rows; at most {ARC_TABLE_POINTS}")

    def vector(self) -> list[float]:
        """The numbers the controller step reads (`tapeid.control._runtime`), in its order."""
        p1, p2 = (math.radians(p) for p in self.phi_deg)
        head = [1.0 if self.enabled else 0.0, self.k[0], self.k[1], 0.0 if self.schedule is None else 1.0,
                math.cos(p1), math.sin(p1), math.cos(p2), math.sin(p2)]
        rows = [tuple(row) + (() if len(row) == 5 else self.k) for row in
                (self.schedule or [(0.0, *self.phi_deg), (1.0, *self.phi_deg)])]
        rows += [(rows[-1][0] + i + 1.0, *rows[-1][1:]) for i in range(ARC_TABLE_POINTS - len(rows))]
        table = [row[0] for row in rows]
        for col in (1, 2):
            table += [math.cos(math.radians(row[col])) for row in rows]
            table += [math.sin(math.radians(row[col])) for row in rows]
        for col in (3, 4):
            table += [float(row[col]) for row in rows]
        return head + table

    def gains_at(self, r1: float) -> tuple[float, float]:
        """(k_1, k_2) this setting uses at reel-1 radius ``r1`` [m]."""
        if self.schedule is None or len(self.schedule[0]) == 3:
            return self.k
        r = [row[0] for row in self.schedule]
        return tuple(float(np.interp(r1, r, [row[c] for row in self.schedule])) for c in (3, 4))

    def phase_at(self, r1: float) -> tuple[float, float]:
        """(phi_1, phi_2) [deg] this setting uses at reel-1 radius ``r1`` [m]."""
        if self.schedule is None:
            return self.phi_deg
        r = np.array([row[0] for row in self.schedule])
        out = []
        for col in (1, 2):
            ph = np.radians([row[col] for row in self.schedule])
            c, s = np.interp(r1, r, np.cos(ph)), np.interp(r1, r, np.sin(ph))
            out.append(math.degrees(math.atan2(s, c)))
        return out[0], out[1]


#: ARC switched off (the controller of section III alone).
ARC_OFF = ArcSettings(enabled=False)
#: The paper's setting for reel 2 full, tape winding onto reel 1 (section IV).
PAPER_ARC = ArcSettings(phi_deg=(44.0, 180.0), k=(0.06, 0.06))


@dataclass(frozen=True)
class ArcPlant:
    """What ARC sees at one operating point: ``P_i`` from u_i to T_meas at f_i, loops closed.

    Attributes
    ----------
    operating_point : OperatingPoint
    freqs_hz : (float, float)
        Rotation frequencies f_i = |V|/(2 pi r_i) [Hz].
    phase_deg : (float, float)
        psi_i [deg], wrapped to (-180, 180]: angle P_i(j w_i) when the reels turn forwards (V > 0),
        and its opposite when they turn backwards (the encoder angle then decreases, and the
        regressor sees P_i(-j w_i)).
    gain_n_per_v : (float, float)
        |P_i| [N/V].
    sensor_gain : float
        g_s [V/N].
    """

    operating_point: OperatingPoint
    freqs_hz: tuple[float, float]
    phase_deg: tuple[float, float]
    gain_n_per_v: tuple[float, float]
    sensor_gain: float
    loop: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    sample_time: float = 0.002

    def spectral_radius(self, phi_deg: tuple[float, float], k: tuple[float, float]) -> float:
        """Largest |pole| of the held plant, the loops and both ARCs (the LTI form above)."""
        if self.loop is None:
            raise ParameterError("this ArcPlant carries no closed-loop model (built by arc_plant)")
        A, B, C = self.loop
        n = A.shape[0]
        on = [i for i in range(2) if k[i] != 0]  # a reel whose ARC does not adapt adds nothing
        M = np.zeros((n + 2 * len(on), n + 2 * len(on)))
        M[:n, :n] = A
        e_row = -self.sensor_gain * C[0]  # e = g_s (T_ref - T_meas), deviations
        for m, i in enumerate(on):
            j = n + 2 * m
            M[:n, j] = B[:, i]  # u_ff,i = Re w_i
            w = self.operating_point.speed / (self.operating_point.r1 if i == 0 else self.operating_point.r2)
            c, s = math.cos(w * self.sample_time), math.sin(w * self.sample_time)
            R = np.array([[c, -s], [s, c]])
            p = math.radians(phi_deg[i])
            g = k[i] * (R @ np.array([math.cos(p), -math.sin(p)]))  # k e^{j w T} e^{-j phi}
            M[j:j + 2, j:j + 2] = R
            M[j:j + 2, :n] += np.outer(g, e_row)
        return float(np.max(np.abs(np.linalg.eigvals(M))))

    def stable_phases(self, reel: int, k: float, step_deg: float = 2.0) -> tuple[float, float] | None:
        """The interval of phi_reel [deg] (around psi) with which reel ``reel``'s ARC alone, gain
        ``k``, is stable; None when no phase is."""
        psi = self.phase_deg[reel - 1]
        offs = np.arange(-180.0, 180.0, step_deg)
        ok = [self._alone(reel, psi + o, k) < 1.0 for o in offs]
        if not any(ok):
            return None
        i0 = int(np.argmin(np.abs(offs)))
        if not ok[i0]:
            i0 = int(np.nonzero(ok)[0][0])
        lo = hi = i0
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi < len(offs) - 1 and ok[hi + 1]:
            hi += 1
        return psi + offs[lo] - step_deg / 2, psi + offs[hi] + step_deg / 2

    def largest_gain(self, reel: int, phi_deg: float) -> float:
        """The largest k of reel ``reel``'s ARC alone at phase ``phi_deg`` keeping the loop stable (0: none)."""
        lo, hi = 0.0, 1e-3
        while self._alone(reel, phi_deg, hi) < 1.0 and hi < 1e4:
            lo, hi = hi, 2 * hi
        if hi >= 1e4:
            return math.inf
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self._alone(reel, phi_deg, mid) < 1.0 else (lo, mid)
        return lo

    def _alone(self, reel: int, phi: float, k: float) -> float:
        phis = (phi, 0.0) if reel == 1 else (0.0, phi)
        ks = (k, 0.0) if reel == 1 else (0.0, k)
        return self.spectral_radius(phis, ks)

    def check(self, settings: ArcSettings) -> None:
        """Refuse a setting with which the loop is unstable, naming the region computed."""
        if not settings.enabled:
            return
        r1 = self.operating_point.r1
        phis, ks = settings.phase_at(r1), settings.gains_at(r1)
        rho = self.spectral_radius(phis, ks)
        if rho < 1.0:
            return
        parts = []
        for reel in (1, 2):
            phi, k = phis[reel - 1], ks[reel - 1]
            if k == 0:
                continue
            band = self.stable_phases(reel, k)
            kmax = self.largest_gain(reel, phi)
            where = "no phase" if band is None else f"phi_{reel} in ({band[0]:.1f}, {band[1]:.1f}) deg (mod 360)"
            gain = f"k_{reel} < {kmax:.3g}" if kmax > 1e-9 else "no gain k > 0"
            parts.append(f"reel {reel}: phi_{reel} = {phi:g} deg, k_{reel} = {k:g}; plant phase "
                         f"{self.phase_deg[reel - 1]:.1f} deg at f_{reel} = {self.freqs_hz[reel - 1]:.1f} Hz, |P| = "
                         f"{self.gain_n_per_v[reel - 1]:.3g} N/V; stable for {where} at this k, and for "
                         f"{gain} at this phi")
        raise ParameterError(
            f"ARC setting outside the stability region at r1 = {r1 * 1e3:.2f} mm, r2 = "
            f"{self.operating_point.r2 * 1e3:.2f} mm, {self.operating_point.speed:g} m/s (spectral radius "
            f"{rho:.4f} >= 1): " + "; ".join(parts))


def arc_plant(model: TransportModel, plant: PlantParameters, design: ControllerDesign, op: OperatingPoint,
              effect_params: Mapping[str, float] | None = None, gains: tuple[float, float] | None = None) -> ArcPlant:
    """``P_i(e^{j w_i T})``, i = 1, 2, of the lab plant at ``op`` with the design's loops closed.

    The plant is linearised exactly (`tapeid.model.linearise`) and held at the
    design's period with its delay (`tapeid.control.zoh_frequency_response`); the loops
    are ``u = De [C_v g_v (-V), C_t g_t g_s (-T)] + u_ff`` with De of eq. (19) and the steady
    schedule factors ``gains`` (velocity, tension). The closed loop from ``u_ff`` to the
    outputs is ``(I + G De K)^-1 G`` (eq. (21) with the velocity loop closed as well).
    """
    if op.speed == 0:
        raise ParameterError("ARC needs the reels turning: operating point speed = 0 m/s")
    lin = linearise(model, plant, op, dict(effect_params or {}))
    De = decoupling_matrix(TransportModel(), plant, op.r1, op.r2)
    s = design.schedule
    gv, gt = gains or (s.velocity_steady_gain, s.tension_steady_gain)
    f = np.array([abs(op.speed) / (2 * math.pi * op.r1), abs(op.speed) / (2 * math.pi * op.r2)])
    w = 2 * math.pi * f
    T = design.sample_time
    if np.any(w >= math.pi / T):
        raise ParameterError(f"reel rotation frequencies {f} Hz reach Nyquist ({0.5 / T:g} Hz)")
    G = zoh_frequency_response(lin, T, w)  # (2, 2, 2): outputs [V, T], inputs [u1, u2]
    dd = discretize(design)
    loop = _closed_loop(lin, design, dd, De, gv, gt)
    for m in loop:
        m.setflags(write=False)
    cv, ct = dd.velocity.frequency_response(w), dd.tension.frequency_response(w)
    P = []
    for j in range(2):
        K = np.diag([gv * cv[j], gt * design.tension_sensor_gain * ct[j]])
        cl = np.linalg.solve(np.eye(2) + G[j] @ De @ K, G[j])
        P.append(cl[1, j])  # reel j+1's input to T at reel j+1's frequency
    P = np.array(P)
    # the regressor turns with the reel angle: backwards (theta_i decreasing) it sees P(-j w) = conj P(j w)
    sign = 1.0 if op.speed > 0 else -1.0
    phase = tuple(float((sign * math.degrees(a) + 180.0) % 360.0 - 180.0) for a in np.angle(P))
    return ArcPlant(op, (float(f[0]), float(f[1])), phase, tuple(float(a) for a in np.abs(P)),
                    float(design.tension_sensor_gain), loop, T)


def _closed_loop(lin, design: ControllerDesign, dd, De: np.ndarray, gv: float, gt: float):
    """(A, B, C) of the held plant with both discrete loops closed: input u_ff [V] at the plant,
    output C = the T row (measured tension, deviations)."""
    Ad, Bd, Cd, Dd = zoh_plant(lin, design.sample_time)
    if np.any(np.abs(Dd) > 0):
        raise ParameterError("the held plant has a direct feedthrough; the ARC analysis assumes none")
    At, Bt, Ct, Dt = dd.tension.state_space()
    Av, Bv, Cv, Dv = dd.velocity.state_space()
    n, nt, nv = Ad.shape[0], At.shape[0], Av.shape[0]
    CV, CT = Cd[0:1], Cd[1:2]
    sg = design.tension_sensor_gain
    # e_t = -g_t g_s T, e_v = -g_v V; [v_i, t_i] = [Cv xv + Dv e_v, Ct xt + Dt e_t]; u = De [v_i, t_i] + u_ff
    Et, Ev = -gt * sg * CT, -gv * CV  # errors as rows on the plant state
    N = n + nt + nv
    # [v_i; t_i] = Kx [xp; xt; xv]
    Kx = np.zeros((2, N))
    Kx[0, :n], Kx[0, n + nt:] = (Dv @ Ev)[0], Cv[0]
    Kx[1, :n], Kx[1, n:n + nt] = (Dt @ Et)[0], Ct[0]
    A = np.zeros((N, N))
    A[:n, :n] = Ad
    A[:n] += Bd @ De @ Kx
    A[n:n + nt, :n] = Bt @ Et
    A[n:n + nt, n:n + nt] = At
    A[n + nt:, :n] = Bv @ Ev
    A[n + nt:, n + nt:] = Av
    B = np.zeros((N, 2))
    B[:n] = Bd
    C = np.zeros((1, N))
    C[0, :n] = CT[0]
    return A, B, C


def automatic_arc(model: TransportModel, plant: PlantParameters, design: ControllerDesign, r1_values: Sequence[float],
                  area: float, speed: float, tension: float, k: tuple[float, float] = (0.06, 0.06),
                  effect_params: Mapping[str, float] | None = None,
                  convergence_s: float | None = None) -> tuple[ArcSettings, tuple[ArcPlant, ...]]:
    """ARC with ``phi_i = psi_i`` scheduled on reel-1 radius.

    Parameters
    ----------
    r1_values : sequence of float
        Reel-1 radii [m] of the schedule (at most `ARC_TABLE_POINTS`); r2 = sqrt(area - r1^2)
        (eq. (32)).
    area : float
        r1^2 + r2^2 [m^2], conserved (eq. (32)).
    speed, tension : float
        The run's speed [m/s] and tension [N].
    k : (float, float)
        Adaptation gains; each is checked against the region at every radius.
    convergence_s : float, optional
        Instead of fixed ``k``, schedule ``k_i = 2 T/(g_s |P_i| convergence_s)`` with the radii,
        so that the averaged adaptation has this time constant [s] at every radius.

    Returns
    -------
    (settings, plants) : the settings and the `ArcPlant` at each radius.
    """
    r1s = sorted(float(r) for r in r1_values)
    plants = []
    for r1 in r1s:
        r2sq = area - r1**2
        if r2sq <= 0:
            raise ParameterError(f"r1 = {r1:g} m leaves no radius for reel 2 with r1^2 + r2^2 = {area:g} m^2")
        plants.append(arc_plant(model, plant, design, OperatingPoint(r1, math.sqrt(r2sq), speed, tension), effect_params))
    if convergence_s is None:
        rows = tuple((pl.operating_point.r1, pl.phase_deg[0], pl.phase_deg[1]) for pl in plants)
    else:
        if not (isinstance(convergence_s, (int, float)) and convergence_s > 0):
            raise ParameterError(f"convergence_s = {convergence_s!r} s; expected a positive time")
        T = design.sample_time
        rows = tuple((pl.operating_point.r1, pl.phase_deg[0], pl.phase_deg[1],
                      *(2 * T / (pl.sensor_gain * g * convergence_s) for g in pl.gain_n_per_v)) for pl in plants)
    settings = ArcSettings(k=tuple(float(v) for v in k), schedule=rows)
    for pl in plants:
        pl.check(settings)
    return settings, tuple(plants)


__all__ = [
    "ARC_OFF",
    "ArcSettings",
    "PAPER_ARC",
    "arc_plant",
    "automatic_arc",
]
