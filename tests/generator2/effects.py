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
"""

from __future__ import annotations

import math

import numpy as np

#: the effects by name: parameter -> (low, high) of what the generator accepts
ACCEPTED = {
    "transport_delay": {"tau": (0.0, 0.05)},
    "sensor_lag": {"tau": (0.0, 0.05)},
    "amplifier_lag": {"tau": (0.0, 0.05)},
    "air_entrainment": {"K_eff": (50.0, 1e6)},
    "coulomb_friction": {"C": (0.0, 0.02)},
    "reel_eccentricity": {"reel": (1, 2), "e": (0.0, 2e-4)},
    "torque_mismatch": {"ratio": (0.5, 2.0)},
}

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
        params = dict(params or {})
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

    def __init__(self, effects: dict | None, plant_params: dict):
        self.spec = check_effects(effects)
        e = self.spec
        self.delay = e.get("transport_delay", {}).get("tau", 0.0)
        self.sensor_tau = e.get("sensor_lag", {}).get("tau", 0.0)
        self.amp_tau = e.get("amplifier_lag", {}).get("tau", 0.0)
        self.coulomb = e.get("coulomb_friction", {}).get("C", 0.0)
        self.kt_ratio = e.get("torque_mismatch", {}).get("ratio", 1.0)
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

    def air_span_steady(self, V, T):
        return self.air_dL * (np.abs(V) / V_SET) * np.sqrt(T_SET / np.maximum(T, 0.05))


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
