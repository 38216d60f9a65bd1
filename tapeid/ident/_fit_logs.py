"""Identification from logs without injection: the time-domain output-error fit of start-up, steady
and other operating runs, and what such data can and cannot identify.

Runs without injected noise carry no frequency response to fit; what they carry is the response of
the plant to the inputs the controller applied. The output-error fit replays the logged inputs
u1, u2 through the one model's RK4 sample (`tapeid.model.Simulator.sample`) and fits the
parameters and each window's initial state to the logged outputs [V, T]:

    V = 1/2 sum_windows sum_k sum_o ((y_o,model[k] - y_o,meas[k]) / sigma_o)^2,

with V as the encoders give it (each reel's angle differenced over the sample before). When every
run is steady the speed's residual is compared as the tape position, its running sum over the
window (`encoder_position`): the encoder's quantisation is white noise on the angle, so differenced
white noise on V, and the loop, excited by its own sensor noise alone, feeds it into the logged
inputs; weighted as white it pulled the lab's sensor lag on steady runs at 0.5 and 2 m/s to twice
its value (`position_windows`). The runs
are cut into windows of `WINDOW_SAMPLES`, each with its own initial state: the plant's speed is
an integrator, so over a long record an open-loop replay drifts with any small error of the
motor parameters, and a window bounds that drift while keeping every sample.

Exact derivatives without a compile per dataset: one CasADi function takes one sample and carries
the forward sensitivities of the state to the fitted parameters and the window's initial state
(through the sample's Jacobians: exact, no finite differences). It depends only on the model's
structure, so it is compiled to C once per structure, with a driver that steps it over the samples
of every window (the windows in parallel), and cached on disk under a key of the code it is built
from, for every dataset, record length and number of runs (`tapeid.ident._logs_chain.SensitivityStep`): a dataset whose
structures are cached builds no expression graph and compiles nothing.

The minimisation is Levenberg-Marquardt on the Gauss-Newton Hessian J^T J (a trial step's cost
replayed without the sensitivities, the bounds by an active set), which is also the Fisher
information with white residuals: the Cramer-Rao bounds come from it with the initial states as
nuisance parameters, and so does the identifiability below. The time-domain residual is
not white (a lag or a drift the model misses, mains hum), so the reported standard error is the
largest of Fisher's, the block sandwich's (blocks of 0.1 and 0.4 s) and the scatter between
windows (`honest_covariance`), and the candidates are kept by the likelihood ratio's threshold in
its Wald form with that error (`present`). A parameter the probe does not identify but the final
fit keeps reports at least its honest error in the probe, where the parameters it cannot be told
from are free (`_with_probe_errors`): in the final fit, with those held, its error is conditional
on them. The cost has more than one minimum along the valley
of the input delay, the amplifier lag and the damping, so each probe is restarted from the
registry's starts of its lags (`restarts`) and keeps the better minimum. A lag is fitted from one RK4 substep up (`lag_floor`):
a shorter one is not replayed and its sensitivities blow up. On such a curved valley the Wald
error (the curvature at the optimum) is too small: the spring's error, and that of a parameter at
or near a bound, is its profile likelihood's where that is larger (`profiled`: held at the
estimate +- two errors, the rest refitted), and a parameter at a bound is not called identifiable
(`bound_verdict`); a delay or lag the runs cannot tell from another is told so, with the run that
separates them (`timing_verdict`).

Where the runs observe each parameter (`observed_at`): the speed its information comes from. The
spring at the dataset's operating speed is called identifiable only when the runs observe it there
(`operating_point_verdict`), to within `tapeid.ident._step_advice.SPRING_AIM` of its value: otherwise
the output says so, gives the spring where they observe it, and names the run that would identify
it (a speed-step or tension-set-point step at that speed: ``tapeid excite --steps``).

The measurement delay (the tension only, V not delayed) is exact as in the `Simulator`: the
measured T at sample k is the tension at the fraction g = 1 - b of sample k - m - 1 for a delay
(m + b) dt, differentiable in b; before a run its tension is the first sample's (steady
pre-history), and in a window inside a run the first tensions, measured before it, are left out.

What these data can identify: the Fisher information of the probe structure (K or the air film,
D, the input and measurement delays, both lags, the torque ratio), fitted with every candidate
free, with the initial states as nuisance. A parameter whose Cramer-Rao bound is not small
against its value (`identifiable_limit`) is named as not identifiable with its bound and the reason (the
runs do not excite it, or it cannot be told from another parameter), held at its neutral value (a
lag absent, no delay) and left out of the fit; so is an identifiable one whose estimate does not
differ from its neutral value (`present`), unless holding it moves a kept parameter beyond
`MOVED` of its probe error (`_moved`): then it is kept, not called identifiable. The bound
selects the model; the output calls a reported parameter identifiable only when two of its
reported errors fit inside the error it promises (`promised_error`, `reported_verdict`).

The spring: a start-up from rest (`START_FRACTION`) passes through the tape at rest, and an air
film that builds with speed (``air_entrainment``) shows as a spring that softens over the run. So
from rest the probe is fitted twice, with the plain spring K and with the air film (the plant
table's K the spring at rest, the film's ``K_eff`` at 5 m/s and 0.28 N and its time constant
fitted), and the film is taken when its likelihood ratio (`film_statistic`) clears the threshold
of the frequency-domain selection (`tapeid.ident._selection.ALPHA`, and the BIC's 2 ln N for its
two parameters) and the runs bound it (`film_weakness`: its parameters' honest errors finite, its
spring's within `RELATIVE_LIMIT`). The film's K_eff is the spring at the operating speed: it is
called identifiable only when that is (`operating_point_verdict`). Without the film the fitted
spring is K. The film's K_eff is seen only once the
film has built (about tau_air after the start-up's transient), where the loop moves the plant with
little more than the fed-back sensor noise: on the lab's Fig. 4 plant two 2 s start-ups and a
steady run bound it to about 9 % (twelve start-ups: 5 %), where the same runs of a plain spring
bound K to 1 %.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from scipy import special

from tapeid.data import Dataset
from tapeid.errors import DatasetError, ParameterError, SolverError
from tapeid.ident._fit_result import PARAMETER_ALIASES, FitResult, display_name, resolve_parameters
from tapeid.ident._logs_chain import SensitivityStep
from tapeid.ident._residuals import whiteness
from tapeid.ident._selection import ALPHA, Adequacy, Trial, resolution
from tapeid.ident._step_advice import SPRING_AIM, step_experiment
from tapeid.model import (
    STATE_NAMES,
    TIME_DOMAIN,
    OperatingPoint,
    PlantParameters,
    delay_parameter,
    effects_seen_by,
    parameter_of,
    parameters_seen_by,
    spring_effect,
    trim,
)

#: Run kinds the time-domain fit reads (``fault`` runs are excluded: their plant is not the plant).
LOG_KINDS: tuple[str, ...] = ("startup", "steady", "other")
#: The Table II values the time-domain fit can be given.
NOMINAL_FITTABLE: tuple[str, ...] = ("K", "D", "beta", "Kt", "J_m")


def fittable() -> tuple[str, ...]:
    """The parameters the time-domain fit can be given: Table II's, and every effect parameter the
    time domain sees (the registry's `EffectParameter.evidence`)."""
    return NOMINAL_FITTABLE + parameters_seen_by(TIME_DOMAIN, own_slots=False)


def candidates() -> tuple[str, ...]:
    """The candidate effects of the time-domain probe: every effect the time domain sees, but the
    air film, which is a probe of its own (`fit_logs`)."""
    return tuple(e for e in effects_seen_by(TIME_DOMAIN) if e != spring_effect())


def probe_value(key: str) -> float | None:
    """The value at which the sensitivity to ``key`` is probed (`EffectParameter.probe`: a lag of
    2 ms, a delay of 1 ms; the sensitivity of the outputs to a lag at 0 vanishes)."""
    return parameter_of(key)[1].probe if "." in key else None


def identifiable_limit(key: str, value: float) -> float:
    """A parameter is identifiable when its Cramer-Rao bound is below this: the parameter's own
    absolute limit (`EffectParameter.identifiable`: a delay [s], the ratio [-]), else
    `RELATIVE_LIMIT` of its value."""
    q = parameter_of(key)[1] if "." in key else None
    return q.identifiable if q is not None and q.identifiable is not None else RELATIVE_LIMIT * abs(value)


def promised_error(key: str, value: float) -> float:
    """The error the output promises for a parameter it calls identifiable: the parameter's own
    absolute limit (`EffectParameter.identifiable`: a delay's 0.5 ms, the ratio's 0.02), a lag's
    `LAG_PROMISE` of its value (a time constant moves the response less than a gain), else
    `PROMISE` of its value. The reported parameter is called identifiable only when two of its
    honest standard errors fit inside it (`reported_verdict`): a value known to 4 % is no 5 %
    answer (the spring at the operating speed keeps the same rule, `SPRING_AIM`)."""
    q = parameter_of(key)[1] if "." in key else None
    if q is not None and q.identifiable is not None:
        return q.identifiable
    return (LAG_PROMISE if is_lag(key) else PROMISE) * abs(value)


#: The relative error promised for a parameter called identifiable (`promised_error`), and for a lag.
PROMISE = 0.05
LAG_PROMISE = 0.15
#: A parameter the final fit keeps takes the probe's error of a parameter held at its neutral value
#: when their estimates correlate beyond this in the probe (`_with_probe_errors`).
LEANS_ON = 0.9
#: A kept parameter moved by more than this many of its probe errors when the others are held
#: leans on them (`_moved`).
MOVED = 2.0
#: The registry's tables at import.
FITTABLE: tuple[str, ...] = fittable()
#: The relative Cramer-Rao bound below which a parameter without a limit of its own is identifiable.
RELATIVE_LIMIT = 0.1
#: Samples per window (2 s at 500 Hz): the model replays a 2 s start-up of the lab within the
#: sensor noise, and fewer windows mean fewer nuisance states and iterations (1 s windows took 3x
#: as long on the lab's start-ups for the same precision); longer runs are cut.
WINDOW_SAMPLES = 1000
#: A run is a start-up from rest when its speed starts below this fraction of the operating speed.
START_FRACTION = 0.1
#: The candidate effects of the time-domain probe (the registry's at import; `candidates`).
CANDIDATES: tuple[str, ...] = candidates()
#: Two parameters whose estimates correlate beyond this cannot be told apart by these runs.
CORRELATED = 0.995
#: Levenberg-Marquardt: iterations, and the decrease of the cost (half a chi-square) that ends them:
#: 1e-3 moves an estimate by a few hundredths of its standard error.
MAX_ITERATIONS = 40
COST_TOL = 1e-3
#: The Levenberg-Marquardt steps of a screened restart (`restarts`).
SCREEN_ITERATIONS = 5
#: The adequacy gate: the tension residual's variance against the noise floor of the tension
#: (from second differences of the logged tension) may exceed 1 by this factor.
ADEQUACY_LIMIT = 1.5
#: The orders of the differences whose smallest noise estimate is the gate's floor (`noise_floor`):
#: the lab with a 1 ms measurement delay, its start-up swinging near the loop's limit, gave
#: 4.6 mN from the second differences, 2.6 mN from the fourth, against the 2.1 mN of the plants
#: whose response is smooth (all three orders agree there within 3 %).
GATE_ORDERS: tuple[int, ...] = (2, 4)
#: The scale [N] of a window's tension sensor offset in the decision vector (`LogsProblem`).
OFFSET_SCALE = 1e-3


@dataclass(frozen=True)
class Identifiability:
    """Whether the runs identify one parameter: its Cramer-Rao bound at the probe, and why not."""

    name: str
    identifiable: bool
    value: float
    crlb: float
    unit: str
    reason: str

    def to_json(self) -> dict:
        return {"name": self.name, "identifiable": bool(self.identifiable),
                "value": float(self.value) if math.isfinite(self.value) else None,
                "crlb": float(self.crlb) if math.isfinite(self.crlb) else None, "unit": self.unit,
                "reason": self.reason}


@dataclass(frozen=True, eq=False)
class Windows:
    """The logged runs cut into windows: inputs with their pre-history for the delay, outputs,
    the radii at each window's start; ``runs`` the files they came from."""

    u: tuple  # per window: (pre + W, 2) inputs, the first `pre` samples before the window
    y: np.ndarray  # (R, W, 2)
    radii: np.ndarray  # (R, 2)
    pre: int
    sample_time: float
    runs: tuple
    from_rest: bool
    at_run_start: tuple = ()  # per window: it starts at its run's first sample (steady pre-history)
    tail: tuple = ()  # per window: its last samples, which the next window (a run's last) holds: not counted
    position: bool = False  # the speed's residual compared as the tape position (`encoder_position`)

    def counted(self) -> np.ndarray:
        """(R, W) True where a sample is counted: each sample of a run once (`windows_of`)."""
        keep = np.ones(self.y.shape[:2], bool)
        for r, k in enumerate(self.tail):
            keep[r, keep.shape[1] - k:] = False
        return keep


def log_runs(dataset: Dataset) -> tuple:
    """The runs of ``dataset`` the time-domain fit reads, or a `DatasetError` saying what is missing."""
    runs = tuple(r for r in dataset.runs if r.kind in LOG_KINDS and r.n_samples >= 50)
    if not runs:
        kinds = ", ".join(f"{r.file.name} ({r.kind}, {r.n_samples} samples)" for r in dataset.runs) or "none"
        raise DatasetError(f"{dataset.path}: no usable run: identification needs noise_injection runs (the "
                           f"frequency response), a [multisine] table, or start-up, steady or other operating "
                           f"runs of at least 50 samples for the time-domain fit; runs present: {kinds}")
    return runs


def windows_of(dataset: Dataset, runs: Sequence, operating_speed: float, window: int = WINDOW_SAMPLES) -> Windows:
    """``runs`` cut into windows of ``window`` samples (a shorter run is one window of its length;
    the last window of a run ends at its last sample, and the samples it shares with the window
    before are counted in it only (`Windows.tail`: counted twice they would double their information
    and shrink the error bars, and left out of the last window instead they would leave its initial
    state to the samples furthest from it, which an open-loop replay drifts away from)); the inputs
    before each window, as long as
    the longest input delay the library allows, carry the delay's pre-history (the run's first
    input before the run)."""
    eps = dataset.plant.thickness
    tau_max = parameter_of(delay_parameter("input"))[1].upper
    pre = math.ceil(tau_max * dataset.sample_rate_hz) + 2
    W = min(window, min(r.n_samples for r in runs))
    us, ys, rs, firsts, tails = [], [], [], [], []
    from_rest = False
    for r in runs:
        y = np.column_stack((r.tape_speed(eps), r.signals["T"]))
        r1, r2 = r.radii(eps)
        if abs(y[0, 0]) < START_FRACTION * max(abs(operating_speed), 1e-9):
            from_rest = True
        u = np.concatenate([np.repeat(r.u[:1], pre, axis=0), r.u])
        starts = list(range(0, r.n_samples - W + 1, W))
        if starts[-1] + W < r.n_samples:
            starts.append(r.n_samples - W)
        for i, k in enumerate(starts):
            tails.append(k + W - starts[i + 1] if i + 1 < len(starts) else 0)
            us.append(u[k:k + pre + W])
            ys.append(y[k:k + W])
            rs.append([r1[k], r2[k]])
            firsts.append(k == 0)
    return Windows(tuple(us), np.stack(ys), np.array(rs), pre, 1.0 / dataset.sample_rate_hz, tuple(runs), from_rest,
                   tuple(firsts), tuple(tails))


def start_state(model, plant: PlantParameters, operating_point: OperatingPoint, p0, radii, speed: float,
                tension: float) -> np.ndarray:
    """The trim at a window's first sample (its radii [m], logged speed [m/s] and tension [N]): the
    start of its initial state (a start-up begins at rest, a steady run at speed); the operating
    point's trim where the logged tension is implausibly low or the model cannot hold that state."""
    tension = tension if tension > 0.05 * operating_point.tension else operating_point.tension
    try:
        return trim(model, plant, OperatingPoint(float(radii[0]), float(radii[1]), float(speed), tension), p0)[0]
    except SolverError:
        return trim(model, plant, operating_point, p0)[0]


def is_lag(key: str) -> bool:
    """A first-order lag's time constant (not a delay, not the air film's slow build-up)."""
    if "." not in key:
        return False
    q = parameter_of(key)[1]
    return q.unit == "s" and key != delay_parameter("input") and key != delay_parameter("output") and q.upper <= 1.0


def lag_floor(sample_time: float, substeps: int) -> float:
    """The shortest lag [s] the replay resolves: one RK4 substep."""
    return sample_time / substeps


class LogsProblem:
    """The output-error problem of one structure on the windows: residuals and their exact Jacobian."""

    def __init__(self, parameters: Sequence[str], effects: Sequence[str], effect_params: Mapping[str, float],
                 plant: PlantParameters, op: OperatingPoint, win: Windows, velocity_average: bool = True,
                 substeps: int = 4, start: Mapping[str, float] | None = None, offsets: bool = False):
        model, fitted, p0, _ = resolve_parameters(list(parameters), list(effects), plant, dict(effect_params),
                                                  start=dict(start or {}))
        self.model, self.fitted, self.p0, self.win = model, tuple(fitted), np.asarray(p0, float), win
        self.names = model.parameter_names
        self.velocity_average = velocity_average
        self.free = [0, 3, 4] + list(range(len(STATE_NAMES), model.n_states))
        x_op, _ = trim(model, plant, op, self.p0)
        self.x_scale = np.where(np.abs(x_op[self.free]) > 1e-12, np.abs(x_op[self.free]), 1.0)
        self.n_theta, self.nxf = len(fitted), len(self.free)
        self.n_dir = self.n_theta + self.nxf
        # ``offsets``: each window's tension sensor offset [N] a nuisance of its own, after its initial
        # state (a drifting sensor: `tension_offsets_needed`); additive on the measured T, so it
        # takes no direction through the replay
        self.offsets = bool(offsets)
        self.nw = self.nxf + int(self.offsets)  # the nuisance parameters of one window
        self.scales = np.array([q.scale for q in fitted])
        # a lag shorter than the RK4 substep is not replayed (h/tau beyond RK4's stability, 2.78, the
        # sensitivities blow up and the Fisher information with them: a spurious lag of 0.2 ms with
        # an error of 0): the time domain fits a lag from one substep up (`lag_floor`)
        self.floor = lag_floor(win.sample_time, substeps)
        self.lower = np.array([max(q.lower, self.floor) if is_lag(q.key) else q.lower
                               for q in fitted]) / self.scales
        self.upper = np.array([q.upper for q in fitted]) / self.scales
        self.step = SensitivityStep.of(model, win.sample_time, substeps, self.n_dir)
        R = len(win.y)
        self.x_base = np.array([start_state(model, plant, op, self.p0, win.radii[r], win.y[r, 0, 0], win.y[r, 0, 1])
                                for r in range(R)])  # (R, nx): the trim at each window's first sample
        self.delay_index = next((i for i, q in enumerate(fitted) if q.is_delay), None)
        tau_max = parameter_of(delay_parameter("output"))[1].upper
        self.masked = math.ceil(tau_max / win.sample_time) + 1  # samples of T left out with a measurement delay

    def states(self, w: np.ndarray) -> np.ndarray:
        """The windows' initial states (R, nx) of the decision vector ``w``."""
        x = self.x_base.copy()
        x[:, self.free] = w[self.n_theta:].reshape(len(x), self.nw)[:, :self.nxf] * self.x_scale
        return x

    def tension_offsets(self, w: np.ndarray) -> np.ndarray:
        """The windows' tension sensor offsets [N] of ``w`` (zeros without ``offsets``)."""
        if not self.offsets:
            return np.zeros(len(self.win.y))
        return w[self.n_theta:].reshape(len(self.win.y), self.nw)[:, self.nxf] * OFFSET_SCALE

    def carried(self, other: LogsProblem, w_other: np.ndarray) -> np.ndarray:
        """The start of this problem with the initial states of ``other``'s solution ``w_other``
        carried over state by state (by name; a state ``other`` lacks starts at its trim)."""
        w = self.start()
        x_other = other.states(w_other)
        x = self.x_base.copy()
        for j, name in enumerate(self.model.state_names):
            if name in other.model.state_names:
                x[:, j] = x_other[:, other.model.state_names.index(name)]
        nuisance = w[self.n_theta:].reshape(len(x), self.nw)
        nuisance[:, :self.nxf] = x[:, self.free] / self.x_scale
        if self.offsets:
            nuisance[:, self.nxf] = other.tension_offsets(w_other) / OFFSET_SCALE
        w[self.n_theta:] = nuisance.ravel()
        inside = np.array([not first for first in self.win.at_run_start], dtype=bool)
        if other.model.output_delay_parameter is not None and self.model.output_delay_parameter is None \
                and inside.any():
            # ``other`` left out the first tensions of a window inside a run (its measurement delay),
            # so the states only they see were free there: a sensor lag's measured tension wandered
            # to -98 N in generator2's step run (5 ms lag, offsets fitted), which this problem, that
            # counts those tensions, replays at a cost of 5e9 against the probe's 2.2e3, and the fit
            # from there ended in another minimum (input delay 4.37 ms, amplifier lag 1.12 ms for 3
            # and 3). In each such window the effect states start at their trim when that replays
            # its samples better, or all its states at their trim (the logged speed and tension).
            effect_states = [i for i, j in enumerate(self.free) if j >= len(STATE_NAMES)]
            trimmed = self.x_base[:, self.free] / self.x_scale
            options = [w]
            for states in (effect_states, list(range(self.nxf))):
                v = w.copy()
                v[self.n_theta:].reshape(len(x), self.nw)[:, states] = trimmed[:, states]
                options.append(v)
            sigma = noise_floor(self.win)
            costs = np.array([np.sum(self.residual(v, sigma, jacobian=False)[0].reshape(len(x), -1) ** 2, axis=1)
                              for v in options])  # (option, window)
            best = np.where(inside, np.argmin(costs, axis=0), 0)
            nuisance = np.stack([v[self.n_theta:].reshape(len(x), self.nw) for v in options])
            w[self.n_theta:] = nuisance[best, np.arange(len(x))].ravel()
        return w

    def start(self) -> np.ndarray:
        theta = np.array([q.start / q.scale for q in self.fitted])
        x0 = np.array([self.x_base[r][self.free] / self.x_scale for r in range(len(self.win.y))])
        if self.offsets:
            x0 = np.column_stack([x0, np.zeros(len(x0))])
        return np.concatenate([theta, x0.ravel()])

    def parameter_vector(self, w: np.ndarray) -> np.ndarray:
        p = self.p0.copy()
        for i, q in enumerate(self.fitted):
            p[self.names.index(q.key)] = w[i] * self.scales[i]
        return p

    def simulate(self, w: np.ndarray, sensitivities: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Model outputs (R, W, 2) and their derivatives (R, W, 2, n_dir) with respect to
        [theta (scaled), the window's own initial state (scaled)] (None without ``sensitivities``)."""
        win, model = self.win, self.model
        R, W, _ = win.y.shape
        nx, nt, nd, dt = model.n_states, self.n_theta, self.n_dir, win.sample_time
        p = self.parameter_vector(w)
        tau = model.input_delay(p)
        m = math.floor(tau / dt + 1e-12)
        frac = tau / dt - m
        if m + 1 > win.pre:
            raise ParameterError(f"input delay {tau * 1e3:.3g} ms exceeds the {win.pre} samples of pre-history")
        # the measurement delay tau_m = (m_out + b) dt: T measured at k is the tension at the fraction
        # g = 1 - b of sample k - m_out - 1 (`tapeid.model._simulate`), continuous in b
        tau_m = model.output_delay(p)
        m_out = math.floor(tau_m / dt + 1e-12)
        g = 1.0 - (tau_m / dt - m_out)
        dP = np.zeros((len(p), nd))
        dfr, dg = np.zeros(nd), np.zeros(nd)
        for i, q in enumerate(self.fitted):
            dP[self.names.index(q.key), i] = self.scales[i]
            if i == self.delay_index:
                dfr[i] = self.scales[i] / dt
            if q.key == model.output_delay_parameter:
                dg[i] = -self.scales[i] / dt
        x0 = self.states(w)  # (R, nx)
        S0 = np.zeros((R, nx, nd))
        for j, f in enumerate(self.free):
            S0[:, f, nt + j] = self.x_scale[j]
        u = np.stack(win.u)  # (R, pre + W, 2)
        first = win.pre - m  # u[first + k] is the input of sample k, delayed by m whole samples
        xn, Y, tg, sn, dY, dtg = self.step.run(x0, S0, u[:, first - 1:first - 1 + W], u[:, first:first + W], p, dP,
                                               frac, dfr, g, dg, sensitivities)
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(tg))
                and (not sensitivities or np.all(np.isfinite(dY)) and np.all(np.isfinite(dtg)))):
            raise SolverError("the replay of the logged inputs diverged (non-finite output)", "diverged")
        Y, dY = Y.copy(), (dY.copy() if sensitivities else None)
        if model.output_delay_parameter is not None:
            # shifted by m_out + 1 samples; before that the tension of the first sample (a run's
            # steady pre-history; masked in the residual for a window inside a run)
            k0 = min(m_out + 1, W)
            Y[:, k0:, 1] = tg[:, :W - k0]
            Y[:, :k0, 1] = Y[:, :1, 1]
            if sensitivities:
                dY[:, k0:, 1] = dtg[:, :W - k0]
                dY[:, :k0, 1] = dY[:, :1, 1]
        if self.velocity_average:
            # eq. (10) with each reel's velocity the angle differenced over the sample before; before
            # the window the reels turned at their initial velocities
            keep = [1, 2, 5, 6]  # r1, r2, theta1, theta2 at the sample times 0..W-1
            xs = np.concatenate([x0[:, None, keep], xn[:, :W - 1, keep]], axis=1)  # (R, W, 4)
            d_theta = np.concatenate([x0[:, None, 3:5] * dt, np.diff(xs[:, :, 2:4], axis=1)], axis=1)  # (R, W, 2)
            Y[:, :, 0] = np.sum(xs[:, :, 0:2] * d_theta, axis=2) / (2 * dt)
            if sensitivities:
                ss = np.concatenate([S0[:, None, keep], sn[:, :W - 1, keep]], axis=1)  # (R, W, 4, nd)
                ds = np.concatenate([S0[:, None, 3:5] * dt, np.diff(ss[:, :, 2:4], axis=1)], axis=1)
                dY[:, :, 0, :] = np.sum(ss[:, :, 0:2] * d_theta[..., None] + xs[:, :, 0:2, None] * ds,
                                        axis=2) / (2 * dt)
        if self.offsets:
            Y[:, :, 1] += self.tension_offsets(w)[:, None]
            if sensitivities:
                column = np.zeros((R, W, 2, 1))
                column[:, :, 1, 0] = OFFSET_SCALE
                dY = np.concatenate([dY, column], axis=3)
        return Y, dY

    def weights(self) -> np.ndarray:
        """(R, W, 2) 1 where a sample's output is counted in the residual, else 0: a sample the
        window before holds (`Windows.skip`), and with a measurement delay the first tensions of a
        window inside a run (measured before it starts, not simulated)."""
        weight = np.repeat(self.win.counted()[:, :, None], 2, axis=2).astype(float)
        if self.model.output_delay_parameter is not None:
            for r, first in enumerate(self.win.at_run_start):
                if not first:
                    weight[r, :self.masked, 1] = 0.0
        return weight

    def residual(self, w: np.ndarray, sigma: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Weighted residual e (R*W*2,) and its Jacobian (R*W*2, n_theta + R*nw), window-sparse
        (None without ``jacobian``: the replay without sensitivities, for a trial step's cost).
        With the windows' ``position`` the speed's residual is compared as the tape position
        (`encoder_position`): ``sigma[0]`` is then the position's noise [m], else the speed's [m/s];
        ``sigma[1]`` the tension's [N]."""
        Y, dY = self.simulate(w, jacobian)
        R, W, _ = Y.shape
        weight = self.weights()
        d = (Y - self.win.y) * weight
        if self.win.position:
            d[:, :, 0] = encoder_position(d[:, :, 0], weight[:, :, 0], self.win.sample_time)
        e = (d / sigma).ravel()
        if not jacobian:
            return e, None
        J = np.zeros((R, W, 2, self.n_theta + R * self.nw))
        dYw = dY * weight[..., None]
        if self.win.position:
            # the same linear map on each column of the Jacobian: exact
            dYw[:, :, 0, :] = encoder_position(dYw[:, :, 0, :], weight[:, :, 0], self.win.sample_time)
        dYw = dYw / sigma[None, None, :, None]
        J[..., :self.n_theta] = dYw[..., :self.n_theta]
        for r in range(R):
            c = self.n_theta + r * self.nw
            J[r, :, :, c:c + self.nw] = dYw[r, :, :, self.n_theta:]
        return e, J.reshape(R * W * 2, -1)

    def gram(self, J: np.ndarray, e: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """J^T J and J^T e of the window-sparse Jacobian ``J`` (`residual`), block by block: the
        parameters' columns against each other and against each window's own states, each
        window's states against themselves (a product of the whole J spends its time on zeros,
        and on a busy machine the BLAS threads of a large product wait on each other)."""
        nt, nxf, R = self.n_theta, self.nw, len(self.win.y)
        Jr = J.reshape(R, -1, J.shape[1])
        A = Jr[:, :, :nt]
        B = np.stack([Jr[r, :, nt + r * nxf:nt + (r + 1) * nxf] for r in range(R)])
        H = np.zeros((J.shape[1], J.shape[1]))
        H[:nt, :nt] = np.einsum("rmi,rmj->ij", A, A)
        AB, BB = np.einsum("rmi,rmj->rij", A, B), np.einsum("rmi,rmj->rij", B, B)
        for r in range(R):
            c = slice(nt + r * nxf, nt + (r + 1) * nxf)
            H[:nt, c], H[c, :nt], H[c, c] = AB[r], AB[r].T, BB[r]
        if e is None:
            return H, None
        er = e.reshape(R, -1)
        g = np.concatenate([np.einsum("rmi,rm->i", A, er), np.einsum("rmi,rm->ri", B, er).ravel()])
        return H, g

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_theta + len(self.win.y) * self.nw
        lo, hi = -np.inf * np.ones(n), np.inf * np.ones(n)
        lo[:self.n_theta], hi[:self.n_theta] = self.lower, self.upper
        return lo, hi


@dataclass(frozen=True, eq=False)
class LogsSolution:
    w: np.ndarray
    cost: float
    status: str
    iterations: int
    sigma: np.ndarray
    jacobian: np.ndarray
    residual: np.ndarray


def levenberg_marquardt(problem: LogsProblem, w0: np.ndarray, sigma: np.ndarray,
                        max_iter: int = MAX_ITERATIONS,
                        start: tuple[np.ndarray, np.ndarray] | None = None) -> LogsSolution:
    """Minimise 1/2 |e(w)|^2 within the bounds of the fitted parameters; ``start`` the residual
    and Jacobian at ``w0`` when known.

    A parameter at a bound that the gradient pushes outwards is held there for the step (the
    active set: a step clipped at the bound instead would leave the others a step meant for a
    move they do not get, and the iterations crawl). The iterations end when the Gauss-Newton
    step's predicted decrease of the cost is below `COST_TOL` (the estimates within a few
    hundredths of their errors of the minimum), or when no step lowers the cost. A trial step
    whose cost may not fall is replayed without the sensitivities (a fifth of the work) and
    only an accepted one with them.
    """
    lo, hi = problem.bounds()
    w = np.clip(w0, lo, hi)
    e, J = start if start is not None else problem.residual(w, sigma)
    cost = 0.5 * float(e @ e)
    lam, status, it = 1e-3, "Maximum_Iterations_Exceeded", 0
    hopeful = True  # the last iteration's first trial was taken: try the next one with sensitivities
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned after the loop)
        H, g = problem.gram(J, e)
        d = np.maximum(np.diag(H), 1e-12 * max(float(np.max(np.diag(H))), 1e-300))
        free = ~(((w <= lo) & (g > 0)) | ((w >= hi) & (g < 0)))
        Hf, gf, df = H[np.ix_(free, free)], g[free], d[free]
        # the Gauss-Newton step (undamped but for rounding): its predicted decrease ends the iterations
        gn = np.linalg.lstsq(Hf + 1e-12 * np.diag(df), -gf, rcond=None)[0]
        if -(gf @ gn + 0.5 * gn @ Hf @ gn) < COST_TOL:
            status = "Converged"
            it -= 1
            break
        improved = False
        for attempt in range(12):
            step = np.zeros_like(w)
            step[free] = np.linalg.solve(Hf + lam * np.diag(df), -gf)
            w_new = np.clip(w + step, lo, hi)
            with_jacobian = hopeful and attempt == 0
            try:
                e_new, J_new = problem.residual(w_new, sigma, with_jacobian)
                cost_new = 0.5 * float(e_new @ e_new)
            except SolverError:
                cost_new = math.inf
            if cost_new < cost:
                improved = True
                hopeful = attempt == 0
                break
            hopeful = False
            lam *= 10.0
        if not improved:
            status = "Converged"  # no step lowers the cost: a (bounded) minimum to machine precision
            break
        if J_new is None:
            e_new, J_new = problem.residual(w_new, sigma)
        moved = float(np.max(np.abs(w_new - w)))
        w, e, J, cost = w_new, e_new, J_new, 0.5 * float(e_new @ e_new)
        lam = max(lam / 10.0, 1e-9)
        if moved < 1e-8:
            status = "Converged"
            break
    return LogsSolution(w, cost, status, it, sigma, J, e)


def encoder_position(v: np.ndarray, counted: np.ndarray, sample_time: float) -> np.ndarray:
    """The tape position [m] of a tape-speed residual ``v`` [m/s] (R, W), or of its Jacobian
    (R, W, n), over each window: its running sum times the sample time ``sample_time`` [s] over the
    ``counted`` samples (R, W; 1 counted, 0 not: a prefix of the window), whitened against the
    window's unknown starting count.

    Why the position: V is each reel's encoder angle differenced over one sample (eq. (10), section
    II-A: 4096 counts per revolution; generator2 2048), so the angle's quantisation, white, reaches
    V differenced: V's residual at the truth is lag-1 autocorrelated near -0.5 (-0.45 on the lab's
    steady runs at 0.5 and 2 m/s, L-steady2-lags; the tension's 0.006; -0.4 to -0.5 on every window
    of the lab's and generator2's runs, start-ups too), which a fit that weights V as white reads as
    signal: there the sensor lag came out 12.1 +- 0.5 ms against 6, the wrong lag's likelihood
    better by 62 on 2000 samples, all of it in V. The running sum is the angle's quantisation
    error q_k less that of the count before the window, q_-1: white but for that common term, so
    over the n counted samples the position error has the covariance sigma_q^2 (I + 1 1^T), whose
    inverse square root is I - (1 - 1/sqrt(n + 1)) 1 1^T / n: the running sum less that share of its
    mean is white (exact, and linear: the Jacobian's columns take the same map)."""
    c = counted.reshape(counted.shape + (1,) * (v.ndim - 2))
    p = np.cumsum(v * c, axis=1) * sample_time * c
    n = np.maximum(np.sum(counted, axis=1), 1.0).reshape((-1,) + (1,) * (v.ndim - 1))
    share = 1.0 - 1.0 / np.sqrt(n + 1.0)
    return p - share * np.sum(p, axis=1, keepdims=True) / n * c


def noise_floor(win: Windows, orders: Sequence[int] = (2,)) -> np.ndarray:
    """Standard deviation of white noise on each output as the residual compares it (with the
    windows' ``position`` the tape position [m], the logged speed's running sum: `encoder_position`)
    from its differences of each of ``orders`` (robust: the median absolute deviation; white
    noise's n-th difference has the variance C(2n, n) sigma^2), the smallest: a smooth response
    hardly reaches the second differences at 500 Hz, and a response that swings fast (the loop near
    its limit) less the higher ones. The position's floor from its second differences is the
    speed's from its second differences times dt sqrt(3/10), as for white noise on the angle
    differenced (C(4, 2) / C(6, 3)): within 7 % on the lab's runs and generator2's."""
    y = win.y.copy()
    if win.position:
        y[:, :, 0] = np.cumsum(y[:, :, 0], axis=1) * win.sample_time
    floors = []
    for n in orders:
        d = np.diff(y, n=n, axis=1).reshape(-1, 2)
        mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
        floors.append(1.4826 * mad / math.sqrt(special.comb(2 * n, n)))
    return np.maximum(np.min(floors, axis=0), 1e-12)


def fit_structure(problem: LogsProblem, sigma0: np.ndarray, w0: np.ndarray | None = None) -> LogsSolution:
    """Two passes: weighted by ``sigma0``, then by the residual noise of the first pass (which
    starts from the first's residual and Jacobian, reweighted: no replay)."""
    first = levenberg_marquardt(problem, problem.start() if w0 is None else w0, sigma0)
    R, W, _ = problem.win.y.shape
    r = (first.residual.reshape(R * W, 2)) * sigma0
    n = np.maximum(problem.weights().reshape(R * W, 2).sum(axis=0), 1.0)  # the samples counted
    sigma = np.maximum(np.sqrt(np.sum(r ** 2, axis=0) / n), 1e-12)
    rows = np.tile(sigma0 / sigma, R * W)
    return levenberg_marquardt(problem, first.w, sigma, start=(first.residual * rows, first.jacobian * rows[:, None]))


def restarts(problem: LogsProblem, sol: LogsSolution, iterations: int = SCREEN_ITERATIONS) -> LogsSolution:
    """``sol``, or a better minimum reached from the registry's starts of a fitted parameter.

    The cost is multimodal along the valley of the input delay, the amplifier lag and the damping:
    on the lab's plant with a 1 ms measurement delay (`benchmarks/bench_logs_set.py`, meas-delay)
    the fit from every start ended at an input delay of 2.13 ms, the damping +12 and the amplifier
    lag -11 of their errors off, while the minimum at the truth was a likelihood ratio of 48 better
    behind a ridge (the input delay held on a grid around the estimate, the others refitted, did
    not cross it). So each fitted parameter with starts of its own (`EffectParameter.starts`, a
    lag's typical value) is moved to each of them from ``sol`` (the others and the initial states
    at ``sol``), the fit screened by ``iterations`` Levenberg-Marquardt steps, and run to
    convergence from the best screen when that beats ``sol``."""
    best, best_w = sol.cost, None
    for i, q in enumerate(problem.fitted):
        starts = parameter_of(q.key)[1].starts if "." in q.key else ()
        for value in starts:
            v = value / problem.scales[i]
            if not problem.lower[i] <= v <= problem.upper[i] or abs(value - sol.w[i] * problem.scales[i]) \
                    <= resolution(q.key):
                continue
            w0 = sol.w.copy()
            w0[i] = v
            try:
                trial = levenberg_marquardt(problem, w0, sol.sigma, max_iter=iterations)
            except SolverError:
                continue
            if trial.cost < best - COST_TOL:
                best, best_w = trial.cost, trial.w
    if best_w is None:
        return sol
    better = levenberg_marquardt(problem, best_w, sol.sigma)
    return better if better.cost < sol.cost else sol


def partial_inverse(F: np.ndarray) -> np.ndarray:
    """F^-1 of a Fisher information, with an infinite variance only on the directions that take
    part in its null space (`tapeid.ident._engine.inverse_fisher` makes every variance infinite
    when one direction is lost: one nuisance state the runs do not see would leave no error bar)."""
    d = np.sqrt(np.maximum(np.diag(F), 1e-300))
    Fn = F / np.outer(d, d)
    if not np.all(np.isfinite(Fn)):
        return np.full_like(F, np.inf)
    lam, V = np.linalg.eigh(Fn)
    lost = lam < 1e-12 * max(float(lam[-1]), 1e-300)
    if not lost.any():
        return np.linalg.inv(Fn) / np.outer(d, d)
    keep = ~lost
    cov = (V[:, keep] / lam[keep]) @ V[:, keep].T / np.outer(d, d)
    in_null = np.sum(V[:, lost] ** 2, axis=1) > 1e-6
    cov[in_null, :] = np.inf
    cov[:, in_null] = np.inf
    return cov


@dataclass(frozen=True, eq=False)
class HonestCovariance:
    """The fitted parameters' errors [scaled units] three ways, and the one reported (the largest).

    ``fisher``: J^T J with white residuals (the Cramer-Rao bound); ``sandwich``: the block sandwich
    H^-1 (sum_b g_b g_b^T) H^-1 over blocks of `SANDWICH_BLOCKS_S` (g_b the block's score J_b^T e_b),
    which holds when the residual is coloured (a lag or a drift the model misses, mains hum; the
    time-domain residual is never white); ``windows``: the same with each window a block, the
    linearised jackknife over windows (the scatter between them; NaN below `MIN_WINDOWS_SCATTER`).
    ``se`` the largest of the three for each parameter, ``covariance`` Fisher's correlations at it.
    """

    fisher: np.ndarray
    se_fisher: np.ndarray
    se_sandwich: np.ndarray
    se_windows: np.ndarray
    se: np.ndarray
    covariance: np.ndarray


#: Block lengths [s] of the block sandwich: a residual correlated over less than a block is
#: covered; the largest of the two is reported (0.4 s: five blocks in a 2 s window).
SANDWICH_BLOCKS_S = (0.1, 0.4)
#: Windows needed for their scatter to be a standard error of its own.
MIN_WINDOWS_SCATTER = 4


def honest_covariance(sol: LogsSolution, n_theta: int, win: Windows, H: np.ndarray | None = None) -> HonestCovariance:
    """`HonestCovariance` of ``sol``: Fisher, the block sandwich and the scatter between windows;
    ``H`` J^T J when known (`LogsProblem.gram`)."""
    J, e = sol.jacobian, sol.residual
    R, W, _ = win.y.shape
    n = J.shape[1]
    H_inv = partial_inverse(J.T @ J if H is None else H)
    fisher = H_inv[:n_theta, :n_theta]
    with np.errstate(invalid="ignore"):
        se_f = np.sqrt(np.where(np.isfinite(np.diag(fisher)), np.maximum(np.diag(fisher), 0.0), np.inf))
    # each sample's score, summed over the two outputs
    score = (J * e[:, None]).reshape(R, W, 2, n).sum(axis=2)  # (R, W, n)
    # the sandwich only on the identified directions (an unbounded one stays unbounded)
    H_fin = np.where(np.isfinite(H_inv), H_inv, 0.0)

    def sandwich(blocks: np.ndarray) -> np.ndarray:
        G = len(blocks)
        B = blocks.T @ blocks * (G / max(G - 1, 1))  # the small-sample factor of the cluster sandwich
        var = np.diag(H_fin @ B @ H_fin)[:n_theta]
        return np.where(np.isfinite(se_f), np.sqrt(np.maximum(var, 0.0)), np.inf)

    se_s = np.zeros(n_theta)
    for block_s in SANDWICH_BLOCKS_S:
        L = max(1, min(W, int(round(block_s / win.sample_time))))
        starts = np.arange(0, W, L)
        se_s = np.maximum(se_s, sandwich(np.add.reduceat(score, starts, axis=1).reshape(-1, n)))
    se_w = sandwich(score.sum(axis=1)) if R >= MIN_WINDOWS_SCATTER else np.full(n_theta, np.nan)
    se = np.fmax(np.maximum(se_f, se_s), se_w)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = fisher / np.outer(se_f, se_f)
    # an unbounded parameter: infinite variance, no covariance with the others (not 0 x inf)
    finite = np.where(np.isfinite(se), se, 0.0)
    cov = np.where(np.isfinite(corr), corr, 0.0) * np.outer(finite, finite)
    cov[np.diag_indices(n_theta)] = se ** 2
    return HonestCovariance(fisher, se_f, se_s, se_w, se, cov)


#: The profile likelihood (`profile_error`): a parameter is held at its estimate +- this many of its
#: reported errors, the rest refitted; a 2 Delta below this many squared says the valley curves.
PROFILE_STEP = 2.0
#: A kept parameter within this many of its reported errors of a bound of its fit is profiled: its
#: Wald error there is one-sided (G-lags-start: D at its bound 0.02 +- 0.37 against the truth 2).
NEAR_BOUND = 1.0
#: Holds of one side of a profile (`profile_error`), and the widening of its error below which the
#: side is settled (a quadratic valley: 1).
PROFILE_ROUNDS = 3
PROFILE_SETTLED = 1.1


@dataclass(frozen=True)
class Profile:
    """The profile likelihood of one parameter at its estimate +- `PROFILE_STEP` reported errors.

    ``held`` the values held [physical units] and ``two_delta`` 2 (cost - the optimum's cost) at
    each, the others and the initial states refitted; ``inflation`` the reported error over
    Fisher's (the residual's colour); ``se`` the profile error [physical units]: the larger over the
    sides of inflation |held - value| / sqrt(2 Delta), NaN when no side was refitted.
    """

    key: str
    value: float
    se_reported: float
    held: tuple
    two_delta: tuple
    inflation: float
    se: float

    @property
    def widens(self) -> bool:
        """The profile error is larger than the reported one by more than `PROFILE_SETTLED` (the
        valley curves within two errors; less is the fit's own tolerance, its optimum a few
        hundredths of an error off, which tilts the two sides' 2 Delta by a few %)."""
        return math.isfinite(self.se) and self.se > PROFILE_SETTLED * self.se_reported


def profile_error(problem: LogsProblem, sol: LogsSolution, i: int, se: float, se_fisher: float) -> Profile:
    """`Profile` of the fitted parameter ``i`` of ``sol`` with its reported error ``se`` and Fisher's
    ``se_fisher`` [physical units].

    The Wald error se is the curvature at the optimum: on a curved valley (G-lags-start, the input
    delay and the amplifier lag correlated at -1.000, the spring's profile flat and bimodal) it
    is not what the data allow. So the parameter is held at its estimate +- `PROFILE_STEP` se
    (within its bounds: one side only at a bound), the others and the initial states refitted by
    `levenberg_marquardt` (exact Jacobians) from the linearised profile path (the others moved by
    their regression on it, Fisher's), then `restarts` where the side settles (the valley's other
    minima); 2 Delta there is a chi-square(1) in white units. On a quadratic valley 2 Delta = (2 se / se_fisher)^2, so
    the side's profile error c |Delta theta| / sqrt(2 Delta), c = se / se_fisher (the residual's
    colour, which the white cost does not count), equals se. A side whose error comes out larger
    is held again at two of its new errors (`PROFILE_ROUNDS` in all, while it widens by more than
    `PROFILE_SETTLED`): the error then is a quarter of the profile interval where 2 Delta reaches
    4 c^2 (the last hold's), on the side where the valley is flattest (the larger side is taken),
    and at most half the parameter's range in the fit."""
    scale = problem.scales[i]
    inflation = max(se / se_fisher, 1.0) if math.isfinite(se_fisher) and se_fisher > 0 else 1.0
    # the linearised profile path: d w / d w_i along the valley, from the whole Fisher inverse
    cov = partial_inverse(problem.gram(sol.jacobian)[0])
    path = cov[:, i] / cov[i, i] if np.all(np.isfinite(cov[:, i])) and cov[i, i] > 0 else np.eye(len(sol.w))[i]
    lo, hi = problem.bounds()
    held_problem = copy.copy(problem)
    held, two_delta, widest = [], [], math.nan
    for sign in (-1.0, 1.0):
        side_se, w_from, last = se, sol.w, math.nan  # last: the side's error from its last hold
        for _ in range(PROFILE_ROUNDS):
            v = float(np.clip(sol.w[i] + sign * PROFILE_STEP * side_se / scale, problem.lower[i], problem.upper[i]))
            if abs(v - w_from[i]) <= 1e-9 * max(abs(sol.w[i]), 1.0):
                break  # at the bound on this side: nothing (further) to hold
            held_problem.lower, held_problem.upper = problem.lower.copy(), problem.upper.copy()
            held_problem.lower[i] = held_problem.upper[i] = v
            w0 = np.clip(w_from + (v - w_from[i]) * path, lo, hi)
            w0[i] = v
            try:
                fit = levenberg_marquardt(held_problem, w0, sol.sigma)
                new = _side_error(fit, sol, v, i, scale, inflation)
                if new <= PROFILE_SETTLED * side_se:
                    # the side looks settled: another minimum of the valley there would widen it
                    # (a side that widens is held further out anyway, its restarts then)
                    fit = restarts(held_problem, fit)
                    new = _side_error(fit, sol, v, i, scale, inflation)
            except SolverError:
                break  # the replay diverged there: no evidence from this side
            held.append(v * scale)
            two_delta.append(2.0 * (fit.cost - sol.cost))
            last = new
            if new <= PROFILE_SETTLED * side_se:
                break
            side_se, w_from = new, fit.w
        if math.isfinite(last):
            widest = last if not math.isfinite(widest) else max(widest, last)
    # a profile flat to the bound: the runs do not bound it within its range, whose half is the most
    # an error can say (L-steady2-lags: a measurement delay of 3.2 ms, flat from 0 to 20 ms)
    widest = min(widest, 0.5 * (problem.upper[i] - problem.lower[i]) * scale)
    return Profile(problem.fitted[i].key, float(sol.w[i] * scale), float(se), tuple(held), tuple(two_delta),
                   float(inflation), float(widest))


def _side_error(fit: LogsSolution, sol: LogsSolution, v: float, i: int, scale: float, inflation: float) -> float:
    """The profile error [physical units] of one side: ``fit`` with parameter ``i`` held at ``v``
    [scaled] against the optimum ``sol``. A side no worse than the optimum: the data do not bound it
    within the step, and the error is at least the step over the smallest 2 Delta the fit resolves
    (its cost tolerance)."""
    return inflation * abs(v - sol.w[i]) * scale / math.sqrt(max(2.0 * (fit.cost - sol.cost), 2.0 * COST_TOL))


def profiled(problem: LogsProblem, sol: LogsSolution, result: FitResult, keys: Sequence[str],
             spring_keys: Sequence[str]) -> tuple[FitResult, dict[str, Profile]]:
    """``result`` (fitted in the order of ``keys``) with the error of the spring (``spring_keys``)
    and of each parameter within `NEAR_BOUND` reported errors of a bound widened to its profile
    error (`profile_error`) where that is larger; the profiles by key."""
    se = np.array(result.se, dtype=float)
    se_fisher = np.asarray(result.se_fisher if result.se_fisher is not None else result.se, dtype=float)
    index = {q.key: j for j, q in enumerate(problem.fitted)}
    profiles = {}
    for n, k in enumerate(keys):
        q, v, s = problem.fitted[index[k]], float(result.values[n]), float(se[n])
        if not (math.isfinite(s) and s > 0):
            continue  # no error to widen: the verdict says so (`fit_logs`)
        j = index[k]
        near = min(v - problem.lower[j] * q.scale, problem.upper[j] * q.scale - v) <= NEAR_BOUND * s
        if k not in spring_keys and not near:
            continue
        p = profile_error(problem, sol, j, s, float(se_fisher[n]))
        profiles[k] = p
        if p.widens:
            se[n] = p.se
    return _with_errors(result, se), profiles


def _with_errors(result: FitResult, se: np.ndarray) -> FitResult:
    """``result`` with the standard errors ``se``, the covariance scaled to keep its correlations."""
    if np.array_equal(se, result.se):
        return result
    old = np.asarray(result.se, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where((old > 0) & np.isfinite(old), se / old, 1.0)
    cov = np.asarray(result.covariance, dtype=float) * np.outer(scale, scale)
    cov[np.diag_indices(len(se))] = se ** 2
    return dataclasses.replace(result, se=se, covariance=cov)


@dataclass(frozen=True, eq=False)
class LogsFit:
    """What `fit_logs` produced: the fit, the identifiability of each probed parameter, the adequacy."""

    fit: FitResult
    identifiability: tuple
    adequacy: Adequacy
    structure: tuple
    windows: int
    runs: tuple
    trials: tuple = ()
    observed: Mapping = dataclasses.field(default_factory=dict)  # parameter name -> `Observed`


#: The runs observe the spring at the operating speed when at least this share of its information
#: (`observed_at`) comes from samples within `SPEED_BAND` of that speed.
OPERATING_SHARE = 0.5
#: Relative band of speeds around the operating speed counted as "at the operating speed".
SPEED_BAND = 0.1


@dataclass(frozen=True)
class Observed:
    """Where the runs observe one parameter: the speed [m/s] its information comes from (the
    samples' |V| weighted by their share of its Fisher information, the other parameters and the
    initial states profiled out), the share from the operating speed (within `SPEED_BAND`) and the
    share from the tape at rest (|V| below `START_FRACTION` of it)."""

    speed: float
    share_at_operating_speed: float
    share_at_rest: float

    def to_json(self) -> dict:
        return {"speed_m_s": float(self.speed), "share_at_operating_speed": float(self.share_at_operating_speed),
                "share_at_rest": float(self.share_at_rest)}


def observed_at(sol: LogsSolution, problem: LogsProblem, op: OperatingPoint) -> dict[str, Observed]:
    """`Observed` of each fitted parameter of ``sol``: its Jacobian column less its projection on
    every other column (what only this parameter explains), squared per sample, as the weight."""
    J = sol.jacobian
    H = problem.gram(J)[0]
    R, W, _ = problem.win.y.shape
    speed = np.abs(problem.win.y[:, :, 0])  # (R, W) the logged tape speed
    v_op = max(abs(op.speed), 1e-9)
    out = {}
    for i, q in enumerate(problem.fitted):
        # the least-squares projection on the other columns, by their normal equations
        others = np.delete(np.arange(J.shape[1]), i)
        coef, *_ = np.linalg.lstsq(H[np.ix_(others, others)], H[others, i], rcond=None)
        own = (J[:, i] - J[:, others] @ coef).reshape(R, W, 2)
        info = np.sum(own ** 2, axis=2)
        total = float(np.sum(info))
        if not (math.isfinite(total) and total > 0):
            continue
        out[q.name] = Observed(float(np.sum(info * speed) / total),
                               float(np.sum(info[np.abs(speed - v_op) <= SPEED_BAND * v_op]) / total),
                               float(np.sum(info[speed < START_FRACTION * v_op]) / total))
    return out


def operating_point_verdict(name: str, observed: Observed, value: float, se: float, op: OperatingPoint,
                            film: bool) -> Identifiability | None:
    """The spring at the dataset's operating speed: identifiable only when the runs observe the tape
    there (`OPERATING_SHARE` of the spring's information) and bound it to `SPRING_AIM` of its value
    (None: identified); otherwise what they do identify (the spring at the speed they observe it,
    or how loosely) and the experiment that would identify it (`step_experiment`)."""
    what = "the air film's K_eff" if film else "K"
    if observed.share_at_operating_speed >= OPERATING_SHARE:
        if math.isfinite(se) and se <= SPRING_AIM * abs(value):
            return None
        # observed there, but too loosely for an answer (`tapeid.ident._step_advice`)
        return Identifiability(f"K_eff at {op.speed:g} m/s", False, value, se, "N/m",
                               f"{what} = {value:.4g} +- {se:.2g} N/m is seen at {observed.speed:.3g} m/s, but its "
                               f"error is {100 * se / max(abs(value), 1e-300):.3g} % of its value, above the "
                               f"{100 * SPRING_AIM:g} % that puts a 5 % answer at two standard errors: not "
                               f"identifiable to 5 % from these runs; {step_experiment(op)}")
    at = (f"{what} = {value:.4g} +- {se:.2g} N/m is the spring at {observed.speed:.3g} m/s where these runs observe it "
          f"({100 * (1 - observed.share_at_operating_speed):.0f} % of its information away from {op.speed:g} m/s"
          + (f", {100 * observed.share_at_rest:.0f} % from the tape at rest in the start-ups" if observed.share_at_rest
             >= 0.05 else "") + ")")
    return Identifiability(f"K_eff at {op.speed:g} m/s", False, value, se, "N/m",
                           at
                           + ("; the film's law carries it to the operating speed, an extrapolation" if film else
                              "; with an air film the spring softens with speed, so K there need not be K_eff at "
                              "the operating speed")
                           + f"; {step_experiment(op)}")


def _neutral_value(key: str) -> float:
    """The value of ``key`` that stands for no effect (`present`)."""
    q = parameter_of(key)[1] if "." in key else None
    if q is None or q.neutral is None:
        return math.nan
    return q.neutral if q.lower <= q.neutral <= q.upper else 0.0


def _neutral(key: str) -> str:
    q = parameter_of(key)[1] if "." in key else None
    return q.absent if q is not None and q.absent and q.neutral is not None else "the plant table's value"


def present(verdict: Identifiability, key: str, se: float | None = None, n_samples: int = 0) -> bool:
    """The effect an identifiable candidate stands for is there: its estimate differs from its
    neutral value (no delay, no lag, equal torque constants; a lag's neutral 1 us as 0) by more
    than the model's resolution (`tapeid.ident._selection.resolution`) and by the likelihood
    ratio's threshold of the frequency-domain selection (chi-square(1) at `ALPHA`, and the BIC's
    ln N) in its Wald form with the honest variance ``se`` (`honest_covariance`: the residual's
    colour, not white noise, sets it; default the Cramer-Rao bound): ((value - neutral) / se)^2.
    An error that is 0 or unbounded is no evidence: the effect is not kept."""
    q = parameter_of(key)[1]
    neutral = q.neutral if q.lower <= q.neutral <= q.upper else 0.0
    se = verdict.crlb if se is None else se
    if not (math.isfinite(se) and se > 0):
        return False
    threshold = max(float(special.chdtri(1, ALPHA)), math.log(max(n_samples, 1)))
    return abs(verdict.value - neutral) > max(math.sqrt(threshold) * se, resolution(key))


def judge(keys: Sequence[str], values: np.ndarray, cov: np.ndarray, units: Sequence[str],
          always: Sequence[str] = ()) -> list[Identifiability]:
    """Identifiable or not, for each parameter, from its Cramer-Rao bound and its correlations;
    the parameters ``always`` fitted are kept in the fit all the same (their error says how well)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    out = []
    for i, key in enumerate(keys):
        v, s = float(values[i]), float(sd[i])
        limit = identifiable_limit(key, v)
        shown = display_name(key)
        if math.isfinite(s) and s <= limit:
            out.append(Identifiability(shown, True, v, s, units[i], f"Cramer-Rao bound {s:.3g} {units[i]} "
                                                                     f"(limit {limit:.3g})"))
            continue
        partner = [display_name(keys[j]) for j in range(len(keys))
                   if j != i and math.isfinite(corr[i, j]) and abs(corr[i, j]) > CORRELATED]
        why = (f"it cannot be told from {', '.join(partner)} on these runs (correlation above {CORRELATED})"
               if partner else "the runs do not excite it: the outputs hardly change with it")
        bound = f"{s:.3g} {units[i]}" if math.isfinite(s) else "unbounded"
        fate = "fitted all the same (always part of this model)" if key in always else f"held at {_neutral(key)}"
        out.append(Identifiability(shown, False, v, s, units[i],
                                   f"Cramer-Rao bound {bound} at {v:.3g} {units[i]} (limit {limit:.3g}): {why}; "
                                   f"{fate}"))
    return out


def _fit_result(problem: LogsProblem, sol: LogsSolution, plant: PlantParameters, op: OperatingPoint,
                order: Sequence[str]) -> FitResult:
    honest = honest_covariance(sol, problem.n_theta, problem.win, problem.gram(sol.jacobian)[0])
    idx = [next(i for i, q in enumerate(problem.fitted) if q.key == k) for k in order]
    theta = sol.w[:problem.n_theta] * problem.scales
    cov = (honest.covariance * np.outer(problem.scales, problem.scales))[np.ix_(idx, idx)]
    # the reported error: the largest of Fisher's, the block sandwich's and the windows' scatter
    se = (honest.se * problem.scales)[idx]
    se_fisher = (honest.se_fisher * problem.scales)[idx]
    se_windows = (honest.se_windows * problem.scales)[idx]
    fitted = [problem.fitted[i] for i in idx]
    values = theta[idx]
    # the bounds of the fit (a lag's the shortest the replay resolves, `lag_floor`)
    lower, upper = (problem.lower * problem.scales)[idx], (problem.upper * problem.scales)[idx]
    at_bound = tuple(bool(abs(v - a) <= 1e-6 * q.scale or abs(v - b) <= 1e-6 * q.scale)
                     for v, a, b, q in zip(values, lower, upper, fitted))
    nominal = {q.key: float(v) for q, v in zip(fitted, values) if "." not in q.key}
    p = problem.parameter_vector(sol.w)
    effect_params = {n: float(v) for n, v in zip(problem.names, p) if "." in n}
    dof = 2 * int(problem.win.counted().sum()) - len(sol.w)
    return FitResult(tuple(q.name for q in fitted), values, se, tuple(q.unit for q in fitted), cov, sol.cost, dof,
                     sol.status, plant.with_values(**nominal) if nominal else plant, effect_params,
                     tuple(e.name for e in problem.model.effects), 1.0, op, "time", problem.win.sample_time,
                     problem.velocity_average, se_fisher, se_windows, at_bound)


def _with_probe_errors(result: FitResult, keys: Sequence[str], by_key: Mapping[str, Identifiability],
                       se_probe: Mapping[str, float], probe: _Probe | None = None) -> FitResult:
    """``result`` (fitted in the order of ``keys``) with the error of each parameter the probe does
    not identify (``by_key``) raised to its honest error in the probe (``se_probe``, every candidate
    free), and so the error of one whose probe estimate correlates beyond `LEANS_ON` with a
    parameter the final fit holds (``probe``'s keys not in ``keys``): held, the other's error is
    conditional on it being at its neutral value; the covariance scaled to keep its correlations."""
    se = np.array(result.se, dtype=float)
    held = [j for j, k in enumerate(probe.keys) if k not in keys] if probe is not None else []
    for i, k in enumerate(keys):
        s = se_probe.get(k)
        leans = bool(held) and k in probe.keys and any(
            abs(probe.correlation[probe.keys.index(k), j]) > LEANS_ON for j in held)
        if k in by_key and (not by_key[k].identifiable or leans) and s is not None and math.isfinite(s) and s > se[i]:
            se[i] = s
    return _with_errors(result, se)


def reported_verdict(verdict: Sequence[Identifiability], keys: Sequence[str],
                     result: FitResult) -> list[Identifiability]:
    """``verdict`` with each reported parameter (``keys``, in ``result``'s order) called identifiable
    only when two of its reported standard errors fit inside its promised error (`promised_error`):
    the probe's Cramer-Rao bound selects the model, the reported error says how well it is known
    (G-steps-lags: D = 1.864 +- 0.076, called identifiable at the probe's 10 % rule, lay 6.8 % off)."""
    reported = {display_name(k): (promised_error(k, float(v)), float(s)) for k, v, s in zip(keys, result.values,
                                                                                              result.se)}
    out = []
    for v in verdict:
        if v.identifiable and v.name in reported:
            promise, s = reported[v.name]
            if not (math.isfinite(s) and 2 * s <= promise):
                v = dataclasses.replace(v, identifiable=False, reason=(
                    f"{v.reason}; its reported error {s:.3g} {v.unit} is above half the {promise:.3g} {v.unit} "
                    "an identifiable parameter promises (two standard errors inside it): fitted, but not "
                    "identifiable to that from these runs"))
        out.append(v)
    return out


def profile_text(p: Profile, unit: str) -> str:
    """What the profile likelihood ``p`` says of a parameter's error (its verdict's reason)."""
    sides = ", ".join(f"{h:.4g} {unit} (2 Delta {d:.3g})" for h, d in zip(p.held, p.two_delta))
    return (f"its profile likelihood (held at {sides}, the others refitted) gives the error {p.se:.3g} {unit}, "
            f"against the {p.se_reported:.3g} {unit} from the curvature at the optimum: the likelihood's valley "
            "curves, and the larger error is reported")


def bound_verdict(verdict: Sequence[Identifiability], result: FitResult) -> list[Identifiability]:
    """``verdict`` with each reported parameter at a bound of its fit (``result.at_bound``) not
    identifiable: the optimum there is no minimum of the likelihood, so its error is one-sided
    and its value says only that the data push it to the bound (G-lags-start: D at 0.02 against
    the truth 2 N s/m)."""
    at = {n for n, b in zip(result.names, result.at_bound) if b}
    value = dict(zip(result.names, result.values))
    return [dataclasses.replace(v, identifiable=False, reason=(
        f"{v.reason}; it sits at a bound of its fit ({value[v.name]:.3g} {v.unit}): the optimum there is no "
        "minimum of the likelihood, its error is one-sided, and these runs only push it to the bound: "
        "not identifiable from these runs")) if v.name in at else v for v in verdict]


#: Two delays or lags (`is_timing`) whose reported estimates correlate beyond this: the verdict of
#: one not identifiable names the other, their sum, and the run that separates them (`timing_verdict`).
TIMING_CORRELATED = 0.9


def is_timing(key: str) -> bool:
    """A delay (input or measurement) or a first-order lag (`is_lag`)."""
    return key in (delay_parameter("input"), delay_parameter("output")) or is_lag(key)


def _on_measurement(key: str) -> bool:
    """The delay or lag holds back only the logged tension (the measurement delay, the sensor lag),
    not the input that moves both outputs."""
    return key == delay_parameter("output") or key.partition(".")[0] == "sensor_lag"


def _separating_run(a: str, b: str, kinds: Sequence[str]) -> str:
    """The run that tells the delay or lag ``a`` from ``b`` (the run kinds of the dataset ``kinds``)."""
    if _on_measurement(a) != _on_measurement(b):
        only_steady = bool(kinds) and all(k == "steady" for k in kinds)
        return ("one holds back only the logged tension, the other the input to both outputs, so a run in which "
                "the speed follows the input separates them: a start-up from rest or a speed-step run (`tapeid excite "
                "--steps`)" + ("; steady runs alone cannot tell them apart (the loop sees their sum)"
                               if only_steady else ""))
    return ("a delay and a lag of about the same sum differ only in the fast part of the response: a run of sharp "
            "set-point steps (`tapeid excite --steps`) or a noise-injection run separates them")


def timing_verdict(verdict: Sequence[Identifiability], keys: Sequence[str], result: FitResult,
                   kinds: Sequence[str]) -> list[Identifiability]:
    """``verdict`` with the reason of each reported delay or lag not identifiable whose estimate
    correlates beyond `TIMING_CORRELATED` with another's (``result``'s covariance, in the order of
    ``keys``) naming it, their sum (what the runs identify) and the run that separates them
    (``kinds``: the dataset's run kinds). The correlation alone calls nothing not identifiable: the
    reported error counts it (lag-hum: the input delay 1.995 +- 0.0065 ms beside a measurement delay
    of 0.006 +- 0.063 ms, correlated beyond 0.995; the lab's plain plant: the input delay and the
    amplifier lag at -0.985, 1.98 +- 0.064 ms and 3.02 +- 0.065 ms against 2 and 3), and where the
    valley curves the spring's and a bounded parameter's profile errors do (`profiled`)."""
    cov = np.asarray(result.covariance, dtype=float)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    why: dict[str, list[str]] = {}
    told = {v.name: v.identifiable for v in verdict}
    for i, a in enumerate(keys):
        for j, b in enumerate(keys):
            if i == j or not (is_timing(a) and is_timing(b)) or not (math.isfinite(corr[i, j])
                                                                     and abs(corr[i, j]) > TIMING_CORRELATED):
                continue
            if told.get(display_name(a), True):
                continue  # its reported error bounds it all the same (or it has no verdict)
            total = float(result.values[i] + result.values[j])
            var = cov[i, i] + cov[j, j] + 2.0 * cov[i, j]
            bound = f"{math.sqrt(var) * 1e3:.2g} ms" if math.isfinite(var) and var >= 0 else "an unbounded error"
            why.setdefault(display_name(a), []).append(
                f"it cannot be told from {display_name(b)} on these runs (their estimates correlate at "
                f"{corr[i, j]:+.3f}; their sum {total * 1e3:.3g} ms +- {bound} is what they identify): "
                f"{_separating_run(a, b, kinds)}")
    return [dataclasses.replace(v, reason=f"{v.reason}; " + "; ".join(why[v.name])) if v.name in why else v
            for v in verdict]


def adequacy_of(sol: LogsSolution, win: Windows) -> Adequacy:
    """The residual against the outputs' noise floor (`noise_floor`): a right model leaves only the
    noise, so the tension residual's variance over the floor's is near 1; gated on T (the encoder
    speed's quantisation noise is uniform, not Gaussian, so its floor's robust estimate is not its
    level)."""
    R, W, _ = win.y.shape
    r = sol.residual.reshape(R, W, 2) * sol.sigma
    floor = noise_floor(win, GATE_ORDERS)
    keep = win.counted()  # each sample once
    ratio = {name: float(np.mean(r[:, :, o][keep] ** 2) / floor[o] ** 2) for o, name in enumerate(("V", "T"))}
    white = {name: float(whiteness([r[i, keep[i], o] for i in range(R)], lags=min(25, W // 4)).p_value)
             for o, name in enumerate(("V", "T"))}
    n = int(keep.sum())
    p_value = float(special.chdtrc(n, n * ratio["T"]))
    ok = ratio["T"] <= ADEQUACY_LIMIT
    reason = (f"tension residual {ratio['T']:.3g} times the noise floor of the logged tension "
              + ("(limit " if ok else "exceeds the limit ") + f"{ADEQUACY_LIMIT:g}" + (")" if ok else
              ": the model misses the logged response beyond its noise"))
    return Adequacy(ok, ratio["T"], ADEQUACY_LIMIT, p_value, MappingProxyType(ratio), MappingProxyType(white), reason)


def _trial(step: int, action: str, effect: str | None, effects: Sequence[str], problem: LogsProblem,
           sol: LogsSolution, decision: str, note: str, lr: float | None = None, threshold: float = 0.0) -> Trial:
    values = {q.name: float(v) for q, v in zip(problem.fitted, sol.w[:problem.n_theta] * problem.scales)}
    return Trial(step, action, effect, tuple(effects), values, sol.cost, 2 * int(problem.win.counted().sum())
                 - len(sol.w), sol.status, lr,
                 threshold, decision, note)


@dataclass(frozen=True, eq=False)
class _Probe:
    """One probe fit: the spring (plain, or with the air film), the damping and every candidate free."""

    keys: list
    effects: list
    base: list
    problem: LogsProblem
    solution: LogsSolution
    values: np.ndarray
    verdict: list
    se: np.ndarray  # the honest standard errors (`honest_covariance`) [physical units]
    correlation: np.ndarray  # the estimates' correlations (Fisher's; NaN where a bound is 0 or unbounded)


def _probe_effects(film: bool) -> list[str]:
    """The effects of a probe: every candidate, after the air film for ``film``."""
    return ([spring_effect()] if film else []) + list(candidates())


def _film_keys() -> list[str]:
    """The air film's parameters the time domain sees (its K_eff and its time constant)."""
    return [k for k in parameters_seen_by(TIME_DOMAIN, own_slots=False) if k.partition(".")[0] == spring_effect()]


def _probe_problem(plant: PlantParameters, op: OperatingPoint, win: Windows, film: bool, offsets: bool = False,
                   warm: _Probe | None = None) -> tuple[list, list, list, LogsProblem]:
    """The keys, effects, base keys and problem of a probe (`_probe`)."""
    film_keys = _film_keys()
    # the film's spring, then D, then its other parameters (its time constant)
    base = [film_keys[0], "D", *film_keys[1:]] if film else ["K", "D"]
    effects = _probe_effects(film)
    keys = base + [k for k in parameters_seen_by(TIME_DOMAIN) if k.partition(".")[0] in candidates()]
    start = {k: probe_value(k) for k in keys if probe_value(k) is not None}
    if film:
        start[film_keys[0]] = plant.K * 0.5
    if warm is not None:
        start.update(zip(warm.keys, warm.values))
    return keys, effects, base, LogsProblem(keys, effects, {}, plant, op, win, start=start, offsets=offsets)


def position_windows(plant: PlantParameters, op: OperatingPoint, win: Windows, sigma0: np.ndarray,
                     film: bool) -> tuple[Windows, np.ndarray | None]:
    """``win`` with the speed's residual compared as the tape position (`encoder_position`) when
    every run is a steady run, and the start of the probe there: a first fit with the speed
    weighted as white (from the plain start the position's fit of the lab's steady runs stalled at a
    cost of 2367 against 2000).

    Why steady runs only: there the loop's only excitation is its own sensor noise, so the speed's
    quantisation, fed back into the logged inputs, correlates with the residual's past unless its
    colour is modelled (the closed-loop bias of an output-error fit with the noise's colour wrong:
    the lab's lags at 0.5 and 2 m/s, L-steady2-lags, the sensor lag twice its value, called
    identifiable). A start-up or a step run is excited from outside, and the position weighs by
    its drift what the replay misses at low frequency: the lab's plain plant from a 2 s start-up
    and a steady run came out with a spurious air film (K_eff 220 N/m against K 2010, the plain
    spring's steady window fitted to 1.9 times the position's floor, its residual lag-1
    autocorrelated at +0.77: a drift, not the quantisation), the lab's Fig. 4 plant from a step run
    with a plain spring with D = 1.79 +- 0.04 against 2 (speed weighted as white: 2.005 +- 0.07)."""
    if not all(r.kind == "steady" for r in win.runs):
        return win, None
    problem = _probe_problem(plant, op, win, film)[3]
    first = levenberg_marquardt(problem, problem.start(), sigma0)
    return dataclasses.replace(win, position=True), first.w


def _probe(plant: PlantParameters, op: OperatingPoint, win: Windows, sigma0: np.ndarray, film: bool,
           offsets: bool = False, warm: _Probe | None = None, w0: np.ndarray | None = None) -> _Probe:
    """The probe of one spring model: ``film`` the air film (its K_eff at the operating point and its
    time constant fitted, the spring at rest the plant table's K), else the plain spring K;
    ``offsets`` each window's tension sensor offset a nuisance (`offset_statistic`); ``warm`` a probe
    of the same spring whose solution starts this one, or ``w0`` its start."""
    keys, effects, base, problem = _probe_problem(plant, op, win, film, offsets, warm)
    if warm is not None:
        w0 = problem.carried(warm.problem, warm.solution.w)
    sol = restarts(problem, fit_structure(problem, sigma0, w0))
    honest = honest_covariance(sol, problem.n_theta, win, problem.gram(sol.jacobian)[0])
    cov = honest.fisher * np.outer(problem.scales, problem.scales)
    values = sol.w[:problem.n_theta] * problem.scales
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = cov / np.outer(sd, sd)
    return _Probe(keys, effects, base, problem, sol, values,
                  judge(keys, values, cov, [q.unit for q in problem.fitted], base), honest.se * problem.scales,
                  correlation)


def film_weakness(film: _Probe) -> str | None:
    """Why the air film of the probe ``film`` is not bounded by its runs, or None: each of its
    parameters needs a finite, nonzero honest error, and its spring one within its limit
    (`identifiable_limit`), the rule the candidates' selection keeps (`present`)."""
    spring = _film_keys()[0]
    for k, v, s in zip(film.keys, film.values, film.se):
        if k.partition(".")[0] != spring_effect():
            continue
        if not (math.isfinite(s) and s > 0):
            return (f"its {display_name(k)}'s standard error is {'0' if s == 0 else 'unbounded'}: the runs do not "
                    "identify the film")
        if k == spring and s > identifiable_limit(k, v):
            return (f"its {display_name(k)} = {v:.4g} +- {s:.2g} N/m, an error above the "
                    f"{100 * RELATIVE_LIMIT:g} % that identifies it: the runs do not identify the film")
    return None


def offset_statistic(problem: LogsProblem, sol: LogsSolution) -> tuple[float, float]:
    """The score (Lagrange multiplier) test of a tension sensor offset per window at ``sol``, a fit
    without them, and its threshold: the statistic g^T I^-1 g of the offsets' score g (each window's
    weighted tension residual summed) with their information I, the fitted parameters and the
    initial states profiled out (chi-square with one degree per window when the sensor holds its
    zero); the threshold that of the frequency-domain selection (`ALPHA`, and the BIC's ln N per
    offset)."""
    R, W, _ = problem.win.y.shape
    e = sol.residual.reshape(R, W, 2)[:, :, 1]
    col = problem.weights()[:, :, 1] * OFFSET_SCALE / sol.sigma[1]  # (R, W): d e / d offset_r
    g = np.sum(col * e, axis=1)
    C = np.einsum("rk,rkn->rn", col, sol.jacobian.reshape(R, W, 2, -1)[:, :, 1, :])  # the offsets' J^T J against w
    H_inv = partial_inverse(problem.gram(sol.jacobian)[0])
    H_inv = np.where(np.isfinite(H_inv), H_inv, 0.0)  # a direction the runs do not see takes no share
    info = np.diag(np.sum(col ** 2, axis=1)) - C @ H_inv @ C.T
    statistic = float(g @ np.linalg.lstsq(info, g, rcond=None)[0])
    n = 2 * int(problem.win.counted().sum())
    return statistic, max(float(special.chdtri(R, ALPHA)), R * math.log(n))


def _effects_of(probe: _Probe, keys: Sequence[str]) -> list[str]:
    """The effects of a fit of ``keys`` after ``probe``: its air film when it has one, then the
    effect of each effect parameter."""
    effects = [e for e in probe.effects if e == spring_effect()]
    for k in keys:
        e = k.partition(".")[0] if "." in k else None
        if e and e not in effects:
            effects.append(e)
    return effects


def _final_fit(name: str, probe: _Probe, keys: Sequence[str], plant: PlantParameters, op: OperatingPoint,
               win: Windows, offsets: bool, trials: list, say: Callable[[str], None]) -> tuple[LogsProblem, LogsSolution]:
    """The fit of ``keys`` from ``probe``'s solution, its trial appended to ``trials``."""
    effects = _effects_of(probe, keys)
    fitted_now = dict(zip(probe.keys, probe.values))
    final = LogsProblem(list(keys), effects, {}, plant, op, win, start={k: fitted_now[k] for k in keys
                                                                          if k in fitted_now}, offsets=offsets)
    say(f"{name}: fitting {', '.join(display_name(k) for k in keys)}")
    sol = fit_structure(final, probe.solution.sigma, final.carried(probe.problem, probe.solution.w))
    dropped = [display_name(k) for k in probe.keys if k not in keys]
    trials.append(_trial(len(trials), "drop", ", ".join(dropped) or None, effects, final, sol, "taken",
                         "the final fit: " + (f"without {', '.join(dropped)}, which these runs do not identify"
                                              if dropped else "the structure as given")))
    return final, sol


def _moved(probe: _Probe, final: LogsProblem, sol: LogsSolution, keys: Sequence[str]) -> str | None:
    """How holding the parameters the probe does not identify moved the others, or None: a kept
    parameter whose final estimate lies more than `MOVED` of its honest probe error from its probe
    estimate leans on them (generator2 at 1 kHz, a 1 ms measurement delay and a 4 ms sensor lag on a
    step run: the probe's 0.74 +- 0.67 ms delay held at none pulled K from 1995 +- 17 to 1900 and
    the sensor lag from 3.99 to 4.94 ms, while the likelihood ratio stayed under its threshold)."""
    values = dict(zip((q.key for q in final.fitted), sol.w[:final.n_theta] * final.scales))
    worst, text = 0.0, None
    for k, v, s in zip(probe.keys, probe.values, probe.se):
        if k in keys and k in values and math.isfinite(s) and s > 0:
            shift = abs(values[k] - v) / s
            if shift > max(worst, MOVED):
                worst, text = shift, (f"held, they move {display_name(k)} from {v:.4g} to {values[k]:.4g}, "
                                      f"{shift:.2g} of its probe error")
    return text


def drop_statistic(full: LogsSolution, reduced: LogsSolution, dropped: Sequence[str], n: int) -> tuple[float, float]:
    """The likelihood ratio of the ``full`` fit against the ``reduced`` one without ``dropped``
    (`film_statistic`, over the ``n`` samples counted of each output) and its threshold: that of the
    frequency-domain selection's backward step (chi-square at `ALPHA` with a degree per dropped
    parameter, and the BIC's ln N for each)."""
    k = max(len(dropped), 1)
    return film_statistic(reduced, full, n), max(float(special.chdtri(k, ALPHA)), k * math.log(2 * n))


def film_statistic(plain: LogsSolution, film: LogsSolution, n: int | None = None) -> float:
    """The likelihood ratio of the air film against the plain spring, each output's noise variance
    estimated: ``N sum_o ln(RSS_o,plain / RSS_o,film)`` over the N samples of each output
    (chi-square with the film's two parameters when there is no film)."""
    def rss(sol):
        n = len(sol.residual) // 2
        return np.sum((sol.residual.reshape(n, 2) * sol.sigma) ** 2, axis=0), n

    (a, m), (b, _) = rss(plain), rss(film)
    return float((m if n is None else n) * np.sum(np.log(a / np.maximum(b, 1e-300))))


def fit_logs(dataset: Dataset, op: OperatingPoint, parameters: Sequence[str] | str = "auto",
             progress: Callable[[str], None] | None = None) -> LogsFit:
    """The time-domain identification of ``dataset``'s start-up, steady and other runs (module doc).

    ``parameters``: ``"auto"`` (the spring K, or the air film's K_eff and time constant when
    start-ups from rest show one, D and the probed effects the runs identify) or names (``K``,
    ``D``, ``tau``, ``sensor_lag``, ``amplifier_lag``, ``Kt_ratio``, ``air_entrainment.K_eff``,
    ...): exactly these, their identifiability reported all the same.
    """
    say = progress or (lambda text: None)
    runs = log_runs(dataset)
    plant = dataset.plant
    win = windows_of(dataset, runs, op.speed)
    R, W, _ = win.y.shape
    sigma0 = noise_floor(win)
    names = None if parameters == "auto" else ([parameters] if isinstance(parameters, str) else list(parameters))
    wants_film = names is not None and any(n.partition(".")[0] == spring_effect() for n in names)
    say(f"{dataset.name}: time-domain fit of {len(runs)} runs in {R} windows of {W} samples")
    trials = []
    # the speed's residual as the tape position where every run is steady (`position_windows`)
    win, w_first = position_windows(plant, op, win, sigma0, wants_film)
    sigma0 = noise_floor(win)
    # the probe: the spring, the damping and every candidate at its probe value, fitted together;
    # the Fisher information at its optimum says what these runs identify
    say(f"{dataset.name}: fitting the probe structure with " + ("the air film" if wants_film else "the plain spring"))
    probe = _probe(plant, op, win, sigma0, film=wants_film, w0=w_first)
    trials.append(_trial(0, "start", None, probe.effects, probe.problem, probe.solution, "start",
                         "the probe: the spring, the damping and every candidate free"))
    # a tension sensor that drifts (its zero wanders over the runs) biases what the tension's
    # level carries (the torque ratio): each window's offset a nuisance when the score test asks
    statistic, threshold = offset_statistic(probe.problem, probe.solution)
    offsets = bool(statistic > threshold)
    if offsets:
        say(f"{dataset.name}: the tension sensor's zero moves between windows: fitting an offset per window")
        probe = _probe(plant, op, win, sigma0, film=wants_film, offsets=True, warm=probe)
    trials.append(_trial(len(trials), "add", "tension offsets", probe.effects, probe.problem, probe.solution,
                         "taken" if offsets else "rejected",
                         f"a tension sensor offset per window: score statistic {statistic:.3g}, threshold "
                         f"{threshold:.3g}" + (" (offsets " + ", ".join(
                             f"{1e3 * b:.3g}" for b in probe.problem.tension_offsets(probe.solution.w)) + " mN)"
                                                if offsets else ""), lr=statistic, threshold=threshold))
    if names is None and win.from_rest:
        # a start-up from rest passes through the tape at rest; an air film that builds with speed
        # (section II) shows as a spring that softens over the run: the film's two parameters are
        # taken when the likelihood ratio clears the engine's threshold
        say(f"{dataset.name}: a start-up from rest: fitting the probe with the air film")
        threshold = max(float(special.chdtri(2, ALPHA)), 2.0 * math.log(2 * R * W))
        try:
            film = _probe(plant, op, win, sigma0, film=True, offsets=offsets)
        except SolverError as exc:  # the plain spring's fit stands; the trial says why the film has none
            trials.append(Trial(len(trials), "add", spring_effect(), tuple(_probe_effects(True)), {}, None, 0,
                                exc.status or "failed", None, threshold, "failed",
                                f"the air film: its fit failed ({exc}); the plain spring is kept"))
        else:
            statistic = film_statistic(probe.solution, film.solution, int(win.counted().sum()))
            # an effect is kept only when its likelihood ratio passes and the runs bound its
            # parameters: a film whose spring the honest error does not bound explains a misfit,
            # not a film (generator2's plain plant, a start-up and steady runs at 0.5 and 2 m/s: a
            # "film" of 148 +- 59 N/m against K 2000, its time constant 28 ms and D at its bound,
            # likelihood ratio 42 against 17; the residual's colour inflates the ratio, which counts
            # every sample as white, while the plain spring's own bound there is 26 %)
            weak = film_weakness(film)
            taken = statistic > threshold and weak is None
            trials.append(_trial(len(trials), "add", spring_effect(), film.effects, film.problem, film.solution,
                                 "taken" if taken else "rejected",
                                 f"the air film: likelihood ratio {statistic:.3g} against the plain spring, "
                                 f"threshold {threshold:.3g}" + ("" if weak is None or statistic <= threshold
                                                                 else f"; refused: {weak}"),
                                 lr=statistic, threshold=threshold))
            if taken:
                probe = film
    by_key = dict(zip(probe.keys, probe.verdict))
    verdict = probe.verdict
    if names is None:
        honest = dict(zip(probe.keys, probe.se))
        floor = probe.problem.floor
        at_floor = {k for k, v in zip(probe.keys, probe.values) if is_lag(k) and v <= 1.01 * floor}
        keys = [k for k in probe.keys if k in probe.base
                or (by_key[k].identifiable and k not in at_floor and present(by_key[k], k, honest[k], 2 * R * W))]
        verdict = [v if k in keys or not v.identifiable else dataclasses.replace(
            v, reason=f"{v.reason}; the estimate {v.value:.3g} {v.unit} does not differ from "
                      f"{_neutral(k)} (its honest error {honest[k]:.3g} {v.unit}, the residual's colour counted: "
                      f"the likelihood ratio's threshold, or the model's resolution)"
                      + (f"; it sits at the shortest lag the replay resolves ({floor * 1e3:.3g} ms), so the runs "
                         "do not tell it from no lag" if k in at_floor else "") + ": left out")
                   for k, v in zip(probe.keys, verdict)]
    else:
        keys = [PARAMETER_ALIASES.get(n, n) for n in names]
        at_floor = set()
    final, sol = probe.problem, probe.solution
    if keys != probe.keys:
        final, sol = _final_fit(dataset.name, probe, keys, plant, op, win, offsets, trials, say)
        # the backward step's test (`drop_statistic`): a parameter the runs do not identify is held
        # at its neutral value only when that leaves the fit as good; one whose value the others
        # lean on (a lag that tension steps alone do not tell from the sensor lag, held at no lag,
        # pulled the spring from 591 to 442 N/m) is kept in the fit, its verdict unchanged, so the
        # others' errors carry its uncertainty
        statistic, threshold = drop_statistic(probe.solution, sol, [k for k in probe.keys if k not in keys],
                                              int(win.counted().sum()))
        se_probe = dict(zip(probe.keys, probe.se))
        kept = [k for k in probe.keys if k not in keys and not by_key[k].identifiable and k not in at_floor
                and abs(by_key[k].value - _neutral_value(k)) > resolution(k)  # one at its neutral value moves nothing
                and math.isfinite(se_probe[k]) and se_probe[k] > 0]  # one the runs leave unbounded bounds nothing
        moved = _moved(probe, final, sol, keys)
        # held, they move the others beyond their probe errors: so is a candidate the probe bounds
        # but the selection finds no different from its neutral value (`present`) leaned on, and
        # kept, not called identifiable (its error the probe's, `_with_probe_errors`)
        leaned = [] if moved is None else [
            k for k in probe.keys if k not in keys and k not in kept and by_key[k].identifiable
            and k not in at_floor and abs(by_key[k].value - _neutral_value(k)) > resolution(k)
            and math.isfinite(se_probe[k]) and se_probe[k] > 0]
        if leaned:
            by_key = {k: dataclasses.replace(v, identifiable=False) if k in leaned else v for k, v in by_key.items()}
            verdict = [dataclasses.replace(v, identifiable=False, reason=f"{v.reason.replace(': left out', '')}; "
                                           f"kept in the fit all the same: {moved}, so the other parameters' errors "
                                           "carry its uncertainty") if k in leaned else v
                       for k, v in zip(probe.keys, verdict)]
            kept = kept + leaned
        if names is None and kept and (statistic > threshold or moved is not None):
            keys = [k for k in probe.keys if k in keys or k in kept]
            trials[-1] = dataclasses.replace(trials[-1], decision="rejected", lr=statistic, threshold=threshold,
                                             note=f"{trials[-1].note}: likelihood ratio {statistic:.3g} against "
                                                  f"the probe, threshold {threshold:.3g}"
                                                  + ("" if moved is None else f"; {moved}") + ": refused")
            verdict = [dataclasses.replace(v, reason=v.reason.replace(
                f"held at {_neutral(k)}", f"kept in the fit all the same: held at {_neutral(k)} it moves the fit "
                f"(likelihood ratio {statistic:.3g} against the probe, threshold {threshold:.3g}), so the other "
                "parameters' errors carry its uncertainty")) if k in kept else v for k, v in zip(probe.keys, verdict)]
            final, sol = (probe.problem, probe.solution) if keys == probe.keys else _final_fit(
                dataset.name, probe, keys, plant, op, win, offsets, trials, say)
        elif trials[-1].action == "drop":
            trials[-1] = dataclasses.replace(trials[-1], lr=statistic, threshold=threshold,
                                             note=f"{trials[-1].note}: likelihood ratio {statistic:.3g} against "
                                                  f"the probe, threshold {threshold:.3g}")
    effects = _effects_of(probe, keys)
    result = _fit_result(final, sol, plant, op, keys)
    # a parameter the probe does not identify (kept all the same, or always fitted) has in the final
    # fit an error conditional on the parameters it cannot be told from being held at their neutral
    # values: its error is at least the probe's, where they are free (generator2's 3 ms input delay
    # at 500 Hz: the probe's delay and amplifier lag correlate at -1.000, each 0 or 3.0 +- 2.8 ms;
    # the delay, at 0, was held and the lag kept at 3.01 +- 0.036 ms, 83 standard errors from none)
    result = _with_probe_errors(result, keys, by_key, dict(zip(probe.keys, probe.se)), probe)
    # the Wald error is the curvature at the optimum: the spring's, and that of a parameter at (or
    # near) a bound, from its profile likelihood where the valley curves (`profiled`; G-lags-start:
    # K 2235 +- 48 N/m, 11.8 % off and called identifiable, its profile flat to 2 Delta 1.1 at 2300)
    result, profiles = profiled(final, sol, result, keys, ("K", _film_keys()[0]))
    widened = {display_name(k): p for k, p in profiles.items() if p.widens}
    verdict = [dataclasses.replace(v, reason=f"{v.reason}; {profile_text(widened[v.name], v.unit)}")
               if v.name in widened else v for v in verdict]
    # a reported error of 0 or unbounded is no error bar: the parameter is marked not identifiable
    shown = {display_name(k): k for k in keys}
    bad = {n: s for n, s in zip(result.names, result.se) if not (math.isfinite(s) and s > 0)}
    verdict = [dataclasses.replace(v, identifiable=False, reason=f"{v.reason}; in the final fit its standard error is "
                                   f"{'0' if bad[v.name] == 0 else 'unbounded'}: not identifiable from these runs, "
                                   "its value is no estimate")
               if v.name in bad and v.name in shown else v for v in verdict]
    # where the runs observe each parameter; the spring at the operating speed only when they observe it there
    observed = observed_at(sol, final, op)
    spring = next((n for n in result.names if n in ("K", display_name(_film_keys()[0]))), None)
    if spring is not None and spring in observed:
        i = result.names.index(spring)
        at_op = operating_point_verdict(spring, observed[spring], float(result.values[i]), float(result.se[i]), op,
                                        spring != "K")
        if at_op is not None:
            # one verdict per quantity: the film's K_eff is the spring at the operating speed, and so
            # is a plain K that the runs observe mostly there (a step log at 5 m/s): neither is called
            # identifiable when that is not (a K observed at another speed is the spring there)
            same = spring != "K" or observed[spring].share_at_operating_speed >= 0.5
            verdict = [dataclasses.replace(v, identifiable=False, reason=(
                f"{v.reason}; it is the spring at the operating speed, which these runs do not identify "
                f"(see {at_op.name})")) if same and v.name == spring and v.identifiable else v
                for v in verdict]
            verdict = [*verdict, at_op]
    # after the operating point's verdict, whose reason a spring it calls not identifiable points to
    verdict = reported_verdict(verdict, keys, result)
    verdict = bound_verdict(verdict, result)
    verdict = timing_verdict(verdict, keys, result, [r.kind for r in runs])
    return LogsFit(result, tuple(verdict), adequacy_of(sol, win), tuple(effects), R, tuple(r.file.name for r in runs),
                   tuple(trials), MappingProxyType(observed))

