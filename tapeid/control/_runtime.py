"""The paper's digital controller (section III) as one symbolic CasADi step at the design's rate.

`ControllerRuntime(design)` builds

    step(xc, meas, ref, d, q) -> (xc_next, u, signals)

with

- ``xc``: controller state, `ControllerRuntime.state_names` (the two biquad cascades, the encoder
  counts of the previous sample, the radius estimates, the schedule's timer and gain factors,
  then `EXTRA_STATE_NAMES`: the ARC coefficients, the observer's estimates and the monitor's
  timers, counters, codes and held commands);
- ``meas = [count1, count2, T_meas, r1, r2]``: encoder counts (4096 per revolution, section
  II-A), the measured tension [N] and the plant's radii [m] (read only when the design's radius
  source is ``"measured"``);
- ``ref = [v_ref, T_ref]`` [m/s, N]; ``d = [d1, d2]`` [V], injected at the plant input;
- ``q``: the design's numbers (`ControllerRuntime.parameters`), so one compiled graph runs any
  design file of the same structure;
- ``u = [u1, u2]`` [V]: the commands applied, ``De [v_i, t_i] + v_bias + u_ARC + d`` (eqs. (19),
  (30), Fig. 8), or the stop commands of section V-B once a run-time test has fired;
- ``signals`` (`SIGNAL_NAMES`): encoder velocities omega1, omega2 [rad/s], the controller's speed
  estimate V [m/s] (eq. (10)), its radii r1_hat, r2_hat [m], the schedule's gain factors g_v,
  g_t, the ARC feedforward arc1, arc2 [V], the observer's velocities obs1, obs2 [rad/s] (eqs.
  (23)-(27)), and the monitor's codes mode, test, fault (`tapeid.control._faults`).

Velocity is the encoder count differenced over one sample. The radii are the measured ones or
those of eq. (34), updated only when the tension is positive and both reels turn (Appendix C) and
smoothed by ``radius.filter_time_s``. The gain schedule multiplies each loop's error by a factor
(stopped / start-up / steady, section III-B); the factor follows its target through a first-order
ramp of ``gain_ramp_s``, so that a switch never steps the command (bumpless).

Adaptive ripple cancellation (section IV, `tapeid.control._arc`) and the run-time tests with the
stop logic (section V-B, `tapeid.control._faults`) are part of the same step, switched by their
settings in ``q`` (`parameters`: ``arc=``, ``monitor=``); both off (the default) the step gives
exactly the numbers of the controller of section III alone. Once a check fires the step latches
a mode (`tapeid.control.ACTIONS`): the two-step stop (v_i decaying by 0.95 per sample from
the velocity compensator's state output, the tension loop on; then t_i = 0 too if the tape
slacks or the tension leaves the band; no friction bias, whose selection needs the encoder
speeds) or the proportional stop ``u_i = -J_i/(Kt tau_stop) omega_i``; the loop states freeze
when their loop is off.
"""

from __future__ import annotations

__all__ = [
    "ControllerRuntime",
    "ENCODER_COUNTS",
    "EXTRA_STATE_NAMES",
    "SIGNAL_NAMES",
    "raised_cosine",
]

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.control._arc import ARC_OFF, ARC_TABLE_POINTS, ARC_VECTOR_SIZE, ArcSettings
from tapeid.control._design import ControllerDesign
from tapeid.control._discretize import DiscreteDesign, discretize
from tapeid.control._faults import MODE_DECAY, MODE_PSTOP, MODE_ZERO, MONITOR_OFF, MONITOR_VECTOR_SIZE, MonitorSettings
from tapeid.errors import ParameterError
from tapeid.model import NOMINAL_PARAMETERS, PlantParameters, TransportModel

#: Encoder resolution: 1024 lines in 4x quadrature (section II-A).
ENCODER_COUNTS = 4096
MEASUREMENT_NAMES = ("count1", "count2", "T_meas", "r1", "r2")
SIGNAL_NAMES = ("omega1", "omega2", "V", "r1_hat", "r2_hat", "g_v", "g_t", "arc1", "arc2", "obs1", "obs2",
                "mode", "test", "fault")
