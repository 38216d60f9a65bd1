"""The loops of the paper's sequential loop closing (section III), their margins and stability.

Given the 2x2 plant frequency response ``G(jw)`` (outputs [V, T], inputs [u1, u2]), the
decoupling matrix ``De`` of eq. (19) and a `ControllerDesign`, the decoupled plant is
``D = G De`` (inputs [v_i, t_i]) and the controller is ``K = diag(k_v C_vel, k_t g_s C_ten)``
acting on the errors [V_ref - V, T_ref - T]; ``g_s`` is the design's tension-sensor gain [V/N]
and ``k_v``, ``k_t`` the gain-schedule factors. Each loop is broken at its compensator's output:

- alone:            ``L_t = K_t d22``,  ``L_v = K_v d11``;
- the other closed: ``L_t = K_t (d22 - d21 K_v d12 / (1 + K_v d11))`` and
  ``L_v = K_v (d11 - d12 K_t d21 / (1 + K_t d22))`` (eq. (21), top left, with the velocity PI).

For the discrete design (``discrete=True``) ``C`` is the prewarped biquad cascade evaluated at
``e^{jwT}``. A `LinearModel` plant is then discretised exactly with its zero-order hold and input
delay (`zoh_plant`: the half-sample delay of the hold, the fractional delay and the aliasing all
included). A plant given only as a response on a grid ``(w, G)`` is multiplied by the hold
``(1 - e^{-jwT})/(jwT)`` (magnitude sinc(wT/2), phase -wT/2), its aliases neglected: good while
``G`` is small at Nyquist. A plant response measured from sampled data (a `FrequencyResponse`)
already is the sampled plant and is used as it is.

Margins are computed between the grid points: the loop is taken as piecewise linear in log w
(log-magnitude and unwrapped phase) for the crossovers and piecewise linear in the complex plane
for the distance to -1. python-control's `stability_margins` on a `FrequencyResponseData` and
`disk_margins` are the references the tests compare with.
"""

from __future__ import annotations

__all__ = [
    "ClosedLoopStability",
    "FROZEN_STATES",
    "LoopMargins",
    "LoopResponse",
    "LoopSet",
    "PAPER_TENSION_CROSSOVER_RAD_S",
    "PAPER_TENSION_PM_DEG",
    "SensorGainChoice",
    "broken_loops",
    "closed_loop_stability",
    "default_grid",
    "frozen_state_space",
    "loop_margins",
    "loop_responses",
    "margins_from_response",
    "plant_response",
    "sampled_closed_loop",
    "tension_sensor_gain_for_crossover",
    "zoh_frequency_response",
    "zoh_plant",
]

import math
from dataclasses import dataclass, replace

import numpy as np

from tapeid.control._design import LOOPS, ControllerDesign
from tapeid.control._discretize import discretize
from tapeid.errors import ParameterError
from tapeid.model import delay_line_state_space, hold_factor, sampled_frequency_response, zoh_sample

#: The paper's tension-loop crossover [rad/s] and phase margin [deg] (section III-B).
PAPER_TENSION_CROSSOVER_RAD_S = 113.0
PAPER_TENSION_PM_DEG = 45.0

#: States frozen in the stability check: the radii drift slowly (eqs. (1)-(2)) and the reel
#: angles feed nothing back; the paper's loops are designed on this quasi-steady model (II-C).
FROZEN_STATES = ("r1", "r2", "theta1", "theta2")



# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class LoopMargins:
    """Classical and disk margins of one broken loop.

    Attributes
    ----------
    loop, condition : str
        ``"tension_loop"``/``"velocity_loop"`` (`LOOPS`); ``"alone"`` or ``"other_closed"``.
    crossover_rad_s : float
        Lowest gain crossover ``|L| = 1`` [rad/s]; 0 when the loop never crosses on the grid.
    crossovers_rad_s, phase_margins_deg : tuple of float
        Every gain crossover on the grid and the phase margin there [deg].
    pm_deg : float
        The phase margin of least magnitude over all crossovers [deg] (inf if none), as
        python-control reports it; ``pm_crossover_rad_s`` is where it occurs.
    gm_db : float
        Gain margin [dB] at the phase crossover (``L`` on the negative real axis) whose margin is
        closest to 0 dB (inf if none); negative: the gain must fall by that much to reach the
        stability boundary there (an unstable loop, or a conditionally stable one).
    phase_crossover_rad_s : float
        Where ``gm_db`` occurs [rad/s] (0 if none).
    phase_crossovers_rad_s, gain_margins_db : tuple of float
        Every phase crossover on the grid (a discrete loop's Nyquist end point included) and the
        gain margin there [dB]: with several, the one closest to 0 dB need not be the binding one.
    ms_db : float
        Peak sensitivity ``max |1/(1+L)|`` [dB], at ``ms_rad_s``.
    disk_margin : float
        Balanced (skew 0) disk margin ``alpha = min 2|1+L|/|1-L|`` [-]; ``disk_gm_db`` [dB] and
        ``disk_pm_deg`` [deg] are the gain and phase variations it guarantees.

    Margins describe the distance to instability of a loop whose closed loop is stable; whether
    it is, check from state space with `closed_loop_stability` (or count encirclements).
    """

    loop: str
    condition: str
    crossover_rad_s: float
    crossovers_rad_s: tuple[float, ...]
    phase_margins_deg: tuple[float, ...]
    pm_deg: float
    pm_crossover_rad_s: float
    gm_db: float
    phase_crossover_rad_s: float
    ms_db: float
    ms_rad_s: float
    disk_margin: float
    disk_gm_db: float
    disk_pm_deg: float
    phase_crossovers_rad_s: tuple[float, ...] = ()
    gain_margins_db: tuple[float, ...] = ()

    @property
    def pm_at_crossover_deg(self) -> float:
        """Phase margin at the lowest crossover [deg] (inf if none)."""
        return self.phase_margins_deg[0] if self.phase_margins_deg else math.inf


@dataclass(frozen=True)
class LoopResponse:
    """One broken loop ``L(jw)`` on a grid ``w_rad_s`` [rad/s]."""

    loop: str
    condition: str
    w_rad_s: np.ndarray
    L: np.ndarray
    discrete: bool

    def margins(self) -> LoopMargins:
        return margins_from_response(self.w_rad_s, self.L, self.loop, self.condition)

    def to_frd(self):
        """The loop as a python-control `FrequencyResponseData` (interpolating)."""
        import control  # python-control loads on first use (0.5 s)

        return control.frd(self.L, self.w_rad_s, smooth=True)


@dataclass(frozen=True)
class LoopSet:
    """The four broken loops of the sequential loop closing and the decoupled plant ``D = G De``.

    ``decoupled`` has shape (nf, 2, 2): outputs [V, T], inputs [v_i, t_i], the hold included
    for a discrete design. ``controller`` has shape (nf, 2): ``[K_v, K_t]`` (schedule factors and
    sensor gain included).
    """

    w_rad_s: np.ndarray
    decoupled: np.ndarray
    controller: np.ndarray
    tension_alone: LoopResponse
    tension: LoopResponse
    velocity_alone: LoopResponse
    velocity: LoopResponse
    discrete: bool

    def all(self) -> tuple[LoopResponse, ...]:
        return (self.tension, self.velocity, self.tension_alone, self.velocity_alone)

    def margins(self) -> tuple[LoopMargins, ...]:
        """Margins of (tension, velocity) each with the other closed, then each alone."""
        return tuple(r.margins() for r in self.all())

    def closed_loop(self) -> np.ndarray:
        """Both loops closed: (nf, 2, 2) from [V_ref, T_ref] to [V, T] (Fig. 7)."""
        DK = self.decoupled * self.controller[:, None, :]
        eye = np.eye(2)[None]
        return np.linalg.solve(eye + DK, DK)

    def tension_closed(self) -> np.ndarray:
        """Eq. (21): tension loop closed, (nf, 2, 2) from [v_i, T_ref] to [V, T] (Fig. 6)."""
        d = self.decoupled
        kt = self.controller[:, 1]
        den = 1.0 + d[:, 1, 1] * kt
        out = np.empty_like(d)
        out[:, 0, 0] = d[:, 0, 0] - d[:, 0, 1] * d[:, 1, 0] * kt / den
        out[:, 0, 1] = d[:, 0, 1] * kt / den
        out[:, 1, 0] = d[:, 1, 0] / den
        out[:, 1, 1] = d[:, 1, 1] * kt / den
        return out


