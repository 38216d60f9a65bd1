"""The closed loop of the virtual lab: plant sample and controller step chained in one graph.

One sample at the controller's rate: the plant's outputs at the sample time are measured (encoder
counts of the reel angles, tension plus sensor noise), the controller step
(`tapeid.control.ControllerRuntime.step`) gives the command, and the plant is integrated
over the sample with that command held (`tapeid.model.Simulator.sample`, which also
splits the sample for an input-delay effect). The sample is chained by ``mapaccum`` over the
record, ``map`` over runs, and compiled to C (`tapeid.model.compiled`): no Python loop
runs per step. Noise arrays are drawn beforehand and enter the graph as inputs.

A measurement delay (``measurement_delay``, an output delay of the tension only) sits in the
measurement path, inside the loop: the controller and the log see the tension of tau = (m + b) dt
earlier. The plant's tension at the fraction 1 - b of each sample (`Simulator.measure`, through
the input-delay split) goes into a buffer in the loop state and is read m + 1 samples later (the
sample-time tension m samples later when b = 0); before the run it is the first sample's
tension (steady pre-history). The sensor noise and offset are added at the sample time, after the
delay. ``T_true`` stays the undelayed tension. A model without it builds the graph as before.

Faults (section V) are switched on per sample by the rows of `FAULT_ROWS`, inputs of the graph
like the noise: ``encoder1``/``encoder2`` freeze that reel's encoder count (a disconnected
encoder); ``tape_break`` switches the tape spring and damper of eq. (9) to zero (K, D -> 0: a
broken or unthreaded tape carries no tension); ``amplifier1``/``amplifier2`` zero that reel's
command at the plant (a failed motor amplifier; the controller's command is still logged);
``sensor_offset_n`` [N] is added to the measured tension; ``guide_stiction`` switches on the
``guide_stiction`` effect of the model (`tapeid.model._faults`), when it has one. All zero, the
sample is exactly the fault-free one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import casadi as ca
import numpy as np

from tapeid.control import SIGNAL_NAMES, ControllerDesign, ControllerRuntime
from tapeid.errors import ParameterError, SolverError
from tapeid.lab._measurement import TapeEvent, encoder_counts, tape_events
from tapeid.model import (
    GuideStiction,
    OperatingPoint,
    PlantParameters,
    Simulator,
    TransportModel,
    compiled,
    min_substeps,
    rk4,
    trim,
)

#: Per-sample log of the closed loop, in order (SI units; see `ClosedLoopResult`).
LOG_NAMES = ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "theta1", "theta2", "V", "r1", "r2",
             "v_ref", "T_ref", "T_true", "V_true", "r1_true", "r2_true", "omega1_true", "omega2_true",
             "g_v", "g_t", "arc1", "arc2", "obs1", "obs2", "mode", "test", "fault")
#: Fault switches per sample (`ClosedLoop.run`'s ``faults``), in order.
FAULT_ROWS = ("encoder1", "encoder2", "tape_break", "amplifier1", "amplifier2", "sensor_offset_n", "guide_stiction")


@dataclass(frozen=True)
class ClosedLoopResult:
    """One closed-loop record.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times [s].
    signals : dict of ndarray (N,)
        By `LOG_NAMES`: applied commands u1, u2 and injected d1, d2 [V]; encoder velocities
        omega1, omega2 [rad/s]; measured tension T [N]; reel angles theta1, theta2 [rad];
        the controller's speed V [m/s] and radii r1, r2 [m]; references v_ref [m/s], T_ref [N];
        the truth T_true [N], V_true [m/s], r1_true, r2_true [m], omega1_true, omega2_true
        [rad/s]; the scheduled gain factors g_v, g_t; the ARC feedforward arc1, arc2 [V]; the
        observer's velocities obs1, obs2 [rad/s]; the monitor's mode, test and fault codes
        (`tapeid.control._faults`).
    x_final : ndarray
        Plant state after the last sample.
    events : tuple of TapeEvent
        Slack and over-tension events (section V-B).
    """

    t: np.ndarray
    signals: Mapping[str, np.ndarray]
    x_final: np.ndarray
    events: tuple[TapeEvent, ...] = field(default=())

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    @property
    def ok(self) -> bool:
        """True when the tape never went slack nor over 0.6 N."""
        return not self.events


class ClosedLoop:
    """The transport under a controller design, simulated a whole record at a time.

    Parameters
    ----------
    model : TransportModel
        The plant, with its effects.
    design : ControllerDesign
    plant : PlantParameters
        The plant's nominal physics.
    effect_params : mapping, optional
        Effect parameter values by ``"effect.param"`` name.
    substeps : int, optional
        RK4 steps per sample; default `min_substeps` (at least 4).
    compile : bool
        Compile the one sample to C (`record_function`).
    runtime : ControllerRuntime, optional
        The controller; built from ``design`` by default.
    """

    def __init__(self, model: TransportModel, design: ControllerDesign, plant: PlantParameters,
                 effect_params: Mapping[str, float] | None = None, substeps: int | None = None,
                 compile: bool = True, runtime: ControllerRuntime | None = None):
        self.model = model
        self.design = design
        self.plant = plant
        self.effect_params = dict(effect_params or {})
        self.p = model.parameter_vector(plant, self.effect_params)
        self.dt = design.sample_time
        self.runtime = runtime or ControllerRuntime(design)
        if substeps is None:
            substeps = min_substeps(model, self.p, self.dt, 4)
        self.sim = Simulator(model, sample_time=self.dt, substeps=substeps, compile=False)
        tau = model.input_delay(self.p)
        m, frac = divmod(tau / self.dt, 1.0)
        if frac > 1 - 1e-9:
            m, frac = m + 1, 0.0
        self.delay_samples, self.delay_frac = int(m), float(frac)
        self.has_delay = model.input_delay_parameter is not None
        self.has_output_delay = model.output_delay_parameter is not None
        m_out, b_out = self.sim.output_delay_split(self.p)
        #: samples between the tension's buffering and its measurement, and the fraction of a
        #: sample at which it is taken (1 - b; 0 when the delay is a whole number of samples)
        self.output_delay_samples = (m_out + 1 if b_out > 0 else m_out) if self.has_output_delay else 0
        self.output_delay_point = 1.0 - b_out if b_out > 0 else 0.0
        self.compile = compile
        self.sample = self._build_sample()
        self._records: dict[tuple[int, int], ca.Function] = {}
        self._compiled_sample: ca.Function | None = None
        self._trims: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ graph
    @property
    def n_buffer(self) -> int:
        """Past commands held for the input delay (2 values each)."""
        return self.delay_samples + 1 if self.has_delay else 0

    @property
    def n_tension_buffer(self) -> int:
        """Past tensions held for the measurement delay."""
        return self.output_delay_samples if self.has_output_delay else 0

    def _build_sample(self) -> ca.Function:
        model, ctrl = self.model, self.runtime
        nx, nc, nb, nt = model.n_states, len(ctrl.state_names), self.n_buffer, self.n_tension_buffer
        # ..., the encoder counts held by a disconnected encoder, the tensions of the measurement delay
        z = ca.SX.sym("z", nx + nc + 2 * nb + 2 + nt)
        w = ca.SX.sym("w", 5 + len(FAULT_ROWS))  # v_ref, T_ref, d1, d2, tension-sensor noise, fault switches
        p_in = p = ca.SX.sym("p", len(model.parameter_names))
        q = ca.SX.sym("q", ctrl.n_parameters)
        frac = ca.SX.sym("frac")
        x, xc, buf = z[:nx], z[nx:nx + nc], z[nx + nc:nx + nc + 2 * nb]
        held, tbuf = z[nx + nc + 2 * nb:nx + nc + 2 * nb + 2], z[nx + nc + 2 * nb + 2:]
        f = {name: w[5 + k] for k, name in enumerate(FAULT_ROWS)}
        names = model.state_names
        # switched parameters: the broken tape (K, D -> 0), the guide stiction effect
        pn = list(model.parameter_names)
        p_fault = ca.vertcat(*[p[k] for k in range(len(pn))])
        p_fault[pn.index("K")] = 0.0
        p_fault[pn.index("D")] = 0.0
        p = ca.if_else(f["tape_break"] > 0.5, p_fault, p)
        key = f"{GuideStiction.name}.{GuideStiction.switch}"
        if key in pn:
            p_on = ca.vertcat(*[p[k] for k in range(len(pn))])
            p_on[pn.index(key)] = 1.0
            p = ca.if_else(f["guide_stiction"] > 0.5, p_on, p)
        zero = ca.DM.zeros(2)
        y = model.output(x, zero, p)
        T_true = model.tension(x, zero, p)
        th1, th2 = x[names.index("theta1")], x[names.index("theta2")]
        r1, r2 = x[names.index("r1")], x[names.index("r2")]
        counts = encoder_counts(ca.vertcat(th1, th2), ctrl.counts_per_rev)
        enc = (f["encoder1"] > 0.5, f["encoder2"] > 0.5)
        counts = ca.vertcat(*[ca.if_else(enc[i], held[i], counts[i]) for i in range(2)])  # frozen when disconnected
        held_next = counts
        T_sensed = tbuf[nt - 1] if nt else y[1]  # the measurement delay, or none
        T_meas = ca.if_else(f["sensor_offset_n"] != 0, T_sensed + w[4] + f["sensor_offset_n"], T_sensed + w[4])
        meas = ca.vertcat(counts, T_meas, r1, r2)
        xc_next, u_cmd, sig = ctrl.step(xc, meas, w[0:2], w[2:4], q)
        u = ca.vertcat(*[ca.if_else(f[f"amplifier{i + 1}"] > 0.5, 0.0, u_cmd[i]) for i in range(2)])  # at the plant
        if nb:
            m = self.delay_samples
            u_now = u if m == 0 else buf[2 * (m - 1):2 * m]
            u_prev = buf[2 * m:2 * m + 2]
            buf_next = ca.vertcat(u, buf[:2 * (nb - 1)])
        else:
            u_now = u_prev = u
            buf_next = ca.SX(0, 1)
        if nb and self.delay_frac == 0.0:
            # the delay is a whole number of samples: no split, one held input over the sample
            x_next = rk4(model.ode, x, u_now, p, self.dt / self.sim.substeps, self.sim.substeps)
        else:
            x_next, _ = self.sim.sample(x, u_prev, u_now, p, frac)
        if nt:
            # what the sensor will report nt samples on: the tension at the fraction g of this
            # sample (the whole-sample delay: at its start)
            g = self.output_delay_point
            T_later = self.sim.measure(x, u_prev, u_now, p, frac, g) if g > 0 else y[1]
            tbuf_next = ca.vertcat(T_later, tbuf[:nt - 1]) if nt > 1 else T_later
        else:
            tbuf_next = ca.SX(0, 1)
        s = dict(zip(SIGNAL_NAMES, ca.vertsplit(sig)))
        log = ca.vertcat(u_cmd, s["omega1"], s["omega2"], T_meas, w[2], w[3], th1, th2, s["V"], s["r1_hat"],
                         s["r2_hat"], w[0], w[1], T_true, y[0], r1, r2, x[names.index("omega1")],
                         x[names.index("omega2")], s["g_v"], s["g_t"],
                         *[s[k] for k in ("arc1", "arc2", "obs1", "obs2", "mode", "test", "fault")])
        return ca.Function("tapeid_lab_sample", [z, w, p_in, q, frac],
                           [ca.vertcat(x_next, xc_next, buf_next, held_next, tbuf_next), log],
                           ["z", "w", "p", "q", "frac"], ["z_next", "log"], {"cse": True})

    def record_function(self, n_samples: int, n_runs: int = 1) -> ca.Function:
        """``(z0, W, p, q, frac) -> (Z, LOG)`` for ``n_runs`` records of ``n_samples`` (cached).

        The one sample is compiled to C once (`compile`), and chained over the samples and mapped
        over the runs by CasADi: the same results to the bit as a compiled record, without a
        compile per record shape (a record compiled whole took 1.5-3 s for each length and number
        of runs an experiment asked for; the chain's loop costs ~1 us a sample)."""
        key = (n_samples, n_runs)
        if key not in self._records:
            if self.compile and self._compiled_sample is None:
                self._compiled_sample = compiled(self.sample, ("-O2",))
            sample = self._compiled_sample if self.compile else self.sample
            record = sample.mapaccum("tapeid_lab_record", n_samples)
            if n_runs > 1:
                record = record.map(f"tapeid_lab_runs_{n_runs}", "serial", n_runs, [], [])
            self._records[key] = record
        return self._records[key]

    # ------------------------------------------------------------------ running
    def trim(self, op: OperatingPoint) -> tuple[np.ndarray, np.ndarray]:
        """``(x0, u0)`` holding ``op`` on this plant (`tapeid.model.trim`, cached by point)."""
        key = (op.r1, op.r2, op.speed, op.tension)
        if key not in self._trims:
            self._trims[key] = trim(self.model, self.plant, op.validated(self.plant), self.p)
        x0, u0 = self._trims[key]
        return x0.copy(), u0.copy()

    def run(self, x0s: np.ndarray, xc0s: np.ndarray, u0s: np.ndarray, v_ref: np.ndarray, T_ref: np.ndarray,
            d: np.ndarray, sensor_noise: np.ndarray, qs: Sequence[np.ndarray], skip: int = 0,
            faults: np.ndarray | None = None) -> list[ClosedLoopResult]:
        """Simulate R runs at once.

        Parameters
        ----------
        x0s : (R, nx)
            Plant initial states.
        xc0s : (R, nc)
            Controller initial states (`ControllerRuntime.initial_state`).
        u0s : (R, 2)
            The command [V] before the run (fills the input-delay buffer; the measurement-delay
            buffer holds the measured tension of the initial state).
        v_ref, T_ref : (R, N)
            References [m/s], [N].
        d : (R, N, 2)
            Injected noise [V].
        sensor_noise : (R, N)
            Tension-sensor noise [N].
        qs : sequence of R arrays
            Controller parameters (`ControllerRuntime.parameters`), one per run.
        skip : int
            Leading samples (a warm-up) left out of the results; time restarts at 0 after them.
        faults : (R, N, len(FAULT_ROWS)), optional
            Fault switches per sample (`FAULT_ROWS`); none by default.
        """
        x0s, xc0s, u0s = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (x0s, xc0s, u0s))
        v_ref, T_ref, sensor_noise = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (v_ref, T_ref, sensor_noise))
        d = np.asarray(d, dtype=float)
        if d.ndim == 2:
            d = d[None]
        R, N = v_ref.shape
        faults = np.zeros((R, N, len(FAULT_ROWS))) if faults is None else np.asarray(faults, dtype=float)
        shapes = {"x0s": (x0s.shape, (R, self.model.n_states)), "xc0s": (xc0s.shape, (R, len(self.runtime.state_names))),
                  "u0s": (u0s.shape, (R, 2)), "T_ref": (T_ref.shape, (R, N)), "d": (d.shape, (R, N, 2)),
                  "sensor_noise": (sensor_noise.shape, (R, N)), "faults": (faults.shape, (R, N, len(FAULT_ROWS)))}
        for name, (got, want) in shapes.items():
            if got != want:
                raise ParameterError(f"closed-loop input {name} has shape {got}; expected {want}")
        if len(qs) != R:
            raise ParameterError(f"{len(qs)} controller parameter vectors for {R} runs")
        if not (0 <= skip < N):
            raise ParameterError(f"skip = {skip!r}; expected 0 <= skip < {N} samples")
        for name, a in (("x0s", x0s), ("xc0s", xc0s), ("v_ref", v_ref), ("T_ref", T_ref), ("d", d),
                        ("sensor_noise", sensor_noise), ("faults", faults)):
            if not np.all(np.isfinite(a)):
                raise ParameterError(f"closed-loop input {name} holds NaN or inf")
        buf = np.tile(u0s, (1, self.n_buffer))
        z0 = np.hstack([x0s, xc0s, buf, np.zeros((R, 2))]).T
        if self.n_tension_buffer:
            T0 = [float(self.model.output(x0, np.zeros(2), self.p)[1]) for x0 in x0s]
            z0 = np.vstack([z0, np.tile(np.asarray(T0)[None], (self.n_tension_buffer, 1))])
        W = np.hstack([np.vstack([v_ref[r], T_ref[r], d[r].T, sensor_noise[r], faults[r].T]) for r in range(R)])
        # The record maps q over its samples and the runs over blocks of N columns: run r's
        # vector repeated over its own N samples.
        Q = np.repeat(np.column_stack([np.asarray(q, dtype=float) for q in qs]), N, axis=1)
        P = np.repeat(self.p[:, None], R, axis=1)
        F = np.full((1, R), self.delay_frac)
        Z, LOG = _evaluate(self.record_function(N, R), (z0, W, P, Q, F))
        Z = Z.reshape(-1, R, N)
        LOG = LOG.reshape(len(LOG_NAMES), R, N)
        if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(LOG))):
            raise SolverError("the closed-loop simulation diverged (non-finite state): the loop is unstable "
                              "or the integration step too long", "diverged")
        nx = self.model.n_states
        t = np.arange(N - skip) * self.dt
        t.setflags(write=False)
        out = []
        for r in range(R):
            sig = {name: np.ascontiguousarray(LOG[i, r, skip:]) for i, name in enumerate(LOG_NAMES)}
            for a in sig.values():
                a.setflags(write=False)
            x_final = Z[:nx, r, -1].copy()
            x_final.setflags(write=False)
            out.append(ClosedLoopResult(t, MappingProxyType(sig), x_final, tuple(tape_events(t, sig["T_true"], r))))
        return out


