"""The paper's digital controller (section III) as one symbolic CasADi step at the design's rate.

`ControllerRuntime(design)` builds

    step(xc, meas, ref, d, q) -> (xc_next, u, signals)

with

- ``xc``: controller state, `ControllerRuntime.state_names` (the two biquad cascades, the encoder
  counts of the previous sample, the radius estimates, the schedule's timer and gain factors);
- ``meas = [count1, count2, T_meas, r1, r2]``: encoder counts (4096 per revolution, section
  II-A), the measured tension [N] and the plant's radii [m] (read only when the design's radius
  source is ``"measured"``);
- ``ref = [v_ref, T_ref]`` [m/s, N]; ``d = [d1, d2]`` [V], injected at the plant input;
- ``q``: the design's numbers (`ControllerRuntime.parameters`), so one compiled graph runs any
  design file of the same structure;
- ``u = [u1, u2]`` [V]: the commands applied, ``De [v_i, t_i] + v_bias + d`` (eqs. (19), (30));
- ``signals = [omega1, omega2, V, r1_hat, r2_hat, g_v, g_t]``: encoder velocities [rad/s], the
  controller's speed estimate [m/s] (eq. (10)), its radii [m] and the schedule's gain factors.

Velocity is the encoder count differenced over one sample. The radii are the measured ones or
those of eq. (34), updated only when the tension is positive and both reels turn (Appendix C) and
smoothed by ``radius.filter_time_s``. The gain schedule multiplies each loop's error by a factor
(stopped / start-up / steady, section III-B); the factor follows its target through a first-order
ramp of ``gain_ramp_s``, so that a switch never steps the command (bumpless).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.control.design import ControllerDesign
from tapeid.control.discretize import DiscreteDesign, discretize
from tapeid.errors import ParameterError
from tapeid.model.parameters import PlantParameters
from tapeid.model.physics import TransportModel

#: Encoder resolution: 1024 lines in 4x quadrature (section II-A).
ENCODER_COUNTS = 4096
MEASUREMENT_NAMES = ("count1", "count2", "T_meas", "r1", "r2")
SIGNAL_NAMES = ("omega1", "omega2", "V", "r1_hat", "r2_hat", "g_v", "g_t")


def raised_cosine(t, speed: float, rise_time: float, t_start: float = 0.0) -> np.ndarray:
    """Velocity reference of section III-B: 0 -> ``speed`` [m/s] along a raised cosine of ``rise_time`` [s]."""
    t = np.asarray(t, dtype=float)
    s = np.clip((t - t_start) / rise_time, 0.0, 1.0)
    return speed * 0.5 * (1.0 - np.cos(math.pi * s))


@dataclass(frozen=True)
class _Slot:
    name: str
    size: int


class ControllerRuntime:
    """The controller of a `ControllerDesign` as a CasADi step function.

    Parameters
    ----------
    design : ControllerDesign
    gain_ramp_s : float
        Time constant [s] with which a scheduled gain factor moves to its new value (bumpless
        switching); not given by the paper.
    counts_per_rev : int
        Encoder counts per reel revolution.

    Attributes
    ----------
    step : casadi.Function
        ``(xc, meas, ref, d, q) -> (xc_next, u, signals)``, see the module docstring.
    state_names : tuple of str
    discrete : DiscreteDesign
    """

    def __init__(self, design: ControllerDesign, gain_ramp_s: float = 0.01, counts_per_rev: int = ENCODER_COUNTS):
        if not (isinstance(gain_ramp_s, (int, float)) and 0 < gain_ramp_s < 10):
            raise ParameterError(f"gain_ramp_s = {gain_ramp_s!r} s; expected a time constant in (0, 10) s")
        if not (isinstance(counts_per_rev, int) and counts_per_rev >= 4):
            raise ParameterError(f"counts_per_rev = {counts_per_rev!r}; expected an integer >= 4")
        self.design = design
        self.gain_ramp_s = float(gain_ramp_s)
        self.counts_per_rev = counts_per_rev
        self.dt = design.sample_time
        self.discrete: DiscreteDesign = discretize(design)
        self._nominal = TransportModel()
        nt, nv = self.discrete.tension.n_states, self.discrete.velocity.n_states
        self.n_tension, self.n_velocity = nt, nv
        self.state_names = (tuple(f"tension.{i}" for i in range(nt)) + tuple(f"velocity.{i}" for i in range(nv))
                            + ("count1_prev", "count2_prev", "r1_hat", "r2_hat", "v_ref_prev", "timer", "g_v", "g_t"))
        self._slots = (
            _Slot("At", nt * nt), _Slot("Bt", nt), _Slot("Ct", nt), _Slot("Dt", 1),
            _Slot("Av", nv * nv), _Slot("Bv", nv), _Slot("Cv", nv), _Slot("Dv", 1),
            _Slot("sensor_gain", 1), _Slot("schedule", 7), _Slot("gain_scale", 2), _Slot("bias", 4),
            _Slot("radius", 4), _Slot("r0", 2), _Slot("p_nominal", len(self._nominal.parameter_names)),
            _Slot("gain_ramp", 1),
        )
        self.n_parameters = sum(s.size for s in self._slots)
        self.step = self._build()

    # ------------------------------------------------------------------ numbers
    def parameters(self, r1_0: float, r2_0: float, gain_scale: tuple[float, float] = (1.0, 1.0),
                   nominal: PlantParameters | None = None) -> np.ndarray:
        """The numeric ``q`` of `step`.

        Parameters
        ----------
        r1_0, r2_0 : float
            Radii [m] noted before the run (eq. (34)'s r_1o, r_2o).
        gain_scale : (float, float)
            Extra factors on the velocity and tension loop gains (Appendix B lowers both for the
            noise-injection runs); 1 is the design.
        nominal : PlantParameters, optional
            The plant the controller believes in, for J(r) in De (eq. (19)); Table II by default.
        """
        d = self.design
        for name, g in zip(("velocity", "tension"), gain_scale):
            if not (isinstance(g, (int, float)) and 0 < g <= 100 and math.isfinite(g)):
                raise ParameterError(f"gain_scale for the {name} loop = {g!r}; expected a factor in (0, 100]")
        nominal = nominal or PlantParameters()
        At, Bt, Ct, Dt = self.discrete.tension.state_space()
        Av, Bv, Cv, Dv = self.discrete.velocity.state_space()
        s, fb, rd = d.schedule, d.friction_bias, d.radius
        values = {
            "At": At.T.ravel(), "Bt": Bt.ravel(), "Ct": Ct.ravel(), "Dt": Dt.ravel(),  # column-major for CasADi
            "Av": Av.T.ravel(), "Bv": Bv.ravel(), "Cv": Cv.ravel(), "Dv": Dv.ravel(),
            "sensor_gain": [d.tension_sensor_gain],
            "schedule": [s.velocity_startup_gain, s.velocity_steady_gain, s.tension_stopped_gain,
                         s.tension_startup_gain, s.tension_steady_gain, s.stopped_speed_m_s, s.settle_time_s],
            "gain_scale": list(gain_scale),
            "bias": [1.0 if fb.enabled else 0.0, fb.static_v, fb.coulomb_v, fb.threshold_rad_s],
            "radius": [1.0 if rd.source == "measured" else 0.0, rd.min_tension_n, rd.min_speed_rad_s, rd.filter_time_s],
            "r0": [r1_0, r2_0],
            "p_nominal": self._nominal.parameter_vector(nominal),
            "gain_ramp": [self.gain_ramp_s],
        }
        return np.concatenate([np.asarray(values[s.name], dtype=float).ravel() for s in self._slots])

    # ------------------------------------------------------------------ symbolic step
    def _build(self) -> ca.Function:
        nt, nv = self.n_tension, self.n_velocity
        xc = ca.SX.sym("xc", len(self.state_names))
        meas = ca.SX.sym("meas", len(MEASUREMENT_NAMES))
        ref = ca.SX.sym("ref", 2)
        d = ca.SX.sym("d", 2)
        q = ca.SX.sym("q", self.n_parameters)
        Q, i = {}, 0
        for s in self._slots:
            Q[s.name] = q[i:i + s.size]
            i += s.size
        dt = self.dt
        xt, xv = xc[:nt], xc[nt:nt + nv]
        c1p, c2p, r1h, r2h, vprev, timer, gv_f, gt_f = (xc[nt + nv + k] for k in range(8))
        c1, c2, T_meas, r1_true, r2_true = (meas[k] for k in range(5))
        v_ref, T_ref = ref[0], ref[1]

        # Encoder differencing over one sample (section II-A).
        k_enc = 2 * math.pi / (self.counts_per_rev * dt)
        w1, w2 = (c1 - c1p) * k_enc, (c2 - c2p) * k_enc

        # Radii: measured, or eq. (34) from r_1o, r_2o and the omega ratio (eq. (33)), updated only
        # when the tape is taut and both reels turn in the same direction (Appendix C).
        measured, T_min, w_min, tau_r = (Q["radius"][k] for k in range(4))
        r10, r20 = Q["r0"][0], Q["r0"][1]
        area = r10**2 + r20**2  # eq. (32)
        ratio2 = (w1 / ca.if_else(ca.fabs(w2) > 1e-9, w2, 1e-9)) ** 2
        r1_34 = ca.sqrt(area / (ratio2 + 1))  # eq. (34)
        update = ca.logic_and(ca.logic_and(T_meas > T_min, w1 * w2 > 0),
                              ca.logic_and(ca.fabs(w1) > w_min, ca.fabs(w2) > w_min))
        alpha_r = ca.if_else(tau_r > 0, dt / (tau_r + dt), 1.0)
        r1_c = ca.if_else(update, r1h + alpha_r * (r1_34 - r1h), r1h)
        r2_c = ca.sqrt(ca.fmax(area - r1_c**2, 1e-12))  # eq. (32)
        r1_new = ca.if_else(measured > 0.5, r1_true, r1_c)
        r2_new = ca.if_else(measured > 0.5, r2_true, r2_c)

        # Tape speed from the encoders, eq. (10).
        V = (r1_new * w1 + r2_new * w2) / 2

        # Gain schedule (section III-B), bumpless through a first-order ramp of the factors.
        g_vs, g_vss, g_ts, g_tsu, g_tss, v_stop, t_settle = (Q["schedule"][k] for k in range(7))
        changed = ca.fabs(v_ref - vprev) > 1e-9
        timer_new = ca.if_else(changed, 0.0, timer + dt)
        stopped = ca.fabs(v_ref) <= v_stop
        settled = timer_new >= t_settle
        g_v_target = ca.if_else(ca.logic_and(settled, ca.logic_not(stopped)), g_vss, g_vs) * Q["gain_scale"][0]
        g_t_target = ca.if_else(stopped, g_ts, ca.if_else(settled, g_tss, g_tsu)) * Q["gain_scale"][1]
        alpha_g = dt / (Q["gain_ramp"][0] + dt)
        g_v = gv_f + alpha_g * (g_v_target - gv_f)
        g_t = gt_f + alpha_g * (g_t_target - gt_f)

        # Loop compensators: cascaded biquads (tapeid.control.discretize), error scaled by the
        # schedule and, for tension, by the sensor gain [V/N].
        At = ca.reshape(Q["At"], nt, nt)
        Av = ca.reshape(Q["Av"], nv, nv)
        e_t = g_t * Q["sensor_gain"][0] * (T_ref - T_meas)
        e_v = g_v * (v_ref - V)
        t_i = ca.dot(Q["Ct"], xt) + Q["Dt"][0] * e_t
        v_i = ca.dot(Q["Cv"], xv) + Q["Dv"][0] * e_v
        xt_next = ca.mtimes(At, xt) + Q["Bt"] * e_t
        xv_next = ca.mtimes(Av, xv) + Q["Bv"] * e_v

        # Decoupling, eq. (19), with the controller's radii and J(r) of eq. (3).
        J1 = self._nominal.reel_inertia(r1_new, Q["p_nominal"])
        J2 = self._nominal.reel_inertia(r2_new, Q["p_nominal"])
        a = r2_new * J1 / (r1_new * J2)
        u_c = ca.vertcat(a * (v_i - t_i), v_i + t_i)

        # Friction bias, eq. (30).
        enabled, v_static, v_coulomb, w_th = (Q["bias"][k] for k in range(4))
        bias = ca.vertcat(*[
            enabled * ca.if_else(ca.fabs(w) < w_th, v_static * ca.sign(uc), v_coulomb * ca.sign(w))
            for uc, w in ((u_c[0], w1), (u_c[1], w2))
        ])
        u = u_c + bias + d

        xc_next = ca.vertcat(xt_next, xv_next, c1, c2, r1_new, r2_new, v_ref, timer_new, g_v, g_t)
        signals = ca.vertcat(w1, w2, V, r1_new, r2_new, g_v, g_t)
        return ca.Function("tapeid_controller", [xc, meas, ref, d, q], [xc_next, u, signals],
                           ["xc", "meas", "ref", "d", "q"], ["xc_next", "u", "signals"])

    # ------------------------------------------------------------------ initial state
    def bias(self, u_c: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The friction bias of eq. (30) [V] for pre-bias commands ``u_c`` and speeds ``omega``."""
        fb = self.design.friction_bias
        if not fb.enabled:
            return np.zeros(2)
        return np.where(np.abs(omega) < fb.threshold_rad_s, fb.static_v * np.sign(u_c), fb.coulomb_v * np.sign(omega))

    def initial_state(self, u0, r1: float, r2: float, omega1: float, omega2: float, theta1: float = 0.0,
                      theta2: float = 0.0, v_ref: float = 0.0, settled: bool = True,
                      gain_scale: tuple[float, float] = (1.0, 1.0), nominal: PlantParameters | None = None) -> np.ndarray:
        """Controller state that holds the plant input ``u0`` [V] at zero error without a bump.

        The integrators carry ``[v_i, t_i] = De^-1 (u0 - v_bias)`` (eqs. (19), (30)); the previous
        encoder counts are those one sample ago at ``omega1``, ``omega2`` [rad/s]; the radius
        estimates are ``r1``, ``r2`` [m]; the schedule starts at the factors of the phase given
        by ``v_ref`` [m/s] and ``settled``.
        """
        u0 = np.asarray(u0, dtype=float)
        omega = np.array([omega1, omega2], dtype=float)
        bias = self.bias(u0, omega)  # sgn(u_c) = sgn(u0) when |u0| exceeds the static bias
        p_nom = self._nominal.parameter_vector(nominal or PlantParameters())
        a = r2 * float(self._nominal.reel_inertia(r1, p_nom)) / (r1 * float(self._nominal.reel_inertia(r2, p_nom)))
        De = np.array([[a, -a], [1.0, 1.0]])  # eq. (19)
        v_i, t_i = np.linalg.solve(De, u0 - bias)
        xt = self.discrete.tension.steady_state(float(t_i))
        xv = self.discrete.velocity.steady_state(float(v_i))
        k = self.counts_per_rev / (2 * math.pi)
        counts_prev = [math.floor((th - w * self.dt) * k) for th, w in ((theta1, omega1), (theta2, omega2))]
        s = self.design.schedule
        stopped = abs(v_ref) <= s.stopped_speed_m_s
        g_v = (s.velocity_steady_gain if settled and not stopped else s.velocity_startup_gain) * gain_scale[0]
        g_t = (s.tension_stopped_gain if stopped else s.tension_steady_gain if settled else s.tension_startup_gain) * gain_scale[1]
        timer = s.settle_time_s if settled else 0.0
        return np.concatenate([xt, xv, counts_prev, [r1, r2, v_ref, timer, g_v, g_t]])
