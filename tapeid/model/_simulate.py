"""Simulation of the one `TransportModel`: fixed-step RK4 over whole records, and a CVODES reference.

Inputs are held over each sample (zero-order hold at the controller's 2 ms period). The fixed-step
integrator takes ``substeps`` RK4 steps per sample; one sample is a CasADi `Function` compiled to
C, and a whole record is that function chained by ``mapaccum`` (and ``map`` over runs), so no
Python loop runs per step. An input delay tau = m*dt + f*dt is exact on the held input: in sample
k the plant sees u[k-m-1] for the first f*dt and u[k-m] for the rest, each part integrated with
its own substeps.

An output delay (``measurement_delay``: the measured tension only, V is not delayed) tau = m*dt +
b*dt with 0 < b < 1 is exact in the same way: the measured T at sample k is the tension at
k*dt - tau, which lies at the fraction g = 1 - b of sample k - m - 1; every sample also integrates
from its start to that point (through the input-delay split, if any) and evaluates the output
there, and the record of those values is shifted by m + 1 samples (by m when b = 0, without the
split). Before the record starts the tension is the first sample's (steady pre-history, as for the
input). The states and V are those of the model without the output delay, bit for bit.

Slack: eq. (9) is evaluated with ``max(0, .)`` at every stage of every substep, so the tension
is never negative; the kink costs accuracy only in the step in which the tape goes slack or taut.
"""

from __future__ import annotations

__all__ = [
    "SimulationResult",
    "Simulator",
    "effects_key",
    "file_digest",
    "rk4",
    "simulate_reference",
]

import functools
import hashlib
import inspect
import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError, SolverError
from tapeid.model._codegen import compiled, compiled_library, generated_source
from tapeid.model._physics import TransportModel