@dataclass(frozen=True)
class SensorGainChoice:
    """The tension-sensor gain [V/N] that puts the tension-loop crossover at ``w_c_rad_s``.

    ``margins`` are those of the tension loop (velocity loop closed unless stated) with that
    gain; ``design`` is the input design with ``tension_sensor_gain`` replaced.
    """

    gain_v_per_n: float
    w_c_rad_s: float
    pm_deg: float
    margins: LoopMargins
    design: ControllerDesign


@dataclass(frozen=True)
class ClosedLoopStability:
    """Closed-loop poles from state space; ``stable`` when all lie in the open left half plane
    (continuous) or inside the unit circle (discrete). ``worst`` is the largest real part [1/s]
    or modulus [-]."""

    poles: np.ndarray
    stable: bool
    worst: float
    discrete: bool


# --------------------------------------------------------------------------- plant response

def default_grid(design: ControllerDesign | None = None, discrete: bool = False, n: int = 4000) -> np.ndarray:
    """Log grid [rad/s] from 0.5 rad/s to 1e4 rad/s, or to Nyquist (included) for a discrete design."""
    top = math.pi * design.sample_rate_hz if (discrete and design is not None) else 1e4
    return np.logspace(math.log10(0.5), math.log10(top), n)


def plant_response(plant, w_rad_s: np.ndarray | None = None):
    """``(w [rad/s], G (nf, 2, 2), sampled)`` of a plant.

    ``plant`` is a `LinearModel` (evaluated on ``w_rad_s`` with its delay, the radius and angle
    states frozen as in `frozen_state_space`), an object with ``freqs_hz`` and ``response`` (a measured frequency response:
    its own grid, ``sampled`` True), or a tuple ``(w_rad_s, G)`` (``sampled`` False).
    """
    if isinstance(plant, tuple) and len(plant) == 2:
        w, G, sampled = np.asarray(plant[0], float), np.asarray(plant[1], complex), False
    elif hasattr(plant, "response") and hasattr(plant, "freqs_hz"):
        w, G, sampled = 2 * math.pi * np.asarray(plant.freqs_hz, float), np.asarray(plant.response, complex), True
    elif _is_model(plant):
        if w_rad_s is None:
            raise ParameterError("plant_response: a model plant needs a frequency grid w_rad_s")
        w = np.asarray(w_rad_s, float)
        A, B, C, D = frozen_state_space(plant)
        s = 1j * w
        M = s[:, None, None] * np.eye(A.shape[0])[None] - A[None]
        X = np.linalg.solve(M, np.broadcast_to(B, (w.size,) + B.shape))
        G = (C[None] @ X + D[None]) * np.exp(-s * float(plant.delay))[:, None, None]
        sampled = False
    else:
        raise ParameterError(f"plant: {type(plant).__name__} is not a LinearModel, a frequency response "
                             "(freqs_hz, response) or a tuple (w_rad_s, G)")
    if G.ndim != 3 or G.shape[1:] != (2, 2) or G.shape[0] != w.shape[0] or w.ndim != 1:
        raise ParameterError(f"plant: expected G of shape (nf, 2, 2) (outputs [V, T], inputs [u1, u2]) on nf "
                             f"frequencies; got G {G.shape} on {w.shape}")
    if w.size < 3 or not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(np.diff(w) <= 0):
        raise ParameterError("plant: the frequency grid must hold at least 3 positive, strictly increasing values")
    if not np.all(np.isfinite(G)):
        bad = w[~np.all(np.isfinite(G), axis=(1, 2))][0]
        raise ParameterError(f"plant: the response is not finite at {bad:g} rad/s")
    return w, G, sampled


def _is_model(plant) -> bool:
    return all(hasattr(plant, k) for k in ("A", "B", "C", "D", "delay", "state_names"))


def frozen_state_space(model):
    """(A, B, C, D) of a `LinearModel` with the radius and angle states frozen (`FROZEN_STATES`)."""
    keep = [i for i, n in enumerate(model.state_names) if n not in FROZEN_STATES]
    return model.A[np.ix_(keep, keep)], model.B[keep], model.C[:, keep], model.D