#: Controller states of ARC, the observer and the monitor, after those of section III.
EXTRA_STATE_NAMES = ("arc.a1", "arc.b1", "arc.a2", "arc.b2", "obs.omega1", "obs.omega2", "mon.slack_s",
                     "mon.obs_count", "mon.frozen1", "mon.frozen2", "mon.mode", "mon.test", "mon.fault",
                     "mon.v_hold", "mon.t_trip", "mon.w1_trip", "mon.w2_trip")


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
                            + ("count1_prev", "count2_prev", "r1_hat", "r2_hat", "v_ref_prev", "timer", "g_v", "g_t")
                            + EXTRA_STATE_NAMES)
        self._slots = (
            _Slot("At", nt * nt), _Slot("Bt", nt), _Slot("Ct", nt), _Slot("Dt", 1),
            _Slot("Av", nv * nv), _Slot("Bv", nv), _Slot("Cv", nv), _Slot("Dv", 1),
            _Slot("sensor_gain", 1), _Slot("schedule", 7), _Slot("gain_scale", 2), _Slot("bias", 4),
            _Slot("radius", 4), _Slot("r0", 2), _Slot("p_nominal", len(self._nominal.parameter_names)),
            _Slot("gain_ramp", 1), _Slot("arc", ARC_VECTOR_SIZE), _Slot("monitor", MONITOR_VECTOR_SIZE),
        )
        self.n_parameters = sum(s.size for s in self._slots)
        self.step = self._build()

    # ------------------------------------------------------------------ numbers
    def parameters(self, r1_0: float, r2_0: float, gain_scale: tuple[float, float] = (1.0, 1.0),
                   nominal: PlantParameters | None = None, arc: ArcSettings | None = None,
                   monitor: MonitorSettings | None = None) -> np.ndarray:
        """The numeric ``q`` of `step`.

        Parameters
        ----------
        r1_0, r2_0 : float
            Radii [m] noted before the run (eq. (34)'s r_1o, r_2o).
        gain_scale : (float, float)
            Extra factors on the velocity and tension loop gains (Appendix B lowers both for the
            noise-injection runs); 1 is the design.
        nominal : PlantParameters, optional
            The plant the controller believes in, for J(r) in De (eq. (19)) and the observer
            (eqs. (26)-(27)); Table II by default.
        arc : ArcSettings, optional
            Adaptive ripple cancellation (section IV); off by default.
        monitor : MonitorSettings, optional
            Run-time tests and stop logic (section V-B); off by default.
        """
        arc = ARC_OFF if arc is None else arc
        monitor = MONITOR_OFF if monitor is None else monitor
        if not isinstance(arc, ArcSettings):
            raise ParameterError(f"arc = {arc!r}; expected an ArcSettings (tapeid.control._arc) or None")
        if not isinstance(monitor, MonitorSettings):
            raise ParameterError(f"monitor = {monitor!r}; expected a MonitorSettings (tapeid.control._faults) or None")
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
            "arc": arc.vector(),
            "monitor": monitor.vector(),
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
        ex = {n: xc[nt + nv + 8 + k] for k, n in enumerate(EXTRA_STATE_NAMES)}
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

        # Loop compensators: cascaded biquads (tapeid.control._discretize), error scaled by the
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

        extra, ff, obs, codes, u, xt_next, xv_next = self._arc_and_monitor(
            Q, ex, u, d, v_i, t_i, xt, xv, xt_next, xv_next, (c1, c2), (c1p, c2p), (w1, w2),
            (r1_new, r2_new), (J1, J2), a, T_meas, T_ref, stopped, settled)
        xc_next = ca.vertcat(xt_next, xv_next, c1, c2, r1_new, r2_new, v_ref, timer_new, g_v, g_t, extra)
        signals = ca.vertcat(w1, w2, V, r1_new, r2_new, g_v, g_t, ff, obs, codes)
        return ca.Function("tapeid_controller", [xc, meas, ref, d, q], [xc_next, u, signals],
                           ["xc", "meas", "ref", "d", "q"], ["xc_next", "u", "signals"])

    # ------------------------------------------------------------------ ARC and the monitor
    def _arc_and_monitor(self, Q, ex, u, d, v_i, t_i, xt, xv, xt_next, xv_next, counts, counts_prev, w, r, J,
                         a, T_meas, T_ref, stopped, settled):
        """ARC (Fig. 8), the observer (eqs. (23)-(27)), the run-time tests and stops (section V-B).

        Returns the extra controller states, the ARC feedforward [V], the observer's next
        estimates [rad/s], the codes (mode, test, fault), the command and the loop states; with
        ARC and the monitor off the command and the loop states are those given, unchanged.
        """
        dt = self.dt
        N = ARC_TABLE_POINTS
        p_nom = Q["p_nominal"]
        Kt, beta = p_nom[NOMINAL_PARAMETERS.index("Kt")], p_nom[NOMINAL_PARAMETERS.index("beta")]
        mode = ex["mon.mode"]
        in_run = mode < 0.5

        # ---- monitor (section V-B)
        mq = [Q["monitor"][k] for k in range(MONITOR_VECTOR_SIZE)]
        mon_on, T_slack, t_slack, T_over, ratio, floor, n_obs, n_frozen, tau_stop, decay, pole, t_dead, frac_stop = mq
        # the reduced-order observer, eq. (23) held over T: A_c diagonal (eq. (26)), so the ZOH of
        # reel i is Phi_i = exp(-beta T/J_i), Gamma_i = (1 - Phi_i)/beta [Kt, +-r_i] (eq. (27))
        obs_hat = (ex["obs.omega1"], ex["obs.omega2"])
        res, bad, frozen, enc = [], [], [], []
        for i in range(2):
            res.append(w[i] - obs_hat[i])
            bound = ratio * ca.fmax(ca.fabs(w[i]), floor)
            bad.append(ca.fabs(res[i]) > bound)
            frozen.append(ca.if_else(counts[i] == counts_prev[i], ex[f"mon.frozen{i + 1}"] + 1, 0.0))
            enc.append(ca.logic_and(ca.logic_and(frozen[i] >= n_frozen, ca.fabs(obs_hat[i]) > floor), bad[i]))
        obs_count = ca.if_else(ca.logic_or(bad[0], bad[1]), ex["mon.obs_count"] + 1, 0.0)
        obs_trip = obs_count >= n_obs
        slack = T_meas <= T_slack
        slack_s = ca.if_else(slack, ex["mon.slack_s"] + dt, 0.0)
        slack_trip = slack_s > t_slack + 1e-9 * dt  # "slack for over 20 ms"
        over = T_meas > T_over
        tension_trip = ca.logic_or(slack_trip, over)
        transition = ca.logic_and(ca.logic_not(stopped), ca.logic_not(settled))  # start or stop
        trip_obs = ca.logic_and(in_run, obs_trip)
        trip_ten = ca.logic_and(ca.logic_and(in_run, ca.logic_not(obs_trip)), tension_trip)
        escalate = ca.logic_and(ca.fabs(mode - MODE_DECAY) < 0.5, ca.logic_or(slack, over))
        mode_calc = ca.if_else(trip_obs, float(MODE_DECAY), ca.if_else(trip_ten, float(MODE_PSTOP),
                               ca.if_else(escalate, float(MODE_ZERO), mode)))
        # codes of FAULT_NAMES: 1 encoder_disconnect, 2 tape_break, 4 guide_stiction, 6 amplifier_failure
        observer_off = ca.logic_or(bad[0], bad[1])
        by_observer = ca.if_else(ca.logic_or(enc[0], enc[1]), 1.0, 6.0)
        fault_obs = ca.if_else(transition, 4.0, by_observer)
        fault_ten = ca.if_else(transition, 4.0, ca.if_else(observer_off, by_observer,
                                                           ca.if_else(slack_trip, 2.0, 0.0)))
        # the proportional stop must bring each reel below frac_stop of its speed within t_dead
        t_trip = ca.if_else(in_run, 0.0, ex["mon.t_trip"] + dt)
        pstop = ca.fabs(mode - MODE_PSTOP) < 0.5
        at_deadline = ca.logic_and(pstop, ca.logic_and(t_trip >= t_dead - 1e-9 * dt, t_trip < t_dead + dt - 1e-9 * dt))
        w_trip = (ex["mon.w1_trip"], ex["mon.w2_trip"])
        turning = ca.logic_or(ca.fabs(w[0]) > frac_stop * ca.fabs(w_trip[0]), ca.fabs(w[1]) > frac_stop * ca.fabs(w_trip[1]))
        timeout = ca.logic_and(at_deadline, turning)
        fault_calc = ca.if_else(trip_obs, fault_obs, ca.if_else(trip_ten, fault_ten,
                                ca.if_else(timeout, 6.0, ex["mon.fault"])))
        test_ten = ca.if_else(slack_trip, 1.0, 2.0)
        test_calc = ca.if_else(trip_obs, 3.0, ca.if_else(trip_ten, test_ten, ca.if_else(timeout, 4.0,
                               ca.if_else(escalate, ca.if_else(slack, 1.0, 2.0), ex["mon.test"]))))
        on = mon_on > 0.5
        mode_new = ca.if_else(on, mode_calc, 0.0)
        fault_new = ca.if_else(on, fault_calc, 0.0)
        test_new = ca.if_else(on, test_calc, 0.0)
        running = mode_new < 0.5

        # ---- ARC (section IV, Fig. 8): suspended at rest, in transitions and after a trip
        aq = Q["arc"]
        arc_on, k1, k2, sched = aq[0] > 0.5, aq[1], aq[2], aq[3] > 0.5
        tab = aq[8:]
        rt = [tab[j] for j in range(N)]
        x = ca.fmin(ca.fmax(r[0], rt[0]), rt[N - 1])

        def interp(col):
            vals = [tab[N * col + j] for j in range(N)]
            out = 0.0
            for j in range(N - 1):
                inside = ca.logic_and(x >= rt[j], x < rt[j + 1]) if j < N - 2 else x >= rt[j]
                out = out + ca.if_else(inside, vals[j] + (x - rt[j]) / (rt[j + 1] - rt[j]) * (vals[j + 1] - vals[j]), 0.0)
            return out

        k1, k2 = ca.if_else(sched, interp(5), k1), ca.if_else(sched, interp(6), k2)
        cphi = [ca.if_else(sched, interp(1), aq[4]), ca.if_else(sched, interp(3), aq[6])]
        sphi = [ca.if_else(sched, interp(2), aq[5]), ca.if_else(sched, interp(4), aq[7])]
        moving = ca.logic_not(stopped)
        adapt = ca.logic_and(ca.logic_and(arc_on, ca.logic_and(moving, settled)), running)
        feed = adapt  # suspended at rest and in start and stop transitions (section IV)
        e_arc = Q["sensor_gain"][0] * (T_ref - T_meas)  # [V]
        arc_next, ff = [], []
        for i, k in enumerate((k1, k2)):
            th = counts[i] * (2 * math.pi / self.counts_per_rev)
            c, sn = ca.cos(th), ca.sin(th)
            ai, bi = ex[f"arc.a{i + 1}"], ex[f"arc.b{i + 1}"]
            ff.append(ca.if_else(feed, ai * c + bi * sn, 0.0))
            reg_c = c * cphi[i] - sn * sphi[i]  # cos(theta_i + phi_i)
            reg_s = sn * cphi[i] + c * sphi[i]  # sin(theta_i + phi_i)
            arc_next += [ca.if_else(adapt, ai + k * e_arc * reg_c, ai), ca.if_else(adapt, bi + k * e_arc * reg_s, bi)]
        ffv = ca.vertcat(*ff)
        u_run = ca.if_else(arc_on, u + ffv, u)  # off: exactly the command of section III

        # ---- the stops (section V-B)
        # v_i[k+1] = 0.95 v_i[k], from the velocity compensator's state output at the trip: its
        # proportional part would carry the kick of the faulty speed that tripped the observer
        v_state = ca.dot(Q["Cv"], xv)
        v_hold = ca.if_else(in_run, v_state, decay * ex["mon.v_hold"])
        t_stop = ca.if_else(ca.fabs(mode_new - MODE_ZERO) < 0.5, 0.0, t_i)
        u_two = ca.vertcat(a * (v_hold - t_stop), v_hold + t_stop)
        u_two = u_two + d  # no friction bias (eq. (30)): the encoder speeds that select it are not trusted
        kp = [J[i] / (Kt * tau_stop) for i in range(2)]  # u_i = -k_i omega_i stops reel i in tau_stop
        u_p = ca.vertcat(-kp[0] * w[0], -kp[1] * w[1]) + d
        two_step = ca.logic_or(ca.fabs(mode_new - MODE_DECAY) < 0.5, ca.fabs(mode_new - MODE_ZERO) < 0.5)
        u_out = ca.if_else(running, u_run, ca.if_else(two_step, u_two, u_p))
        # loop states: the tension loop runs on in the first step of the two-step stop only
        keep_t = ca.logic_or(running, ca.fabs(mode_new - MODE_DECAY) < 0.5)
        xt_out = ca.if_else(keep_t, xt_next, xt)
        xv_out = ca.if_else(running, xv_next, xv)

        # observer update with the command applied and the measured tension (eqs. (23)-(27))
        obs_next = []
        for i, sgn in enumerate((1.0, -1.0)):
            Phi = ca.exp(-beta * dt / J[i])
            g = (1 - Phi) / beta
            obs_next.append(Phi * obs_hat[i] + g * (Kt * u_out[i] + sgn * r[i] * T_meas) + (Phi - pole) * res[i])
        extra = ca.vertcat(*arc_next, *obs_next, slack_s, obs_count, frozen[0], frozen[1], mode_new, test_new,
                           fault_new, ca.if_else(running, v_state, v_hold), t_trip,
                           ca.if_else(in_run, w[0], w_trip[0]), ca.if_else(in_run, w[1], w_trip[1]))
        return extra, ffv, ca.vertcat(*obs_hat), ca.vertcat(mode_new, test_new, fault_new), u_out, xt_out, xv_out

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
        g_t = (s.tension_stopped_gain if stopped else s.tension_steady_gain if settled
               else s.tension_startup_gain) * gain_scale[1]
        timer = s.settle_time_s if settled else 0.0
        extra = np.zeros(len(EXTRA_STATE_NAMES))
        extra[EXTRA_STATE_NAMES.index("obs.omega1")] = omega1  # the observer starts on the measurement
        extra[EXTRA_STATE_NAMES.index("obs.omega2")] = omega2
        return np.concatenate([xt, xv, counts_prev, [r1, r2, v_ref, timer, g_v, g_t], extra])
