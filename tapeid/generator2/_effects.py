"""The unmodelled effects of ``shared/spec/diagnosis.md``, implemented from their physics.

Names and parameters are the spec's; the implementations are this generator's own:

``transport_delay``   tau [s]: the applied commands (both) pass through a history buffer kept at the
                      0.2 ms integration step, read at ``t - tau`` with linear interpolation between
                      fine steps, before they reach the motor drivers. The logged u1, u2 are the
                      commands before the delay.
``sensor_lag``        tau [s]: the measured tension is the true tension through a first-order
                      low-pass discretised exactly at the fine step (first-order-hold exact
                      solution of tau dTm/dt = T - Tm).
``amplifier_lag``     tau [s]: each motor torque q_i obeys tau dq_i/dt = Kt_i u_i - q_i.
``air_entrainment``   K_eff [N/m]: the air film on the take-up pack lengthens the effective span,
                      L_eff = L + dL, K(t) = E A / L_eff. At the set-point (5 m/s, 0.28 N) the steady
                      dL makes E A / L_eff = K_eff; away from it dL_ss = dL_ref (|V|/5) sqrt(0.28/T),
                      and dL follows dL_ss with a 0.3 s time constant (the film is built up by the
                      pack over many layers, so it does not follow the fast tension variations).
``coulomb_friction``  C [N m]: torque C sign(omega) opposing each reel, with a linear deadband
                      C omega/omega_d for |omega| < omega_d = 0.5 rad/s.
``reel_eccentricity`` reel (1 or 2), e [m]: the contact radius (moment arm and tape-feed radius) of
                      that reel is r + e sin(theta + phi), phi random per run.
``torque_mismatch``   ratio [-]: Kt2 = ratio * Kt1 (the controller still assumes matched motors).
``measurement_delay`` tau [s]: the measured tension (after the sensor's own dynamics) is read from a
                      history kept at the 0.2 ms step, ``tau`` back with linear interpolation, before
                      the noise and the converter: T_meas(t) = T(t - tau). V (from the encoders) is
                      not delayed. Before the run the history is the starting tension.
``sensor_gain``       gain [-], offset [N] (optional, default 0): the tension sensor is miscalibrated, its
                      reading (before the noise and the converter, after its lag and delay) is
                      gain * T_sensed + offset; the controller holds that reading at its set-point, so
                      the tape runs at the true tension (T_set - offset) / gain, where each run starts.

Effects outside the library (not names of the spec; a diagnosis should answer ``unexplained``):

``load_cell_resonance`` f_hz [Hz], zeta [-]: the tension sensor is a lightly damped second-order
                      system, T_s'' + 2 zeta w T_s' + w^2 T_s = w^2 T, w = 2 pi f_hz, discretised
                      exactly at the fine step for an input linear over it (first-order hold). On the
                      measured T only (before a sensor lag and a measurement delay); V untouched.
``idler_roller``      f_hz [Hz], split [-] (optional, default 0.5): an idler roller of radius
                      ``IDLER_RADIUS`` = 6 mm between the reels splits the span into L_a = split L
                      (reel 1 to roller) and L_b = (1 - split) L (roller to reel 2), springs
                      E A / L_a, E A / L_b with dampers D L / L_a, D L / L_b, and the roller's inertia
                      J_r = r_r^2 (K_a + K_b) / (2 pi f_hz)^2 between them, so that the roller's own
                      mode (reels held) lies at f_hz; a frictionless bearing. Reel 1 feels the tension
                      of span a, reel 2 that of span b; the sensor measures span b (the air film of
                      ``air_entrainment`` lengthens span b, on the take-up side). Its damping is the
                      tape's: zeta ~ D w / (2 K), 0.3 at 100 Hz.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

#: the effects by name: parameter -> (low, high) of what the generator accepts
ACCEPTED = {
    "transport_delay": {"tau": (0.0, 0.05)},
    "sensor_lag": {"tau": (0.0, 0.05)},
    "amplifier_lag": {"tau": (0.0, 0.05)},
    "air_entrainment": {"K_eff": (50.0, 1e6)},
    "coulomb_friction": {"C": (0.0, 0.02)},
    "reel_eccentricity": {"reel": (1, 2), "e": (0.0, 2e-4)},
    "torque_mismatch": {"ratio": (0.5, 2.0)},
    "measurement_delay": {"tau": (0.0, 0.05)},
    "sensor_gain": {"gain": (0.5, 2.0), "offset": (-0.2, 0.2)},
    # outside the library
    "load_cell_resonance": {"f_hz": (20.0, 500.0), "zeta": (0.01, 1.0)},
    "idler_roller": {"f_hz": (30.0, 300.0), "split": (0.2, 0.8)},
}
#: parameters that may be left out, with their values
OPTIONAL = {"idler_roller": {"split": 0.5}, "sensor_gain": {"offset": 0.0}}
#: the effects of the spec's library, and those outside it
LIBRARY = ("transport_delay", "measurement_delay", "sensor_lag", "amplifier_lag", "air_entrainment", "sensor_gain",
           "coulomb_friction", "reel_eccentricity", "torque_mismatch")
OUTSIDE = ("load_cell_resonance", "idler_roller")
IDLER_RADIUS = 6e-3  # m

V_SET = 5.0
T_SET = 0.28
AIR_TAU = 0.3
OMEGA_DEADBAND = 0.5


def check_effects(effects: dict | None) -> dict[str, dict[str, float]]:
    """Validate the ``{name: {param: value}}`` mapping; returns a clean copy."""
    out: dict[str, dict[str, float]] = {}
    for name, params in (effects or {}).items():
        if name == "none":
            continue
        if name not in ACCEPTED:
            raise ValueError(f"unknown effect {name!r}; known: {sorted(ACCEPTED)}")
        params = dict(OPTIONAL.get(name, {}), **dict(params or {}))
        want = ACCEPTED[name]
        if set(params) != set(want):
            raise ValueError(f"effect {name!r} needs parameters {sorted(want)}, got {sorted(params)}")
        clean = {}
        for k, (lo, hi) in want.items():
            v = float(params[k])
            if not (lo <= v <= hi) or not math.isfinite(v):
                raise ValueError(f"{name}.{k} = {v} outside [{lo}, {hi}]")
            clean[k] = v
        if name == "reel_eccentricity":
            if clean["reel"] not in (1.0, 2.0):
                raise ValueError("reel_eccentricity.reel must be 1 or 2")
            clean["reel"] = int(clean["reel"])
        out[name] = clean
    return out


class Effects:
    """The configured effects of one dataset, as the hooks the plant and the experiment call."""

    def __init__(self, effects: dict | None, plant_params: dict, v_ref: float = V_SET, t_ref: float = T_SET):
        self.spec = check_effects(effects)
        e = self.spec
        self.v_ref, self.t_ref = float(v_ref), float(t_ref)  # the operating point (the air film's reference)
        self.delay = e.get("transport_delay", {}).get("tau", 0.0)
        self.meas_delay = e.get("measurement_delay", {}).get("tau", 0.0)
        lc = e.get("load_cell_resonance")
        self.lc_f, self.lc_zeta = (lc["f_hz"], lc["zeta"]) if lc else (0.0, 0.0)
        idler = e.get("idler_roller")
        self.idler_f, self.idler_split = (idler["f_hz"], idler["split"]) if idler else (0.0, 0.5)
        self.sensor_tau = e.get("sensor_lag", {}).get("tau", 0.0)
        self.amp_tau = e.get("amplifier_lag", {}).get("tau", 0.0)
        self.coulomb = e.get("coulomb_friction", {}).get("C", 0.0)
        self.kt_ratio = e.get("torque_mismatch", {}).get("ratio", 1.0)
        self.sensor_gain = e.get("sensor_gain", {}).get("gain", 1.0)
        self.sensor_offset = e.get("sensor_gain", {}).get("offset", 0.0)
        ecc = e.get("reel_eccentricity")
        self.ecc_reel = ecc["reel"] if ecc else 0
        self.ecc_e = ecc["e"] if ecc else 0.0
        self.ecc_phase = None  # set per run by the experiment: array (n_runs,)
        K, L = plant_params["K"], plant_params["span"]
        if "air_entrainment" in e:
            K_eff = e["air_entrainment"]["K_eff"]
            self.air_dL = max(L * (K / K_eff - 1.0), 0.0)
        else:
            self.air_dL = 0.0
        self.air_tau = AIR_TAU

    # --- plant hooks -----------------------------------------------------------------------
    def contact_radii(self, r, th):
        """r, th: (2, n) radii and angles of both reels -> (2, n) contact radii."""
        if self.ecc_reel == 0:
            return r
        a = r.copy()
        i = self.ecc_reel - 1
        a[i] += self.ecc_e * np.sin(th[i] + self.ecc_phase)
        return a

    def friction(self, w):
        if self.coulomb == 0.0:
            return 0.0
        return self.coulomb * np.clip(w / OMEGA_DEADBAND, -1.0, 1.0)

    def reading(self, T):
        """The miscalibrated sensor's reading of the (lagged, delayed) tension T."""
        return self.sensor_gain * T + self.sensor_offset

    def true_tension(self, T_reading):
        """The tension at which the sensor reads ``T_reading``."""
        return (T_reading - self.sensor_offset) / self.sensor_gain

    def air_span_steady(self, V, T):
        return self.air_dL * (np.abs(V) / self.v_ref) * np.sqrt(self.t_ref / np.maximum(T, 0.05))

    @property
    def measurement_chain(self) -> bool:
        """True when the measured tension goes through more than an optional first-order lag."""
        return self.lc_f > 0.0 or self.meas_delay > 0.0