def zoh_plant(model, T: float, extra_delay_s: float = 0.0):
    """Exact zero-order-hold discretisation at period ``T`` [s] of a `LinearModel` and its input
    delay (plus ``extra_delay_s``): discrete ``(A, B, C, D)`` with the delayed inputs as states
    (`zoh_sample`, `delay_line_state_space`). The radius and angle states are frozen
    (`frozen_state_space`).
    """
    A, B, C, D = frozen_state_space(model)
    Phi, G0, G1, d, d_direct = zoh_sample(A, B, T, float(model.delay) + float(extra_delay_s))
    return delay_line_state_space(Phi, G0, G1, C, D, d, d_direct)


def zoh_frequency_response(model, T: float, w_rad_s, extra_delay_s: float = 0.0) -> np.ndarray:
    """``G_d(e^{jwT})`` (nf, 2, 2) of `zoh_plant`: the plant as a sampled-data controller sees it."""
    A, B, C, D = frozen_state_space(model)
    Phi, G0, G1, d, d_direct = zoh_sample(A, B, T, float(model.delay) + float(extra_delay_s))
    return sampled_frequency_response(Phi, G0, G1, C, D, d, d_direct, T, w_rad_s)


# --------------------------------------------------------------------------- loops

def broken_loops(d11, d12, d21, d22, k_v, k_t):
    """``(L_t, L_v)``: each loop broken at its compensator's output with the other closed (eq. (21)),

    ``L_t = K_t (d22 - d21 K_v d12 / (1 + K_v d11))``, ``L_v = K_v (d11 - d12 K_t d21 / (1 + K_t d22))``,

    ``d_ij`` the entries of the decoupled plant D = G De, ``k_v``, ``k_t`` the loop gains ``K_v``,
    ``K_t`` (schedule factors and sensor gain included). Any operands with ``+ - * /`` serve: numpy
    arrays over frequency, or the (re, im) pairs of CasADi expressions of `tapeid.tune._loopresp`.
    """
    return (k_t * (d22 - d21 * k_v * d12 / (1 + k_v * d11)),
            k_v * (d11 - d12 * k_t * d21 / (1 + k_t * d22)))  # eq. (21), (1,1) entry


def _check_gains(gains) -> tuple[float, float]:
    try:
        kv, kt = (float(g) for g in gains)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"gains: {gains!r}; expected (velocity_factor, tension_factor)") from exc
    if not (math.isfinite(kv) and math.isfinite(kt) and kv > 0 and kt > 0):
        raise ParameterError(f"gains: {gains!r}; expected two positive finite schedule factors")
    return kv, kt


