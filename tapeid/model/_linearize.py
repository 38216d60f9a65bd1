"""Linear models of the transport from exact CasADi Jacobians (paper section II-C).

`linearise` trims the one `TransportModel` at an operating point (radii, speed, tension) and
returns A, B, C, D of the full model. `reduce_to_paper_state` gives the paper's third-order model
in its state [T, omega1, omega2] (eqs. (12)-(16)), obtained from the same Jacobians by neglecting
the terms in epsilon and changing coordinates from the stretch S to the tension T.
`closed_form_reduced` writes eqs. (14)-(16) out by hand; it exists only as an independent check.
"""

from __future__ import annotations

__all__ = [
    "LinearModel",
    "closed_form_reduced",
    "decoupling_matrix",
    "linearise",
    "reduce_to_paper_state",
    "transfer_matrix",
    "trim",
]

from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError, SolverError
from tapeid.model._parameters import OperatingPoint, PlantParameters
from tapeid.model._physics import NOMINAL_PARAMETERS, STATE_NAMES, TransportModel


@dataclass(frozen=True)
class LinearModel:
    """A continuous-time linear model ``dx = A x + B u``, ``y = C x + D u``, inputs delayed by ``delay``.

    Its states (the one place that says which model has which):

    * `linearise` (and `PlantModel.linear`, `FitResult.linear_model`): every state of the
      `TransportModel`, ``S, r1, r2, omega1, omega2, theta1, theta2`` (7) and then each effect's
      own states (a lag's filtered signal, ...); the delays are not states but ``delay`` and
      ``output_delay``. The two reel angles reach no output and are pure integrators, and the
      radii, which drift as the tape winds (eqs. (1)-(2)), add a third zero pole and a slow one
      (-0.004 rad/s at the paper's operating point): three zero poles besides the tension pair.
    * `reduce_to_paper_state` (``tapeid model``): the paper's third-order model in
      ``[T, omega1, omega2]``, eqs. (12)-(16), the radii frozen and the angles dropped.
    * `PlantModel.to_control` / `FitResult.to_control` (exact discrete at the sample rate): the
      states of `linearise` that reach an output (the angles dropped, `output_reaching_states`),
      then ``V.encoder`` and one delay state per sample of each row's delay.

    Attributes
    ----------
    A, B, C, D : ndarray
        State-space matrices (SI units of the named states, inputs [V] and outputs [m/s, N]).
    state_names, input_names, output_names : tuple of str
    delay : float
        Input delay [s]; the transfer function is ``G(s) exp(-s delay)``.
    operating_point : OperatingPoint
    x0, u0 : ndarray
        The trim state and input.
    output_delay : float
        Delay [s] of the measured tension only (the T row times ``exp(-s output_delay)``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    delay: float
    operating_point: OperatingPoint
    x0: np.ndarray
    u0: np.ndarray
    output_delay: float = 0.0

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of A [rad/s], sorted by imaginary part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.real, ev.imag))]

    def response(self, freqs_hz: np.ndarray) -> np.ndarray:
        """G(j 2 pi f) exp(-j 2 pi f delay) at ``freqs_hz`` [Hz] as an array (n_freq, n_out, n_in),
        vectorised over frequency, delays included.

        Named apart from python-control's ``frequency_response(omega)`` (rad/s, shape (out, in,
        nf)): for that, ``to_control(...)``. `PlantModel.response` has the same convention.
        """
        return transfer_matrix(self.A, self.B, self.C, self.D, freqs_hz, self.delay, self.output_delay)

    def __getattr__(self, name: str):
        if name == "frequency_response":  # the old name: refused, so that it is not taken for python-control's
            raise AttributeError("LinearModel.frequency_response is now LinearModel.response(freqs_hz): Hz in, "
                                 "(nf, out, in) out, delays included; python-control's frequency_response(omega) "
                                 "takes rad/s and returns (out, in, nf): use to_control() for it")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def channel_index(self, channel: str) -> tuple[int, int]:
        """(output, input) indices of a channel named like ``"u1->T"``."""
        try:
            inp, out = channel.split("->")
            return self.output_names.index(out), self.input_names.index(inp)
        except ValueError as exc:
            valid = [f"{i}->{o}" for o in self.output_names for i in self.input_names]
            raise ParameterError(f"unknown channel {channel!r}; valid channels are {valid}") from exc

    def to_control(self, pade_order: int | None = None, delays_apart: bool = False):
        """The model as a continuous python-control `StateSpace`; a delay is never dropped silently.

        Without delays (``delay`` and ``output_delay`` zero) it is ``(A, B, C, D)`` as it stands.
        With a delay, either ``pade_order=N`` replaces each delay by its order-N Pade approximant
        (``control.pade``: N states per delayed signal, the input delay on both inputs, the
        measurement delay on the T row; its phase error grows with omega * delay), or
        ``delays_apart=True`` returns the delay-free part and the caller keeps ``delay`` and
        ``output_delay``; with neither it raises `ParameterError`. The exact model of sampled
        data, delays included, is discrete: `PlantModel.to_control` / `FitResult.to_control`.
        """
        import control  # python-control is an export target only (0.5 s to import)

        names = dict(inputs=list(self.input_names), outputs=list(self.output_names))
        delays = [(d, what) for d, what in ((self.delay, "an input delay"), (self.output_delay, "a measurement delay"))
                  if d]
        if not delays or (delays_apart and pade_order is None):
            return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names), **names)
        if pade_order is None:
            said = " and ".join(f"{what} of {d * 1e3:.4g} ms" for d, what in delays)
            raise ParameterError(f"the model has {said}, which a continuous StateSpace cannot hold exactly: give "
                                 "pade_order=N for a Pade approximant, delays_apart=True to keep the delays "
                                 "apart (attributes delay, output_delay), or take the exact discrete model "
                                 "(PlantModel.to_control, FitResult.to_control)")
        if isinstance(pade_order, bool) or not isinstance(pade_order, int) or pade_order < 1:
            raise ParameterError(f"pade_order = {pade_order!r}; expected a positive integer (the approximant's order)")
        A, B, C, D = (np.asarray(m, float) for m in (self.A, self.B, self.C, self.D))
        states = list(self.state_names)
        if self.delay:  # u -> Pade -> plant: the same approximant on each input
            a, b, c, d = _pade(self.delay, pade_order)
            n, p, m = len(A), len(a), B.shape[1]
            Az, Bz, Cz = np.kron(np.eye(m), a), np.kron(np.eye(m), b), np.kron(np.eye(m), c)
            A = np.block([[A, B @ Cz], [np.zeros((m * p, n)), Az]])
            B = np.vstack([B * d, Bz])
            C = np.hstack([C, D @ Cz])
            D = D * d
            states += [f"{u}.pade{k + 1}" for u in self.input_names for k in range(p)]
        if self.output_delay:  # the T row (output 1) through its own approximant
            a, b, c, d = _pade(self.output_delay, pade_order)
            n, p = len(A), len(a)
            A = np.block([[A, np.zeros((n, p))], [b @ C[1:2], a]])
            B = np.vstack([B, b @ D[1:2]])
            C = np.vstack([np.hstack([C[:1], np.zeros((1, p))]), np.hstack([d * C[1:2], c])])
            D = np.vstack([D[:1], d * D[1:2]])
            states += [f"{self.output_names[1]}.pade{k + 1}" for k in range(p)]
        return control.ss(A, B, C, D, states=states, **names)


def _pade(delay: float, order: int):
    """``(a, b, c, d)`` of the order-``order`` Pade approximant of ``exp(-s delay)`` (``control.pade``)."""
    import control  # python-control is an export target only

    num, den = control.pade(delay, order)
    sys = control.tf2ss(control.tf(num, den))
    return (np.asarray(sys.A, float), np.asarray(sys.B, float).reshape(-1, 1), np.asarray(sys.C, float).reshape(1, -1),
            float(np.asarray(sys.D).ravel()[0]))


def transfer_matrix(A, B, C, D, freqs_hz, delay: float = 0.0, output_delay: float = 0.0) -> np.ndarray:
    """C (sI - A)^-1 B + D at s = j 2 pi f for every f, by one batched solve; shape (nf, ny, nu).

    ``delay`` delays every input, ``output_delay`` the tension row (output 1) only.
    """
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
    n = A.shape[0]
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (len(s),) + B.shape))
    G = C[None] @ X + D[None]
    if delay:
        G = G * np.exp(-s * delay)[:, None, None]
    if output_delay:
        G[:, 1, :] *= np.exp(-s * output_delay)[:, None]
    return G


# --------------------------------------------------------------------------- trim and Jacobians

def trim(model: TransportModel, plant: PlantParameters, op: OperatingPoint, p: np.ndarray | None = None):
    """State and input that hold ``op``: radii, speed and tension constant, omegas steady.

    Solved by Newton's method on the model itself (``casadi.rootfinder``): the unknowns are the
    stretch S, the inputs and the effects' states; the equations are T = tension, d(omega)/dt = 0
    and steady effect states. Returns ``(x0, u0)``.

    The tension of ``op`` is the *measured* one: the loop holds the sensor's reading at its
    reference, so a miscalibrated sensor (``sensor_gain``) runs the tape at another true tension;
    with every other effect the reading equals the tension in steady state.
    """
    op.validated(plant)
    if p is None:
        p = model.parameter_vector(plant)
    w1, w2 = op.speed / op.r1, op.speed / op.r2  # eq. (10) with r1 w1 = r2 w2: no stretch rate
    n_extra = model.n_states - len(STATE_NAMES)
    z = ca.SX.sym("z", 3 + n_extra)  # [S, u1, u2, extra states]
    x = ca.vertcat(z[0], op.r1, op.r2, w1, w2, 0.0, 0.0, z[3:])
    u = z[1:3]
    xdot = model.ode(x, u, p)
    T = model.reading(x, u, p)  # the measured tension in steady state (the reading the loop holds)
    g = ca.vertcat(T - op.tension, xdot[3], xdot[4], xdot[len(STATE_NAMES):])
    solver = ca.rootfinder("trim", "newton", {"x": z, "g": g}, {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False})
    z0 = np.concatenate([[op.tension / plant.K], [0.0, 0.0], np.zeros(n_extra)])
    sol = np.asarray(solver(x0=z0)["x"]).ravel()
    if not solver.stats().get("success", False) or not np.all(np.isfinite(sol)):
        raise SolverError(f"could not trim the model at {op}", solver.stats().get("return_status"))
    x0 = np.concatenate([[sol[0], op.r1, op.r2, w1, w2, 0.0, 0.0], sol[3:]])
    return x0, sol[1:3]


def linearise(model: TransportModel, plant: PlantParameters, op: OperatingPoint,
              effect_params: dict | None = None) -> LinearModel:
    """Exact Jacobians of the full model at the trim point of ``op``.

    The radii drift slowly (eqs. (1)-(2)), so this is a linearisation about a quasi-steady point,
    exactly as the paper's; the r-rows of A carry the epsilon terms.
    """
    p = model.parameter_vector(plant, effect_params)
    x0, u0 = trim(model, plant, op, p)
    x = ca.SX.sym("x", model.n_states)
    u = ca.SX.sym("u", 2)
    f = model.ode(x, u, p)
    y = model.output(x, u, p)
    jac = ca.Function("jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(y, x), ca.jacobian(y, u)])
    A, B, C, D = (np.asarray(m, dtype=float) for m in jac(x0, u0))
    return LinearModel(A, B, C, D, model.state_names, model.input_names, model.output_names,
                       model.input_delay(p), op, x0, u0, model.output_delay(p))


def reduce_to_paper_state(model: TransportModel, plant: PlantParameters, op: OperatingPoint) -> LinearModel:
    """The paper's reduced model (12)-(16) in state [T, omega1, omega2], from the CasADi Jacobians.

    As in section II-C the terms multiplying epsilon are neglected (the thickness is set to zero,
    which freezes the radii), the radius and angle states are dropped, and the stretch S is
    replaced by the tension through the exact Jacobian of T(x) from eq. (9).
    """
    if model.effects:
        raise ParameterError("the paper's reduced model is defined for the nominal model (no effects)")
    frozen = plant.with_values(thickness=PlantParameters().thickness)  # validated value, zeroed below
    p = model.parameter_vector(frozen)
    p[NOMINAL_PARAMETERS.index("thickness")] = 0.0
    x0, u0 = trim(model, plant, op, p)
    keep = [STATE_NAMES.index(n) for n in ("S", "omega1", "omega2")]
    x = ca.SX.sym("x", model.n_states)
    u = ca.SX.sym("u", 2)
    f = model.ode(x, u, p)
    y = model.output(x, u, p)
    T = model.tension(x, u, p)
    jac = ca.Function("jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(y, x), ca.jacobian(T, x)])
    A, B, C, dT = (np.asarray(m, dtype=float) for m in jac(x0, u0))
    A, B, C = A[np.ix_(keep, keep)], B[keep], C[:, keep]
    # z = P x with z = [T, omega1, omega2]: the first row is dT/d[S, omega1, omega2].
    P = np.eye(3)
    P[0] = dT[0, keep]
    P_inv = np.linalg.inv(P)
    return LinearModel(P @ A @ P_inv, P @ B, C @ P_inv, np.zeros((2, 2)), ("T", "omega1", "omega2"),
                       model.input_names, model.output_names, 0.0, op, P @ x0[keep], u0)


def closed_form_reduced(plant: PlantParameters, r1: float, r2: float):
    """Eqs. (14)-(16) written out by hand, for checking the CasADi route; returns (A, B, C).

    Matched motors (Kt1 = Kt2, beta1 = beta2) as in Table II.
    """
    K, D, Kt, b = plant.K, plant.D, plant.Kt, plant.beta
    J1 = plant.J_m + plant.K_J * (r1**4 - plant.r_inner**4)  # eq. (3)
    J2 = plant.J_m + plant.K_J * (r2**4 - plant.r_inner**4)
    A = np.array([
        [-D * (r2**2 / J2 + r1**2 / J1), -r1 * K + D * b * r1 / J1, r2 * K - D * b * r2 / J2],
        [r1 / J1, -b / J1, 0.0],
        [-r2 / J2, 0.0, -b / J2],
    ])  # eq. (14)
    B = np.array([[-r1 * Kt * D / J1, r2 * Kt * D / J2], [Kt / J1, 0.0], [0.0, Kt / J2]])  # eq. (15)
    C = np.array([[0.0, r1 / 2, r2 / 2], [1.0, 0.0, 0.0]])  # eq. (16)
    return A, B, C


def decoupling_matrix(model: TransportModel, plant: PlantParameters, r1: float, r2: float) -> np.ndarray:
    """The radius-dependent input decoupling matrix De of eq. (19), from the model's J(r).

    ``[u1, u2]^T = De [v_i, t_i]^T`` with matched motors.
    """
    p = model.parameter_vector(plant)
    J1 = float(model.reel_inertia(r1, p))
    J2 = float(model.reel_inertia(r2, p))
    a = r2 * J1 / (r1 * J2)
    return np.array([[a, -a], [1.0, 1.0]])