class DelayLine:
    """History of the commands at the fine step (a ring buffer), read ``tau`` back with linear
    interpolation between fine steps."""

    def __init__(self, tau: float, dt: float, u0: np.ndarray):
        self.n = tau / dt
        self.i0 = int(math.floor(self.n))
        self.frac = self.n - self.i0
        self.size = self.i0 + 2
        self.buf = np.repeat(np.asarray(u0, dtype=float)[None, ...], self.size, axis=0)
        self.k = 0

    def push_read(self, u: np.ndarray) -> np.ndarray:
        if self.n == 0.0:
            return u
        self.k += 1
        self.buf[self.k % self.size] = u
        a = self.buf[(self.k - self.i0) % self.size]
        b = self.buf[(self.k - self.i0 - 1) % self.size]
        return (1.0 - self.frac) * a + self.frac * b


class SecondOrderSensor:
    """A load cell: y'' + 2 zeta w y' + w^2 y = w^2 x, w = 2 pi f_hz, discretised exactly at step dt for
    an input varying linearly over the step (first-order hold); starts at rest at y0."""

    def __init__(self, f_hz: float, zeta: float, dt: float, y0):
        w = 2.0 * math.pi * f_hz
        # augmented state [y, y', x0, slope]: x(t) = x0 + slope t over the step
        A = np.array([[0.0, 1.0, 0.0, 0.0], [-w * w, -2.0 * zeta * w, w * w, 0.0],
                      [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
        E = expm(A * dt)
        self.F, self.G = E[:2, :2], E[:2, 2:]
        self.dt = dt
        y0 = np.array(y0, dtype=float)
        self.z = np.stack([y0, np.zeros_like(y0)])
        self.x_prev = y0.copy()

    @property
    def y(self):
        return self.z[0]

    def step(self, x):
        x = np.array(x, dtype=float)
        self.z = self.F @ self.z + self.G @ np.stack([self.x_prev, (x - self.x_prev) / self.dt])
        self.x_prev = x
        return self.z[0]


class FirstOrderLag:
    """Exact first-order-hold discretisation of tau dy/dt = x - y at step dt."""

    def __init__(self, tau: float, dt: float, y0):
        self.tau = tau
        self.y = np.array(y0, dtype=float)
        if tau > 0:
            a = math.exp(-dt / tau)
            self.a = a
            # x varies linearly from x_prev to x over the step
            self.b1 = 1.0 - tau / dt * (1.0 - a)  # weight of the new sample
            self.b0 = (1.0 - a) - self.b1  # weight of the previous sample
        self.x_prev = self.y.copy()

    def step(self, x):
        if self.tau <= 0:
            self.y = np.array(x, dtype=float)
            return self.y
        self.y = self.a * self.y + self.b0 * self.x_prev + self.b1 * x
        self.x_prev = np.array(x, dtype=float)
        return self.y
