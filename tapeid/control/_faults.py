"""Fault detection and recovery of section V: the run-time checks, the reduced-order observer of
eqs. (23)-(27) and the logic of the initialisation tests.

Run-time tests (section V-B), evaluated in the controller step (`tapeid.control._runtime`):

- the tape slack (measured tension below ``slack_tension_n``) for more than ``slack_time_s``
  (20 ms), or the tension above ``over_tension_n`` (0.6 N): both reels are stopped independently
  by two proportional controllers ``u_i = -k_i omega_i`` with ``k_i = J_i(r_i)/(Kt tau_stop)``,
  fast enough to stop in under 60 ms;
- the reduced-order observer (eqs. (23)-(27)) predicts ``[omega1, omega2]`` from the commands and
  the measured tension; an estimate more than 10 % off the encoder velocity (``observer_ratio``,
  with a floor ``observer_floor_rad_s`` near rest, which the paper does not need to state) for
  ``observer_samples`` consecutive samples starts the two-step stop: ``v_i[k+1] = 0.95 v_i[k]``
  with the tension loop on; if the tape then slacks or the tension leaves the safe band,
  ``t_i = 0`` as well.

The observer is discretised with a zero-order hold at the controller's period (T = 2 ms) with
both poles at 0.9: A_c is diagonal (eq. (26)), so the hold of reel i is
``Phi_i = exp(-beta T/J_i)``, ``Gamma_i = (1 - Phi_i)/beta [Kt, +-r_i]`` and the gain
``L_i = Phi_i - 0.9``; `observer_matrices` computes the same with scipy's ``cont2discrete`` (the
reference the controller's closed form is tested against), and the step re-evaluates it at the
controller's radii every sample (J and r change along the reel).

The diagnosis names the fault from the check that fired and what the signals show at that moment
(`FAULT_NAMES`): any trip in a start or stop transition is ``guide_stiction`` (the paper: "if
there is excess tape stiction to the guides, the higher tension transients during start-up would
trigger these checks"; a good transport trips nothing there). In steady running, a trip while the
observer is off on a reel whose encoder count has not moved for ``frozen_samples`` samples (while
the observer says it turns) is ``encoder_disconnect``, with the observer off otherwise
``amplifier_failure``; a slack trip with the observer in agreement is ``tape_break``; an
over-tension trip with the observer in agreement is left undiagnosed (a growing instability)
until the proportional stop shows a reel that does not stop (``stop_timeout``:
``amplifier_failure``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tapeid.errors import ParameterError
from tapeid.model import PlantParameters

#: Which check fired, by the code the controller step logs (0: none).
TEST_NAMES = ("", "slack", "over_tension", "observer", "stop_timeout")
#: Diagnosed fault, by code (0: none or undiagnosed).
FAULT_NAMES = ("", "encoder_disconnect", "tape_break", "unthreaded", "guide_stiction", "sensor_offset",
               "amplifier_failure")
#: What the controller does, by the mode code it logs.
ACTIONS = ("run", "two-step stop: v_i decays by 0.95 per sample, tension loop on",
           "two-step stop: v_i and t_i zero", "both reels stopped by proportional controllers")
MODE_RUN, MODE_DECAY, MODE_ZERO, MODE_PSTOP = 0, 1, 2, 3
#: Observer pole of section V-B.
OBSERVER_POLE = 0.9


@dataclass(frozen=True)
class MonitorSettings:
    """Settings of the run-time tests (section V-B).

    Attributes
    ----------
    enabled : bool
        Off: the controller step behaves exactly as without the monitor.
    slack_tension_n : float
        Measured tension [N] at or below which the tape counts as slack.
    slack_time_s : float
        Slack longer than this [s] trips (the paper: 20 ms).
    over_tension_n : float
        Peak tension [N] (the paper: 0.6 N).
    observer_ratio : float
        Relative velocity error that trips the observer test (the paper: 10 %).
    observer_floor_rad_s : float
        Speed [rad/s] below which the 10 % is taken of this floor instead (not in the paper).
    observer_samples : int
        Consecutive samples over the bound before the observer test trips (not in the paper).
    frozen_samples : int
        Samples without an encoder count change that make an observer trip an encoder fault.
    stop_time_constant_s : float
        Time constant [s] of the proportional stop of each reel (five of them < 60 ms).
    stop_deadline_s : float
        A reel still turning faster than ``stop_fraction`` of its speed at the trip this long
        [s] after the proportional stop began has no torque: ``stop_timeout``, named
        ``amplifier_failure`` (the paper: stopped "in under 60 ms").
    stop_fraction : float
    decay : float
        Factor on v_i per sample in the two-step stop (the paper: 0.95).
    observer_pole : float
        Pole of the discrete observer (the paper: 0.9).
    """

    enabled: bool = True
    slack_tension_n: float = 0.02
    slack_time_s: float = 0.020
    over_tension_n: float = 0.6
    observer_ratio: float = 0.10
    observer_floor_rad_s: float = 250.0
    observer_samples: int = 3
    frozen_samples: int = 2
    stop_time_constant_s: float = 0.010
    stop_deadline_s: float = 0.060
    stop_fraction: float = 0.2
    decay: float = 0.95
    observer_pole: float = OBSERVER_POLE

    def __post_init__(self) -> None:
        checks = {
            "slack_tension_n": (0.0, 0.28), "slack_time_s": (0.0, 1.0), "over_tension_n": (0.28, 10.0),
            "observer_ratio": (0.001, 10.0), "observer_floor_rad_s": (0.0, 1e4), "observer_samples": (1, 1000),
            "frozen_samples": (1, 1000), "stop_time_constant_s": (1e-3, 1.0), "decay": (0.0, 0.9999),
            "stop_deadline_s": (0.004, 10.0), "stop_fraction": (0.0, 1.0),
            "observer_pole": (0.0, 0.9999),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ParameterError(f"monitor setting {name} = {v!r}; expected a number in [{lo:g}, {hi:g}]")

    def vector(self) -> list[float]:
        """The numbers the controller step reads (`tapeid.control._runtime`), in its order."""
        return [1.0 if self.enabled else 0.0, self.slack_tension_n, self.slack_time_s, self.over_tension_n,
                self.observer_ratio, self.observer_floor_rad_s, float(self.observer_samples),
                float(self.frozen_samples), self.stop_time_constant_s, self.decay, self.observer_pole,
                self.stop_deadline_s, self.stop_fraction]


#: The monitor switched off (the controller of section III alone).
MONITOR_OFF = MonitorSettings(enabled=False)
MONITOR_VECTOR_SIZE = len(MONITOR_OFF.vector())


@dataclass(frozen=True)
class ObserverMatrices:
    """The discrete reduced-order observer at one pair of radii.

    ``x_hat[k+1] = Phi x_hat[k] + Gamma [u1, u2, T][k] + L (omega[k] - x_hat[k])`` (eq. (23) held).

    Attributes
    ----------
    Phi : ndarray (2, 2)
    Gamma : ndarray (2, 3)
        Columns u1 [V], u2 [V], T [N].
    L : ndarray (2, 2)
    poles : ndarray (2,)
        Eigenvalues of ``Phi - L``.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    L: np.ndarray
    poles: np.ndarray