def _evaluate(f: ca.Function, args) -> list[np.ndarray]:
    """``f(*args)`` through CasADi's zero-copy buffer (dense inputs and outputs), as numpy arrays.

    Inputs given with fewer columns than ``f`` takes are repeated across (as CasADi's call does).
    """
    dense = all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and \
        all(f.sparsity_out(j).is_dense() for j in range(f.n_out()))
    if not dense:
        return [np.asarray(o) for o in f(*args)]
    buf, trigger = f.buffer()
    keep = []
    for i, a in enumerate(args):
        n, m = f.size1_in(i), f.size2_in(i)
        a = np.asarray(a, dtype=float).reshape(n, -1)
        if a.shape[1] != m:
            a = np.tile(a, (1, m // a.shape[1]))
        col = np.ascontiguousarray(a.T)  # CasADi stores column-major
        keep.append(col)
        buf.set_arg(i, memoryview(col))
    outs = [np.empty((f.size2_out(j), f.size1_out(j))) for j in range(f.n_out())]
    for j, o in enumerate(outs):
        buf.set_res(j, memoryview(o))
    trigger()
    return [o.T for o in outs]


def check_radii_range(plant: PlantParameters, r1: float, r2: float, speed: float, duration: float) -> None:
    """Refuse a start outside the reels, or a run that would wind one past its hub or rim (eq. (32))."""
    plant.check_radius("r1", r1, "run start")
    plant.check_radius("r2", r2, "run start")
    length = abs(speed) * duration
    area = math.pi * (r1**2 + r2**2)
    sign = 1.0 if speed >= 0 else -1.0
    r_from = r1 if sign > 0 else r2
    r_end_sq = r_from**2 - length * plant.thickness / math.pi
    if r_end_sq < plant.r_inner**2 or area / math.pi - r_end_sq > plant.r_outer**2:
        raise ParameterError(f"a run of {duration:g} s at {speed:g} m/s from r1 = {r1:g} m, r2 = {r2:g} m would "
                             f"wind past a hub or rim ([{plant.r_inner:g}, {plant.r_outer:g}] m); shorten it")


__all__ = ["ClosedLoop", "ClosedLoopResult", "LOG_NAMES"]