@dataclass(frozen=True)
class SimulationResult:
    """A simulated record.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times [s].
    x : ndarray (N+1, n_states)
        States at each sample time, and after the last sample.
    y : ndarray (N, 2)
        Outputs [V (m/s), measured T (N)] at each sample time (T with the output delay, if any).
    u : ndarray (N, 2)
        The inputs applied (before any input delay) [V].
    state_names : tuple of str
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    state_names: tuple[str, ...]

    def state(self, name: str) -> np.ndarray:
        """One state over the record (N+1 values)."""
        return self.x[:, self.state_names.index(name)]


def rk4(ode: ca.Function, x, u, p, h, n: int):
    """``n`` RK4 steps of size ``h`` of ``ode(x, u, p)`` with ``u`` held (symbolic)."""
    for _ in range(n):
        k1 = ode(x, u, p)
        k2 = ode(x + h / 2 * k1, u, p)
        k3 = ode(x + h / 2 * k2, u, p)
        k4 = ode(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


#: Compiler flags of the one-sample sensitivity step (`_chained_sensitivity_sample`): one
#: substep's Jacobian times the sensitivity, chained; -O1 compiles it in about a second (once per
#: model structure, cached on disk), 10x faster than CasADi's virtual machine.
SENSITIVITY_FLAGS = ("-O1",)
#: Compiler flags of the one sample of ``Simulator(compile="sample")``: ~3,000 operations, a few
#: tenths of a second to compile (once per model structure, cached on disk), then about ten times
#: faster than CasADi's virtual machine.
SAMPLE_FLAGS = ("-O1",)


def _structure_key(model: TransportModel, sample_time: float, substeps: int, name: str) -> str | None:
    """What a compiled step ``name`` of ``model``'s `Simulator` depends on: the model's states,
    parameters and effects (class, options and the source file of each), the sampling, and the
    source of the model package (this module's RK4 and samples included); CasADi's version and the
    compiler flags are `compiled_library`'s. None when an effect's source is no file or its
    options have no stable text (the caller hashes the generated source instead)."""
    effects = effects_key(model)
    if effects is None:
        return None
    parts = [name, repr((model.state_names, model.parameter_names, float(sample_time), int(substeps))),
             _package_digest(), *effects]
    return "\n".join(parts)


def effects_key(model: TransportModel) -> list[str] | None:
    """What a compiled function of ``model`` depends on through its effects: each effect's class,
    options and the hash of its source file (a cache key's part, `compiled_library`); None when an
    effect's source is no file or its options have no stable text (an object's address)."""
    parts = []
    for effect in model.effects:
        cls = type(effect)
        try:
            digest = file_digest(inspect.getfile(cls))
        except TypeError:
            return None
        options = repr(sorted(vars(effect).items()))
        if digest is None or " at 0x" in options:
            return None
        parts.append(f"{cls.__module__}.{cls.__qualname__} {options} {digest}")
    return parts


@functools.lru_cache(maxsize=1)
def _package_digest() -> str:
    """The hash of the model package's sources, which every step is built from."""
    folder = Path(inspect.getfile(TransportModel)).parent
    return hashlib.sha256("\n".join(file_digest(str(f)) or "" for f in sorted(folder.glob("*.py"))).encode()).hexdigest()


@functools.lru_cache(maxsize=64)
def file_digest(path: str) -> str | None:
    """The SHA-256 of a file's bytes (hex), or None when it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


class Simulator:
    """Fixed-step simulator of a `TransportModel` at sample period ``sample_time``.

    Parameters
    ----------
    model : TransportModel
    sample_time : float
        Sample period [s]; the paper's controller runs at 500 Hz (2 ms).
    substeps : int
        RK4 steps per sample (per part of a sample when an input delay splits it).
    compile : bool or "sample"
        True: generate and compile C for whole records (cached on disk, once per model structure
        and record shape); ``"sample"``: compile the one sample only (once per model structure),
        which CasADi's VM chains over the records of any shape (for callers that replay many
        structures on records of many lengths: the diagnosis); False: CasADi's VM, whose numbers
        ``"sample"`` gives bit for bit (the same operations in the same order).

    Attributes
    ----------
    sample : casadi.Function
        ``(x, u_prev, u, p, frac) -> (x_next, y)``: one sample, ``u_prev`` acting for the first
        ``frac`` of it (the delayed-input split), ``y`` the outputs at the sample's start. It is
        symbolic, so that other graphs (the closed-loop lab, the fitting NLPs) can embed it.
        It does not apply an output delay.
    measure : casadi.Function or None
        ``(x, u_prev, u, p, frac, g) -> T_g``: the measured tension (the model's T output) at the
        fraction ``g`` of the sample that starts in ``x``, with the same inputs and split as
        `sample`; the building block of the output delay (None when the model has none).

    Raises
    ------
    ParameterError
        A sample time that is not a positive period, a substep count that is not a positive integer.

    Examples
    --------
    The bare model at the trim of 5 m/s and 0.28 N, then 50 mV more on the take-up motor:

    >>> import numpy as np
    >>> from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, trim
    >>> model, plant = TransportModel(), PlantParameters()
    >>> p = model.parameter_vector(plant)
    >>> x0, u0 = trim(model, plant, OperatingPoint(0.013, 0.019, 5.0, 0.28), p)
    >>> u = np.tile(u0, (100, 1))  # 0.2 s at 500 Hz ...
    >>> u[50:, 1] += 0.05  # ... the step after 0.1 s
    >>> rec = Simulator(model, sample_time=0.002, compile=False).simulate(x0, u, p)
    >>> rec.y.shape, rec.x.shape
    ((100, 2), (101, 7))
    >>> [round(float(v), 4) for v in rec.y[0]]  # [V m/s, T N] at the trim
    [5.0, 0.28]
    >>> round(float(rec.y[50:, 1].max()), 3)  # the tension's peak after the step [N]
    0.364
    """

    def __init__(self, model: TransportModel, sample_time: float = 0.002, substeps: int = 4,
                 compile: bool | str = True):
        if not (isinstance(sample_time, (int, float)) and sample_time > 0 and math.isfinite(sample_time)):
            raise ParameterError(f"sample_time = {sample_time!r} s; expected a positive period")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ParameterError(f"substeps = {substeps!r}; expected a positive integer")
        if compile not in (True, False, "sample"):
            raise ParameterError(f"compile = {compile!r}; expected True, False or 'sample'")
        self.model = model
        self.sample_time = float(sample_time)
        self.substeps = substeps
        nx = model.n_states
        x = ca.SX.sym("x", nx)
        u_prev = ca.SX.sym("u_prev", 2)
        u = ca.SX.sym("u", 2)
        p = ca.SX.sym("p", len(model.parameter_names))
        frac = ca.SX.sym("frac")
        h = self.sample_time / substeps
        if model.input_delay_parameter is None:
            x_next = rk4(model.ode, x, u, p, h, substeps)
        else:
            x_mid = rk4(model.ode, x, u_prev, p, frac * h, substeps)
            x_next = rk4(model.ode, x_mid, u, p, (1 - frac) * h, substeps)
        y = model.output(x, u, p)
        sample = ca.Function("tapeid_sample", [x, u_prev, u, p, frac], [x_next, y],
                             ["x", "u_prev", "u", "p", "frac"], ["x_next", "y"], {"cse": True})
        self.sample = sample
        self.measure: ca.Function | None = None
        self._measured_sample: ca.Function | None = None
        if model.output_delay_parameter is not None:
            g = ca.SX.sym("g")
            if model.input_delay_parameter is None:
                x_g = rk4(model.ode, x, u, p, g * h, substeps)
            else:  # u_prev up to min(frac, g), then u up to g
                a = ca.fmin(frac, g)
                x_g = rk4(model.ode, rk4(model.ode, x, u_prev, p, a * h, substeps), u, p, (g - a) * h, substeps)
            T_g = model.output(x_g, u, p)[1]
            self.measure = ca.Function("tapeid_measure", [x, u_prev, u, p, frac, g], [T_g],
                                       ["x", "u_prev", "u", "p", "frac", "g"], ["T_g"], {"cse": True})
            self._measured_sample = ca.Function(
                "tapeid_measured_sample", [x, u_prev, u, p, frac, g], [x_next, y, T_g],
                ["x", "u_prev", "u", "p", "frac", "g"], ["x_next", "y", "T_g"], {"cse": True})
        self.compile = compile
        self._steps: dict[str, ca.Function] = {}
        self._records: dict[tuple[int, int], ca.Function] = {}
        self._measured_records: dict[tuple[int, int], ca.Function] = {}
        self._sensitivity: ca.Function | None = None
        self._sensitivity_records: dict[object, ca.Function] = {}

    def _compiled_step(self, name: str, build, flags: tuple[str, ...]) -> ca.Function:
        """The function ``build()`` (named ``name``) as compiled C, cached on disk under the key of
        what it is built from (`_structure_key`): a cached step is loaded without building its
        expression graph or generating its C (a sensitivity step's Jacobian takes a few tenths of a
        second to form, its source another tenth to write). Without a stable key, `compiled`
        (which hashes the generated source)."""
        key = _structure_key(self.model, self.sample_time, self.substeps, name)
        if key is None:
            return compiled(build(), flags)
        target = compiled_library(name, lambda: generated_source(build()), flags, key=key)
        return build() if target is None else ca.external(name, str(target))

    def record_function(self, n_samples: int, n_runs: int = 1) -> ca.Function:
        """``(x0, U_prev, U, p, frac) -> (X, Y)`` for ``n_runs`` records of ``n_samples``.

        One sample chained by ``mapaccum`` over the record and ``map`` over the runs; inputs and
        outputs of the runs are stacked side by side (X is nx x (R*N), Y is 2 x (R*N)).
        Compiled to C once per shape and cached.
        """
        return self._chained(self.sample, "tapeid", self._records, n_samples, n_runs)

    def _chained(self, sample: ca.Function, name: str, cache: dict, n_samples: int, n_runs: int) -> ca.Function:
        """``sample`` chained by ``mapaccum`` over a record and ``map`` over the runs, compiled once per shape."""
        key = (n_samples, n_runs)
        if key not in cache:
            if self.compile == "sample":
                if name not in self._steps:
                    self._steps[name] = self._compiled_step(sample.name(), lambda: sample, SAMPLE_FLAGS)
                sample = self._steps[name]
            record = sample.mapaccum(f"{name}_record", n_samples)
            if n_runs > 1:
                record = record.map(f"{name}_runs_{n_runs}", "serial", n_runs, [], [])
            cache[key] = compiled(record, ("-O3",)) if self.compile is True else record
        return cache[key]

    def measured_record_function(self, n_samples: int, n_runs: int = 1) -> ca.Function:
        """``(x0, U_prev, U, p, frac, g) -> (X, Y, T_g)``: `record_function` plus, per sample, the
        measured tension at the fraction ``g`` of it (`measure`); for a model with an output delay.
        """
        if self._measured_sample is None:
            raise ParameterError("this model has no output delay (measurement_delay); use record_function")
        return self._chained(self._measured_sample, "tapeid_measured", self._measured_records, n_samples, n_runs)

    def output_delay_split(self, p) -> tuple[int, float]:
        """``(m, b)`` of the output delay tau = (m + b) dt in ``p``, 0 <= b < 1 (``b`` within 1e-9
        of 0 or 1 is rounded to a whole number of samples). (0, 0.0) without an output delay."""
        tau = self.model.output_delay(np.asarray(p, dtype=float))
        m, b = divmod(tau / self.sample_time, 1.0)
        if b > 1 - 1e-9:
            m, b = m + 1, 0.0
        elif b < 1e-9:
            b = 0.0
        return int(m), float(b)

    def delay_output(self, T: np.ndarray, T_g: np.ndarray, p) -> np.ndarray:
        """The measured tension with the output delay of ``p``, from the undelayed one at the
        sample times ``T`` (N,) and at the fraction g = 1 - b of each sample ``T_g`` (N,)
        (`output_delay_split`); works on leading-axis arrays (N, ...) as well (sensitivities)."""
        m, b = self.output_delay_split(p)
        src, shift = (T, m) if b == 0.0 else (T_g, m + 1)
        N = len(T)
        out = np.empty_like(T)
        k0 = min(shift, N)
        out[:k0] = T[:1]  # steady pre-history: the tension of the first sample
        out[k0:] = src[:N - k0]
        return out

    def _delayed_inputs(self, u: np.ndarray, p: np.ndarray):
        tau = self.model.input_delay(p)
        m, frac = divmod(tau / self.sample_time, 1.0)
        m = int(m)
        # Before the record starts the input is taken to have been u[0] (steady pre-history).
        pad = np.concatenate([np.repeat(u[:1], m + 1, axis=0), u], axis=0)
        n = len(u)
        return pad[:n], pad[1:n + 1], float(frac)

    def simulate(self, x0, u, p) -> SimulationResult:
        """Simulate one record.

        Parameters
        ----------
        x0 : array (n_states,)
            Initial state.
        u : array (N, 2)
            Inputs [V], held over each sample.
        p : array
            Parameter vector (`TransportModel.parameter_vector`).

        Returns
        -------
        SimulationResult
            Times, states (N+1), outputs ``[V, T]`` and inputs of the record.

        Raises
        ------
        ParameterError
            Inputs or an initial state of the wrong shape, or values that are not finite.
        SolverError
            The fixed-step integration diverged (a non-finite state).
        """
        res = self.simulate_runs(np.asarray(x0, float)[None], np.asarray(u, float)[None], p)
        return res[0]

    def simulate_runs(self, x0s, us, p) -> list[SimulationResult]:
        """Simulate R records of equal length at once (``map`` over runs); x0s (R, nx), us (R, N, 2)."""
        x0s = np.atleast_2d(np.asarray(x0s, dtype=float))
        us = np.asarray(us, dtype=float)
        p = np.asarray(p, dtype=float)
        if us.ndim != 3 or us.shape[2] != 2 or us.shape[0] != x0s.shape[0]:
            raise ParameterError(f"inputs must have shape (runs, samples, 2) matching {x0s.shape[0]} initial states; "
                                 f"got {us.shape}")
        if x0s.shape[1] != self.model.n_states:
            raise ParameterError(f"initial state has {x0s.shape[1]} entries; the model has {self.model.n_states} states "
                                 f"{self.model.state_names}")
        if not (np.all(np.isfinite(us)) and np.all(np.isfinite(x0s)) and np.all(np.isfinite(p))):
            raise ParameterError("inputs, initial states and parameters must be finite (NaN or inf found)")
        R, N, _ = us.shape
        u_prev, u_now, frac = zip(*(self._delayed_inputs(us[r], p) for r in range(R)))
        if self.model.output_delay_parameter is None:
            X, Y = self.record_function(N, R)(x0s.T, np.hstack([a.T for a in u_prev]), np.hstack([a.T for a in u_now]),
                        np.repeat(p[:, None], R, axis=1), np.asarray(frac)[None])
            X = np.asarray(X).reshape(self.model.n_states, R, N)
            Y = np.asarray(Y).reshape(2, R, N)
        else:
            _, b = self.output_delay_split(p)
            X, Y, Tg = self.measured_record_function(N, R)(
                x0s.T, np.hstack([a.T for a in u_prev]), np.hstack([a.T for a in u_now]),
                np.repeat(p[:, None], R * N, axis=1), np.repeat(np.asarray(frac), N)[None], np.full((1, R * N), 1.0 - b))
            X = np.asarray(X).reshape(self.model.n_states, R, N)
            Y = np.array(Y).reshape(2, R, N)
            Tg = np.asarray(Tg).reshape(R, N)
            for r in range(R):
                Y[1, r] = self.delay_output(Y[1, r], Tg[r], p)
        if not np.all(np.isfinite(X)):
            raise SolverError("the fixed-step simulation diverged (non-finite state); reduce sample_time or add substeps")
        t = np.arange(N) * self.sample_time
        return [SimulationResult(t, np.vstack([x0s[r], X[:, r].T]), Y[:, r].T, us[r], self.model.state_names)
                for r in range(R)]

    def output_sensitivity(self, x0, u, p) -> np.ndarray:
        """(N, 2, nx): the exact derivative of each output sample [V; T] of `simulate` (x0, u, p)
        with respect to the initial state x0 (the output delay included: a measured T before the
        record starts is the first sample's).

        Forward sensitivities along the trajectory (S_{k+1} = d x_{k+1}/d x_k S_k through the
        same RK4 sample, by CasADi), so a state the outputs depend on nonlinearly (the air film
        that sets the stiffness) gets its effect along the actual record, not at a trim.
        """
        x0 = np.asarray(x0, dtype=float)
        u = np.asarray(u, dtype=float)
        p = np.asarray(p, dtype=float)
        nx = self.model.n_states
        u_prev, u_now, frac = self._delayed_inputs(u, p)
        N = len(u)
        if self.model.output_delay_parameter is not None:
            return self._delayed_output_sensitivity(x0, u_prev, u_now, p, frac)
        if self._sensitivity is None:
            self._sensitivity = self._compiled_step(
                "tapeid_sensitivity_sample", lambda: self._chained_sensitivity_sample(measured=False), SENSITIVITY_FLAGS)
        if N not in self._sensitivity_records:  # one chain per record length, as record_function
            self._sensitivity_records[N] = self._sensitivity.mapaccum("tapeid_sensitivity_record", N, 2)
        _, _, dY = self._sensitivity_records[N](x0, np.eye(nx), u_prev.T, u_now.T,
                                                 np.repeat(p[:, None], N, axis=1), frac)
        return np.asarray(dY).T.reshape(N, nx, 2).transpose(0, 2, 1)

    def _delayed_output_sensitivity(self, x0, u_prev, u_now, p, frac) -> np.ndarray:
        """`output_sensitivity` of a model with an output delay: the chain also carries d T_g/d x0."""
        nx, N = self.model.n_states, len(u_now)
        key = ("measured", N)
        if key not in self._sensitivity_records:
            step = self._compiled_step("tapeid_measured_sensitivity_sample",
                                       lambda: self._chained_sensitivity_sample(measured=True), SENSITIVITY_FLAGS)
            self._sensitivity_records[key] = step.mapaccum("tapeid_measured_sensitivity_record", N, 2)
        _, b = self.output_delay_split(p)
        _, _, dY, dTg = self._sensitivity_records[key](x0, np.eye(nx), u_prev.T, u_now.T,
                                                         np.repeat(p[:, None], N, axis=1), frac, 1.0 - b)
        dY = np.asarray(dY).T.reshape(N, nx, 2).transpose(0, 2, 1).copy()
        dY[:, 1, :] = self.delay_output(dY[:, 1, :], np.asarray(dTg).T, p)
        return dY

    def _chained_sensitivity_sample(self, measured: bool) -> ca.Function:
        """The sensitivity sample of `output_sensitivity` (``measured``: of the output-delay chain):
        the sample's RK4 substeps with one substep's sensitivity (x, S) -> (x+, dx+/dx S) chained
        by ``mapaccum``, a loop in the generated C. The Jacobian of the whole sample as one flat
        expression is the same to 1e-14 but its C grows with the substeps: four took ~10 s to
        compile (once per model structure, the diagnosis's first run of a chain), fifty (an
        amplifier lag of 40 us replayed at 500 Hz, `min_substeps`) minutes; chained, ~1 s for
        any count, and no slower to run (paper-fig4's diagnosis: 7.0 s CPU either way)."""
        model, n = self.model, self.substeps
        nx, npar = model.n_states, len(model.parameter_names)
        xs, Ss = ca.SX.sym("x", nx), ca.SX.sym("S", nx, nx)
        us, qs, hs = ca.SX.sym("u", 2), ca.SX.sym("p", npar), ca.SX.sym("h")
        x1 = rk4(model.ode, xs, us, qs, hs, 1)
        substep = ca.Function("tapeid_substep_sensitivity", [xs, Ss, us, qs, hs], [x1, ca.jacobian(x1, xs) @ Ss],
                              {"cse": True})
        chain = substep.mapaccum("tapeid_substeps_sensitivity", n, 2)
        y = model.output(xs, us, qs)
        dy = ca.Function("tapeid_output_sensitivity", [xs, Ss, us, qs],
                         [ca.reshape(ca.jacobian(y, xs) @ Ss, 2 * nx, 1), ca.reshape(ca.jacobian(y[1], xs) @ Ss, nx, 1)],
                         {"cse": True})
        x, S = ca.MX.sym("x", nx), ca.MX.sym("S", nx, nx)
        up, un, q, fr = ca.MX.sym("u_prev", 2), ca.MX.sym("u", 2), ca.MX.sym("p", npar), ca.MX.sym("frac")
        h = self.sample_time / n

        def advance(x, S, u, step):  # n substeps of size ``step`` with ``u`` held
            X, SS = chain(x, S, ca.repmat(u, 1, n), ca.repmat(q, 1, n), ca.repmat(step, 1, n))
            return X[:, -1], SS[:, -nx:]

        if model.input_delay_parameter is None:
            x_next, S_next = advance(x, S, un, h)
        else:
            x_next, S_next = advance(*advance(x, S, up, fr * h), un, (1 - fr) * h)
        dY = dy(x, S, un, q)[0]
        if not measured:
            return ca.Function("tapeid_sensitivity_sample", [x, S, up, un, q, fr], [x_next, S_next, dY])
        g = ca.MX.sym("g")
        if model.input_delay_parameter is None:
            x_g, S_g = advance(x, S, un, g * h)
        else:  # u_prev up to min(frac, g), then u up to g, as `measure`
            a = ca.fmin(fr, g)
            x_g, S_g = advance(*advance(x, S, up, a * h), un, (g - a) * h)
        return ca.Function("tapeid_measured_sensitivity_sample", [x, S, up, un, q, fr, g],
                           [x_next, S_next, dY, dy(x_g, S_g, un, q)[1]])


def simulate_reference(model: TransportModel, x0, u, p, sample_time: float = 0.002,
                       rtol: float = 1e-10, atol: float = 1e-12) -> SimulationResult:
    """Variable-step reference: CVODES on the same model, sample by sample with the input held.

    For accuracy checks of `Simulator`; it is 10-100x slower. Input and output delays are not
    supported here.
    """
    if model.input_delay_parameter is not None:
        raise ParameterError("simulate_reference does not support input-delay effects")
    if model.output_delay_parameter is not None:
        raise ParameterError("simulate_reference does not support output-delay effects (measurement_delay)")
    x = ca.MX.sym("x", model.n_states)
    q = ca.MX.sym("q", 2 + len(model.parameter_names))
    dae = {"x": x, "p": q, "ode": model.ode(x, q[:2], q[2:])}
    integ = ca.integrator("reference", "cvodes", dae, 0.0, sample_time,
                          {"abstol": atol, "reltol": rtol, "max_num_steps": 100000})
    u = np.asarray(u, dtype=float)
    p = np.asarray(p, dtype=float)
    N = len(u)
    step = ca.Function("reference_step", [x, q], [integ(x0=x, p=q)["xf"], model.output(x, q[:2], q[2:])])
    X, Y = step.mapaccum("reference_record", N)(np.asarray(x0, float), np.vstack([u.T, np.repeat(p[:, None], N, axis=1)]))
    X = np.asarray(X)
    return SimulationResult(np.arange(N) * sample_time, np.vstack([np.asarray(x0, float), X.T]),
                            np.asarray(Y).T, u, model.state_names)