def loop_responses(plant, De: np.ndarray, design: ControllerDesign, *, discrete: bool = False,
                   w_rad_s: np.ndarray | None = None, gains=(1.0, 1.0), hold: bool | None = None,
                   extra_delay_s: float = 0.0) -> LoopSet:
    """The broken loops of the sequential loop closing for ``design`` on ``plant``.

    Parameters
    ----------
    plant
        See `plant_response`.
    De : ndarray (2, 2)
        Decoupling matrix of eq. (19) at the plant's radii (`tapeid.model.decoupling_matrix`).
    discrete : bool
        Use the prewarped biquads at the design's sample rate (and the hold) instead of C(s).
    w_rad_s : ndarray, optional
        Grid for a model plant [rad/s] (default `default_grid`); a discrete analysis keeps only
        frequencies below Nyquist.
    gains : (float, float)
        Gain-schedule factors (velocity, tension), e.g. ``(2, 1)`` for start-up (Fig. 7).
    hold : bool, optional
        Discrete design only: ``False`` uses the plant response as it is (already sampled);
        ``True`` or default: a model is discretised exactly (`zoh_plant`), a ``(w, G)`` tuple is
        multiplied by the hold; a measured response is used as it is unless ``hold=True``.
    extra_delay_s : float
        A further pure delay [s] in both inputs (e.g. a computation delay).
    """
    kv, kt = _check_gains(gains)
    De = np.asarray(De, dtype=float)
    if De.shape != (2, 2) or not np.all(np.isfinite(De)):
        raise ParameterError(f"De: expected a finite 2x2 matrix (eq. (19)); got shape {De.shape}")
    if not (isinstance(extra_delay_s, (int, float)) and math.isfinite(extra_delay_s) and extra_delay_s >= 0):
        raise ParameterError(f"extra_delay_s: {extra_delay_s!r}; expected a delay >= 0 s")
    w, G, sampled = plant_response(plant, default_grid(design, discrete) if w_rad_s is None else w_rad_s)
    if discrete:
        keep = w <= math.pi / design.sample_time * (1 + 1e-12)
        if keep.sum() < 3:
            raise ParameterError(f"the frequency grid has fewer than 3 points below Nyquist "
                                 f"({math.pi / design.sample_time:g} rad/s)")
        w, G = w[keep], G[keep]
    exact = discrete and _is_model(plant) and hold is not False
    if exact:  # the sampled plant, hold, delay and aliasing included exactly
        G = zoh_frequency_response(plant, design.sample_time, w, extra_delay_s)
    D = G @ De
    if discrete and not exact and (hold if hold is not None else not sampled):
        D = D * hold_factor(w, design.sample_time)[:, None, None]
    if extra_delay_s and not exact:
        D = D * np.exp(-1j * w * extra_delay_s)[:, None, None]
    if discrete:
        dd = discretize(design)
        cv, ct = dd.velocity.frequency_response(w), dd.tension.frequency_response(w)
    else:
        cv, ct = design.velocity_loop.frequency_response(w), design.tension_loop.frequency_response(w)
    Kv = kv * cv
    Kt = kt * design.tension_sensor_gain * ct
    d11, d12, d21, d22 = D[:, 0, 0], D[:, 0, 1], D[:, 1, 0], D[:, 1, 1]
    L_t_alone = Kt * d22
    L_v_alone = Kv * d11
    L_t, L_v = broken_loops(d11, d12, d21, d22, Kv, Kt)
    mk = lambda name, cond, L: LoopResponse(name, cond, w, L, discrete)  # noqa: E731
    tension, velocity = LOOPS
    return LoopSet(w, D, np.stack([Kv, Kt], axis=1), mk(tension, "alone", L_t_alone),
                   mk(tension, "other_closed", L_t), mk(velocity, "alone", L_v_alone),
                   mk(velocity, "other_closed", L_v), discrete)


# --------------------------------------------------------------------------- margins

def margins_from_response(w_rad_s, L, loop: str = "", condition: str = "") -> LoopMargins:
    """Crossovers, PM, GM, peak sensitivity and disk margin of ``L`` on the grid ``w_rad_s``,
    interpolated between grid points (see the module docstring)."""
    w = np.asarray(w_rad_s, float)
    L = np.asarray(L, complex)
    if w.ndim != 1 or L.shape != w.shape or w.size < 3:
        raise ParameterError(f"margins: expected L on a grid of at least 3 frequencies; got {L.shape} on {w.shape}")
    if not np.all(np.isfinite(L)) or np.any(L == 0):
        raise ParameterError(f"margins: loop '{loop}' is zero or not finite on the grid")
    lw = np.log(w)
    lm = np.log(np.abs(L))
    ph = np.degrees(np.unwrap(np.angle(L)))

    # gain crossovers: log|L| through 0
    up = lm >= 0.0
    idx = np.nonzero(up[:-1] != up[1:])[0]
    wc, pms = [], []
    for i in idx:
        t = -lm[i] / (lm[i + 1] - lm[i])
        wc.append(float(np.exp(lw[i] + t * (lw[i + 1] - lw[i]))))
        p = ph[i] + t * (ph[i + 1] - ph[i])
        pms.append(float(np.remainder(p, 360.0) - 180.0))
    if pms:
        k = int(np.argmin(np.abs(pms)))
        pm, w_pm = pms[k], wc[k]
    else:
        pm, w_pm = math.inf, 0.0

    # phase crossovers: unwrapped phase through -180 + 360 n
    q = (ph + 180.0) / 360.0
    fl = np.floor(q)
    gms, w180 = [], []
    for i in np.nonzero(fl[:-1] != fl[1:])[0]:
        n = max(fl[i], fl[i + 1])
        t = (n - q[i]) / (q[i + 1] - q[i])
        w180.append(float(np.exp(lw[i] + t * (lw[i + 1] - lw[i]))))
        gms.append(float(-20.0 / math.log(10) * (lm[i] + t * (lm[i + 1] - lm[i]))))
    end = round(q[-1])
    if abs(q[-1] - end) < 1e-6 and fl[-2] == fl[-1] and (q[-2] - end) * (q[-1] - end) >= 0:
        # L real and negative at the last grid point (a discrete loop at Nyquist) without a
        # crossing detected in the last segment: the phase crossover is the end point
        w180.append(float(w[-1]))
        gms.append(float(-20.0 / math.log(10) * lm[-1]))
    if gms:
        k = int(np.argmin(np.abs(gms)))
        gm, w_gm = gms[k], w180[k]
    else:
        gm, w_gm = math.inf, 0.0

    # peak sensitivity: least |1 + L| on each complex-linear segment
    a, b = 1.0 + L[:-1], np.diff(L)
    t = np.clip(-np.real(a * np.conj(b)) / np.maximum(np.abs(b) ** 2, 1e-300), 0.0, 1.0)
    dist = np.abs(a + t * b)
    k = int(np.argmin(dist))
    ms_db = float(-20 * np.log10(dist[k]))
    ms_w = float(np.exp(lw[k] + t[k] * (lw[k + 1] - lw[k])))

    # balanced disk margin (skew 0): alpha = 1 / max |S - 1/2| = min 2|1+L|/|1-L|
    alpha = float(np.min(2 * np.abs(1 + L) / np.abs(1 - L)))
    if alpha < 2:
        g_max = (1 + alpha / 2) / (1 - alpha / 2)
        dgm = float(20 * np.log10(g_max))
        dpm = float(np.degrees(np.arccos(min(1.0, 2.0 / (g_max + 1 / g_max)))))
    else:
        dgm, dpm = math.inf, 90.0
    return LoopMargins(loop, condition, wc[0] if wc else 0.0, tuple(wc), tuple(pms), pm, w_pm, gm, w_gm,
                       ms_db, ms_w, alpha, dgm, dpm, tuple(w180), tuple(gms))