def observer_matrices(plant: PlantParameters, r1: float, r2: float, T: float = 0.002,
                      pole: float = OBSERVER_POLE) -> ObserverMatrices:
    """Eqs. (24)-(27) at radii ``r1``, ``r2`` [m], held with scipy's ``cont2discrete`` at ``T`` [s].

    The gain places both poles of the estimation error at ``pole`` (section V-B: 0.9).
    """
    plant.check_radius("r1", r1, "observer")
    plant.check_radius("r2", r2, "observer")
    if not (isinstance(T, (int, float)) and 0 < T < 1):
        raise ParameterError(f"observer sample time T = {T!r} s; expected a period in (0, 1) s")
    if not (isinstance(pole, (int, float)) and 0 <= pole < 1):
        raise ParameterError(f"observer pole = {pole!r}; expected a stable real pole in [0, 1)")
    J1, J2 = (plant.J_m + plant.K_J * (r**4 - plant.r_inner**4) for r in (r1, r2))  # eq. (3)
    Ac = np.diag([-plant.beta / J1, -plant.beta / J2])  # eq. (26)
    Bc = np.array([[plant.Kt / J1, 0.0, r1 / J1], [0.0, plant.Kt / J2, -r2 / J2]])  # eq. (27)
    from scipy.signal import cont2discrete  # on first use: scipy.signal costs about a second to import

    Phi, Gamma, *_ = cont2discrete((Ac, Bc, np.eye(2), np.zeros((2, 3))), T, method="zoh")
    L = Phi - pole * np.eye(2)  # diagonal: both error poles at `pole`
    out = (Phi, Gamma, L, np.linalg.eigvals(Phi - L))
    for m in out:
        m.setflags(write=False)
    return ObserverMatrices(*out)


