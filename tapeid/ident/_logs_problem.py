"""The output-error problem of the time-domain fit (`tapeid.ident._fit_logs`): the logged runs cut
into windows, the residuals of one structure with their exact Jacobian, and its minimisation
(Levenberg-Marquardt on the Gauss-Newton Hessian, restarted from the registry's lag starts).

The fit's structure search, errors and verdicts build on it (`_fit_logs`, `_logs_errors`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special

from tapeid.data import Dataset
from tapeid.errors import DatasetError, ParameterError, SolverError
from tapeid.ident._fit_result import resolve_parameters
from tapeid.ident._logs_chain import SensitivityStep
from tapeid.ident._selection import resolution
from tapeid.model import (
    STATE_NAMES,
    OperatingPoint,
    PlantParameters,
    delay_parameter,
    parameter_of,
    trim,
)

#: Run kinds the time-domain fit reads (``fault`` runs are excluded: their plant is not the plant).
LOG_KINDS: tuple[str, ...] = ("startup", "steady", "other")

#: Samples per window (2 s at 500 Hz): the model replays a 2 s start-up of the lab within the
#: sensor noise, and fewer windows mean fewer nuisance states and iterations (1 s windows took 3x
#: as long on the lab's start-ups for the same precision); longer runs are cut.
WINDOW_SAMPLES = 1000

#: A run is a start-up from rest when its speed starts below this fraction of the operating speed.
START_FRACTION = 0.1

#: Levenberg-Marquardt: iterations, and the decrease of the cost (half a chi-square) that ends them:
#: 1e-3 moves an estimate by a few hundredths of its standard error.
MAX_ITERATIONS = 40

COST_TOL = 1e-3

#: The Levenberg-Marquardt steps of a screened restart (`restarts`).
SCREEN_ITERATIONS = 5

#: The scale [N] of a window's tension sensor offset in the decision vector (`LogsProblem`).
OFFSET_SCALE = 1e-3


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