def loop_margins(plant, De, design: ControllerDesign, **kwargs) -> tuple[LoopMargins, ...]:
    """`LoopSet.margins` of `loop_responses` (same arguments)."""
    return loop_responses(plant, De, design, **kwargs).margins()


# --------------------------------------------------------------------------- sensor gain

def tension_sensor_gain_for_crossover(plant, De, design: ControllerDesign,
                                      w_c_rad_s: float = PAPER_TENSION_CROSSOVER_RAD_S, *,
                                      velocity_closed: bool = True, **kwargs) -> SensorGainChoice:
    """The tension-sensor gain g_s [V/N] for which the tension loop crosses over at ``w_c_rad_s``.

    The tension loop is linear in g_s (with or without the velocity loop closed, whose part of
    the loop does not involve g_s), so ``g_s = g_s0 / |L_t(j w_c)|`` with ``L_t`` at the
    design's gain g_s0. ``kwargs`` go to `loop_responses` (``discrete``, ``gains``, ...); the
    grid is refined to hold ``w_c_rad_s`` for a model plant.
    """
    if not (isinstance(w_c_rad_s, (int, float)) and math.isfinite(w_c_rad_s) and w_c_rad_s > 0):
        raise ParameterError(f"w_c_rad_s: {w_c_rad_s!r}; expected a positive crossover frequency [rad/s]")
    if _is_model(plant):
        grid = kwargs.pop("w_rad_s", None)
        grid = default_grid(design, kwargs.get("discrete", False)) if grid is None else np.asarray(grid, float)
        kwargs["w_rad_s"] = np.unique(np.append(grid, w_c_rad_s))
    loops = loop_responses(plant, De, design, **kwargs)
    r = loops.tension if velocity_closed else loops.tension_alone
    if not r.w_rad_s[0] <= w_c_rad_s <= r.w_rad_s[-1]:
        raise ParameterError(f"w_c_rad_s = {w_c_rad_s:g} rad/s lies outside the plant's frequency grid "
                             f"[{r.w_rad_s[0]:g}, {r.w_rad_s[-1]:g}] rad/s")
    mag = float(np.exp(np.interp(math.log(w_c_rad_s), np.log(r.w_rad_s), np.log(np.abs(r.L)))))
    gain = design.tension_sensor_gain / mag
    new = replace(design, tension_sensor_gain=gain)
    loops = loop_responses(plant, De, new, **kwargs)
    m = (loops.tension if velocity_closed else loops.tension_alone).margins()
    k = int(np.argmin(np.abs(np.log(np.asarray(m.crossovers_rad_s) / w_c_rad_s))))
    return SensorGainChoice(gain, w_c_rad_s, m.phase_margins_deg[k], m, new)