def fault_name(code: float) -> str:
    """The fault name of a logged code."""
    return FAULT_NAMES[int(round(code))]


def check_name(code: float) -> str:
    """The check name of a logged code."""
    return TEST_NAMES[int(round(code))]


# --------------------------------------------------------------------------- initialisation tests

#: The initialisation tests of section V-A, in the order they run.
INIT_TESTS = ("zero_current", "tension_ramp", "quarter_spool")


@dataclass(frozen=True)
class InitTestSettings:
    """Numbers of the initialisation tests (section V-A; the paper gives none of them).

    Attributes
    ----------
    settle_s : float
        Zero motor currents for this long [s]; the tension is read over its last ``read_s``.
    read_s : float
    zero_tension_n : float
        Largest |tension| [N] accepted after settling with zero currents.
    ramp_s : float
        Length [s] of the opposite-polarity current ramps.
    ramp_tension_n : float
        Static tension [N] the ramps reach on a good transport (below the 0.6 N limit).
    ramp_slope_tolerance : float
        Accepted relative error of the fitted dT/ds against ``ramp_tension_n``.
    ramp_min_r2 : float
        Least coefficient of determination of the straight-line fit (the rise must be linear).
    spool_speed_m_s : float
        Tape speed [m/s] of the open-loop quarter-revolution spool.
    spool_s : float
        Length [s] of the spool (enough for a quarter revolution of the smaller reel).
    spool_tension_band : (float, float)
        Accepted measured tension [N] during the spool, without exceeding the specification.
    spool_min_deg : float
        Least turn [deg] of the faster reel during the spool (a good transport: about 90 deg).
    """

    settle_s: float = 0.3
    read_s: float = 0.1
    zero_tension_n: float = 0.03
    ramp_s: float = 0.5
    ramp_tension_n: float = 0.2
    ramp_slope_tolerance: float = 0.3
    ramp_min_r2: float = 0.95
    spool_speed_m_s: float = 0.06
    spool_s: float = 0.45
    spool_tension_band: tuple[float, float] = (0.1, 0.35)
    spool_min_deg: float = 45.0


@dataclass(frozen=True)
class InitTestResult:
    """One initialisation test: its name, whether it passed, what it measured."""

    name: str
    passed: bool
    value: float
    detail: str


@dataclass(frozen=True)
class InitReport:
    """The initialisation tests of one transport.

    Attributes
    ----------
    tests : tuple of InitTestResult
        The tests run, in order, up to the first that failed.
    fault : str
        The fault named (`FAULT_NAMES`), or "" when every test passed.
    radii : (float, float) or None
        Radii estimated during the quarter-revolution spool [m] (eqs. (32)-(34)).
    """

    tests: tuple[InitTestResult, ...]
    fault: str
    radii: tuple[float, float] | None

    @property
    def passed(self) -> bool:
        return not self.fault

    def describe(self) -> str:
        lines = [f"  {t.name}: {'pass' if t.passed else 'FAIL'} ({t.detail})" for t in self.tests]
        head = "initialisation tests: " + ("passed" if self.passed else f"FAILED, fault: {self.fault}")
        return "\n".join([head] + lines)