# --------------------------------------------------------------------------- closed-loop poles

def closed_loop_stability(model, De, design: ControllerDesign, *, discrete: bool = False, gains=(1.0, 1.0),
                          pade_order: int = 6, extra_delay_s: float = 0.0) -> ClosedLoopStability:
    """Poles of the plant ``model`` (a `LinearModel`) with both loops of ``design`` closed.

    The radius and angle states are frozen (`FROZEN_STATES`). Continuous: the model's input
    delay plus ``extra_delay_s`` enters as a Pade approximant of ``pade_order`` in each input.
    ``discrete``: the plant and its delay are discretised exactly (`zoh_plant`) at the design's
    sample period and closed with the biquad cascades (`DiscreteLoop.state_space`).
    """
    import control  # python-control loads on first use (0.5 s)

    kv, kt = _check_gains(gains)
    De = np.asarray(De, float)
    if discrete:
        Ad, Bd, Cd, Dd = zoh_plant(model, design.sample_time, extra_delay_s)
        return sampled_closed_loop((Ad, Bd @ De, Cd, Dd @ De), design, gains)
    else:
        A, B, C, D = frozen_state_space(model)
        P = control.ss(A, B @ De, C, D @ De)
        tau = float(model.delay) + float(extra_delay_s)
        if tau > 0:
            num, den = control.pade(tau, pade_order)
            pd = control.ss(control.tf(num, den))
            P = P * control.append(pd, pd)
        Cv = control.ss(control.tf(design.velocity_loop.numerator(), design.velocity_loop.denominator()))
        Ct = control.ss(control.tf(design.tension_loop.numerator(), design.tension_loop.denominator()))
    K = control.append(kv * Cv, kt * design.tension_sensor_gain * Ct)
    cl = control.feedback(P * K, np.eye(2))
    poles = np.linalg.eigvals(cl.A)
    worst = float(np.max(poles.real))
    return ClosedLoopStability(poles, worst < 0.0, worst, False)


def sampled_closed_loop(plant_ss, design: ControllerDesign, gains=(1.0, 1.0), discretized=None) -> ClosedLoopStability:
    """Poles of a sampled plant with both loops of ``design`` closed (its biquad cascades).

    ``plant_ss`` is the discrete ``(A, B, C, D)`` at the design's sample period from [v_i, t_i]
    (De included) to [V, T]; ``gains`` the schedule factors; ``discretized`` the design's
    `discretize` result when at hand. The errors are ``e = -G y`` (zero references), ``G =
    diag(k_v, k_t g_s)``, and the compensators' output ``u = Cc xc + Dc e``.
    """
    from scipy.linalg import block_diag  # scipy.linalg loads on first use

    kv, kt = _check_gains(gains)
    Ap, Bp, Cp, Dp = (np.asarray(x, float) for x in plant_ss)
    dd = discretized if discretized is not None else discretize(design)
    Av, Bv, Cv, Dv = dd.velocity.state_space()
    At, Bt, Ct, Dt = dd.tension.state_space()
    Ac, Bc, Cc, Dc = block_diag(Av, At), block_diag(Bv, Bt), block_diag(Cv, Ct), block_diag(Dv, Dt)
    G = np.diag([kv, kt * design.tension_sensor_gain])
    # u = (I + Dc G Dp)^-1 (Cc xc - Dc G Cp xp): the algebraic loop of the direct feedthroughs
    M = np.linalg.inv(np.eye(2) + Dc @ G @ Dp)
    Ux, Uc = -M @ Dc @ G @ Cp, M @ Cc
    Yx, Yc = Cp + Dp @ Ux, Dp @ Uc
    A = np.vstack([np.hstack([Ap + Bp @ Ux, Bp @ Uc]), np.hstack([-Bc @ G @ Yx, Ac - Bc @ G @ Yc])])
    poles = np.linalg.eigvals(A)
    worst = float(np.max(np.abs(poles)))
    return ClosedLoopStability(poles, worst < 1.0, worst, True)