def evaluate_init_tests(t, T_meas, theta1, theta2, settings: InitTestSettings, area: float) -> InitReport:
    """Judge the record of the three initialisation tests (section V-A).

    Parameters
    ----------
    t : array (N,)
        Sample times [s], from 0; the phases are ``settings.settle_s``, ``ramp_s``, ``spool_s``.
    T_meas : array (N,)
        Measured tension [N].
    theta1, theta2 : array (N,)
        Reel angles from the encoders [rad].
    area : float
        r1^2 + r2^2 [m^2] (eq. (32)) for the radius estimate (eq. (34)).

    The faults named: a tension left with zero currents is a ``sensor_offset`` (the reels are
    free, so a real tension would have relaxed); a ramp that does not raise the tension linearly
    is ``unthreaded`` (tape broken or not threaded) when the reels turned apart, and
    ``amplifier_failure`` when they turned together (one motor dragging the other through the
    tape); a reel whose encoder did not count during the spool is ``encoder_disconnect``; a
    spool that turns the reels less than ``spool_min_deg`` or with the tension outside its band
    is ``guide_stiction`` (the tape drags on a guide and holds the reels).
    """
    t, T_meas, th1, th2 = (np.asarray(a, dtype=float) for a in (t, T_meas, theta1, theta2))
    s = settings
    out = []
    t1, t2, t3 = s.settle_s, s.settle_s + s.ramp_s, s.settle_s + s.ramp_s + s.spool_s
    # 1. zero currents, settle, read the tension
    sel = (t >= t1 - s.read_s) & (t < t1)
    T0 = float(np.mean(T_meas[sel]))
    ok = abs(T0) <= s.zero_tension_n
    out.append(InitTestResult("zero_current", ok, T0, f"tension {T0:.4f} N with zero currents, limit "
                                                      f"{s.zero_tension_n:g} N"))
    if not ok:
        return InitReport(tuple(out), "sensor_offset", None)
    # 2. opposite-polarity ramps: the tension must rise linearly to ramp_tension_n
    sel = (t >= t1 + 0.3 * s.ramp_s) & (t < t2)
    x = (t[sel] - t1) / s.ramp_s
    y = T_meas[sel]
    A = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    fit = A @ coef
    r2 = 1.0 - float(np.sum((y - fit) ** 2)) / max(float(np.sum((y - y.mean()) ** 2)), 1e-30)
    slope = float(coef[0])
    ok = abs(slope / s.ramp_tension_n - 1.0) <= s.ramp_slope_tolerance and r2 >= s.ramp_min_r2
    out.append(InitTestResult("tension_ramp", ok, slope, f"dT/ds = {slope:.4f} N (expected {s.ramp_tension_n:g} N "
                                                          f"+- {100 * s.ramp_slope_tolerance:.0f} %), R^2 = {r2:.3f}"))
    if not ok:
        ramp = (t >= t1) & (t < t2)
        d1, d2 = float(np.ptp(th1[ramp])), float(np.ptp(th2[ramp]))
        moved1, moved2 = th1[ramp][-1] - th1[ramp][0], th2[ramp][-1] - th2[ramp][0]
        together = moved1 * moved2 > 0 and min(d1, d2) > 0.05
        return InitReport(tuple(out), "amplifier_failure" if together else "unthreaded", None)
    # 3. quarter-revolution open-loop spool: radii from the angle ratio, tension in its band
    sel = (t >= t2 + 0.5 * s.spool_s) & (t < t3)
    dth1, dth2 = float(th1[sel][-1] - th1[sel][0]), float(th2[sel][-1] - th2[sel][0])
    spool = (t >= t2) & (t < t3)
    turned = max(abs(float(th1[spool][-1] - th1[spool][0])), abs(float(th2[spool][-1] - th2[spool][0])))
    if abs(dth1) < 1e-9 or abs(dth2) < 1e-9:
        out.append(InitTestResult("quarter_spool", False, turned, f"an encoder did not count: d theta = "
                                                                   f"({dth1:.3f}, {dth2:.3f}) rad"))
        return InitReport(tuple(out), "encoder_disconnect", None)
    r1 = math.sqrt(area / ((dth1 / dth2) ** 2 + 1.0))  # eq. (34) with omega1/omega2 = d theta1/d theta2
    r2 = math.sqrt(max(area - r1**2, 0.0))  # eq. (32)
    Tmax, Tmin = float(np.max(T_meas[sel])), float(np.min(T_meas[sel]))
    lo, hi = s.spool_tension_band
    ok = lo <= Tmin and Tmax <= hi and math.degrees(turned) >= s.spool_min_deg
    out.append(InitTestResult("quarter_spool", ok, Tmax, f"{math.degrees(turned):.0f} deg turned, tension "
                                                         f"[{Tmin:.3f}, {Tmax:.3f}] N (band [{lo:g}, {hi:g}] N; at least "
                                                         f"{s.spool_min_deg:g} deg), "
                                                         f"radii {r1 * 1e3:.2f} mm, {r2 * 1e3:.2f} mm"))
    return InitReport(tuple(out), "" if ok else "guide_stiction", (r1, r2))


__all__ = [
    "ACTIONS",
    "InitReport",
    "InitTestSettings",
    "MonitorSettings",
    "check_name",
    "evaluate_init_tests",
    "fault_name",
    "observer_matrices",
]
