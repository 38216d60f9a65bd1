"""The discrete controller of a design as it runs, for a real rig (issue 17, item 4).

`export_design(design)` gives one plain document (``tapeid-controller/1``) holding what the lab's
run-time controller (`tapeid.control.ControllerRuntime`, ARC and the monitor off) does
at each sample:

- ``loops.tension`` / ``loops.velocity``: the loop gain (applied to the scaled error at the input)
  and the second-order sections ``[b0, b1, b2, 1, a1, a2]`` (scipy's ``sos`` layout) of the
  prewarped biquads (`tapeid.control._discretize`), realised in transposed direct form II:
  ``y = b0 x + s1; s1 <- b1 x - a1 y + s2; s2 <- b2 x - a2 y``. The biquads do not depend on the
  radii: the radius enters through the decoupling only.
- ``decoupling``: eq. (19), ``u = [a (v_i - t_i), v_i + t_i]`` with ``a = r2 J(r1) / (r1 J(r2))``,
  ``J(r) = J_m + K_J (r^4 - r_inner^4)`` (eq. (3)), with ``J`` tabulated on a radius grid
  (``radius_table``) and ``a`` along a tape pack, r1 from hub to rim with ``r1^2 + r2^2`` fixed
  (``pack_table``, eq. (32)), for a controller that interpolates.
- ``schedule``: the gain factors by phase (stopped / start-up / steady, section III-B), the
  stopped speed, the settling time and the first-order ramp of the factors (bumpless switching).
- ``radius``: measured radii or eq. (34) with its update condition and smoothing.
- ``friction_bias``: eq. (30). ``encoder``: counts per revolution (velocity = count difference
  over one sample).

`json_text` renders it; `tapeid.control._ccode` gives it as C (``controller.h``: the numbers as
``static const float`` arrays with the sample rate and a version stamp, the state struct and the
prototypes; ``controller.c``: ``tapeid_init`` and ``tapeid_step`` in single precision).
`ReferenceController` is a plain-numpy implementation of the difference equations read from the
document only, which reproduces the run-time controller's command (tests/test_export.py: to 1e-9 V
on a recorded lab run); it is the C's readable twin.
"""

from __future__ import annotations

__all__ = [
    "CONTROLLER_SCHEMA",
    "ReferenceController",
    "export_design",
    "json_text",
]

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tapeid import __version__
from tapeid.control._design import ControllerDesign
from tapeid.control._discretize import discretize
from tapeid.errors import ParameterError
from tapeid.model import DEFAULT_OPERATING_POINT, PlantParameters

CONTROLLER_SCHEMA = "tapeid-controller/1"
#: Radii of the exported decoupling table [m] (the reel's range is r_inner..r_outer).
TABLE_POINTS = 12


def export_design(design: ControllerDesign, *, nominal: PlantParameters | None = None, gain_ramp_s: float = 0.01,
                  counts_per_rev: int = 4096, table_points: int = TABLE_POINTS,
                  pack_radii: tuple[float, float] = (DEFAULT_OPERATING_POINT.r1, DEFAULT_OPERATING_POINT.r2)
                  ) -> dict[str, Any]:
    """The exported controller document of ``design`` (see the module docstring); ``pack_radii`` [m]
    set the tape pack along which ``decoupling.pack_table`` tabulates ``a`` (r1 hub to rim)."""
    if not (isinstance(gain_ramp_s, (int, float)) and 0 < gain_ramp_s < 10):
        raise ParameterError(f"gain_ramp_s = {gain_ramp_s!r} s; expected a time constant in (0, 10) s")
    if isinstance(table_points, bool) or not isinstance(table_points, int) or not 2 <= table_points <= 1000:
        raise ParameterError(f"table_points = {table_points!r}; expected an integer in [2, 1000]")
    p = nominal or PlantParameters()
    disc = discretize(design)
    loops = {}
    # the document keeps its own keys, loops.tension/loops.velocity (tapeid-controller/1)
    for name, loop in (("tension", disc.tension), ("velocity", disc.velocity)):
        loops[name] = {"gain": float(loop.gain),
                       "sections": [{"name": bq.name, "sos": [bq.b[0], bq.b[1], bq.b[2], 1.0, bq.a[0], bq.a[1]],
                                     "prewarp_rad_s": float(bq.prewarp_rad_s)} for bq in loop.biquads]}
    K_J = p.density * p.width * math.pi / 2.0
    radii = np.linspace(p.r_inner, p.r_outer, table_points)
    J = p.J_m + K_J * (radii ** 4 - p.r_inner ** 4)
    # a along the tape pack of pack_radii (eq. (32): r1^2 + r2^2 constant), r1 from hub to rim
    area = pack_radii[0] ** 2 + pack_radii[1] ** 2
    r1_lo = math.sqrt(max(p.r_inner ** 2, area - p.r_outer ** 2))
    r1_hi = math.sqrt(min(p.r_outer ** 2, area - p.r_inner ** 2))
    r1s = np.linspace(r1_lo, r1_hi, table_points)
    r2s = np.sqrt(area - r1s ** 2)
    Jf = lambda r: p.J_m + K_J * (r ** 4 - p.r_inner ** 4)  # noqa: E731
    a_tab = r2s * Jf(r1s) / (r1s * Jf(r2s))
    s, fb, rd = design.schedule, design.friction_bias, design.radius
    return {
        "format": CONTROLLER_SCHEMA,
        "tapeid_version": __version__,
        "design": design.name,
        "sample_rate_hz": float(design.sample_rate_hz),
        "sample_time_s": float(design.sample_time),
        "tension_sensor_gain_v_per_n": float(design.tension_sensor_gain),
        "encoder": {"counts_per_rev": int(counts_per_rev)},
        "loops": loops,
        "decoupling": {
            "equation": "u1 = a*(v_i - t_i), u2 = v_i + t_i, a = r2*J(r1)/(r1*J(r2)), "
                        "J(r) = J_m + K_J*(r^4 - r_inner^4)",
            "J_m": float(p.J_m), "K_J": float(K_J), "r_inner": float(p.r_inner),
            "radius_table": {"r_m": radii.tolist(), "J_kg_m2": J.tolist()},
            "pack_table": {"r1_m": r1s.tolist(), "r2_m": r2s.tolist(), "a": a_tab.tolist(),
                           "note": f"the tape pack of r1 = {pack_radii[0]:g} m, r2 = {pack_radii[1]:g} m (eq. (32))"},
        },
        "schedule": {"velocity_startup_gain": s.velocity_startup_gain, "velocity_steady_gain": s.velocity_steady_gain,
                     "tension_stopped_gain": s.tension_stopped_gain, "tension_startup_gain": s.tension_startup_gain,
                     "tension_steady_gain": s.tension_steady_gain, "stopped_speed_m_s": s.stopped_speed_m_s,
                     "settle_time_s": s.settle_time_s, "gain_ramp_s": float(gain_ramp_s),
                     "rule": "timer = 0 when v_ref changes by > 1e-9, else timer + T; stopped: |v_ref| <= "
                             "stopped_speed; settled: timer >= settle_time; g_v target = steady if settled and "
                             "not stopped else startup; g_t target = stopped / steady if settled / startup; "
                             "g <- g + T/(gain_ramp + T) (target - g)"},
        "radius": {"source": rd.source, "min_tension_n": rd.min_tension_n, "min_speed_rad_s": rd.min_speed_rad_s,
                   "filter_time_s": rd.filter_time_s},
        "friction_bias": {"enabled": bool(fb.enabled), "static_v": fb.static_v, "coulomb_v": fb.coulomb_v,
                          "threshold_rad_s": fb.threshold_rad_s},
    }


def json_text(doc: Mapping[str, Any]) -> str:
    """The document as JSON (floats in their shortest exact repr)."""
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


class ReferenceController:
    """The exported difference equations in plain numpy (ARC and the run-time monitor not included).

    State layout (as `ControllerRuntime.state_names`' first entries): tension-loop section states
    ``(s1, s2)`` per section, velocity-loop section states, previous counts 1, 2, radius estimates
    r1, r2, previous v_ref, schedule timer, gain factors g_v, g_t.

    Parameters
    ----------
    doc : mapping
        `export_design`'s document (or the JSON read back).
    r1_0, r2_0 : float
        Radii [m] noted before the run (eq. (34)).
    gain_scale : (float, float)
        Extra factors on the velocity and tension gains (1: the design).
    """

    def __init__(self, doc: Mapping[str, Any], r1_0: float, r2_0: float, gain_scale: Sequence[float] = (1.0, 1.0)):
        if doc.get("format") != CONTROLLER_SCHEMA:
            raise ParameterError(f"controller document format {doc.get('format')!r}; expected {CONTROLLER_SCHEMA!r}")
        self.doc = doc
        self.dt = float(doc["sample_time_s"])
        self.sos = {k: np.asarray([s["sos"] for s in v["sections"]], dtype=float) for k, v in doc["loops"].items()}
        self.gain = {k: float(v["gain"]) for k, v in doc["loops"].items()}
        self.nt, self.nv = 2 * len(self.sos["tension"]), 2 * len(self.sos["velocity"])
        self.r0 = (float(r1_0), float(r2_0))
        self.gain_scale = tuple(float(g) for g in gain_scale)

    @property
    def n_states(self) -> int:
        return self.nt + self.nv + 8

    def inertia(self, r: float) -> float:
        dc = self.doc["decoupling"]
        return dc["J_m"] + dc["K_J"] * (r ** 4 - dc["r_inner"] ** 4)

    @staticmethod
    def _cascade(sos: np.ndarray, gain: float, s: np.ndarray, e: float) -> tuple[float, np.ndarray]:
        x = gain * e
        new = np.empty_like(s)
        for i, (b0, b1, b2, _, a1, a2) in enumerate(sos):
            y = b0 * x + s[2 * i]
            new[2 * i] = b1 * x - a1 * y + s[2 * i + 1]
            new[2 * i + 1] = b2 * x - a2 * y
            x = y
        return x, new

    def step(self, xc: np.ndarray, meas: Sequence[float], ref: Sequence[float], d: Sequence[float]):
        """One sample: ``meas = [count1, count2, T_meas, r1, r2]``, ``ref = [v_ref, T_ref]``, ``d`` [V].

        Returns ``(xc_next, u)``.
        """
        doc, dt = self.doc, self.dt
        nt, nv = self.nt, self.nv
        xc = np.asarray(xc, dtype=float)
        xt, xv = xc[:nt], xc[nt:nt + nv]
        c1p, c2p, r1h, r2h, vprev, timer, gv_f, gt_f = xc[nt + nv:nt + nv + 8]
        c1, c2, T_meas, r1_true, r2_true = (float(m) for m in meas)
        v_ref, T_ref = float(ref[0]), float(ref[1])
        k_enc = 2 * math.pi / (doc["encoder"]["counts_per_rev"] * dt)
        w1, w2 = (c1 - c1p) * k_enc, (c2 - c2p) * k_enc
        rd = doc["radius"]
        area = self.r0[0] ** 2 + self.r0[1] ** 2
        ratio2 = (w1 / (w2 if abs(w2) > 1e-9 else 1e-9)) ** 2
        r1_34 = math.sqrt(area / (ratio2 + 1))
        update = (T_meas > rd["min_tension_n"] and w1 * w2 > 0 and abs(w1) > rd["min_speed_rad_s"]
                  and abs(w2) > rd["min_speed_rad_s"])
        tau_r = rd["filter_time_s"]
        alpha_r = dt / (tau_r + dt) if tau_r > 0 else 1.0
        r1_c = r1h + alpha_r * (r1_34 - r1h) if update else r1h
        r2_c = math.sqrt(max(area - r1_c ** 2, 1e-12))
        r1n, r2n = (r1_true, r2_true) if rd["source"] == "measured" else (r1_c, r2_c)
        V = (r1n * w1 + r2n * w2) / 2
        s = doc["schedule"]
        changed = abs(v_ref - vprev) > 1e-9
        timer_new = 0.0 if changed else timer + dt
        stopped = abs(v_ref) <= s["stopped_speed_m_s"]
        settled = timer_new >= s["settle_time_s"]
        gv_t = (s["velocity_steady_gain"] if settled and not stopped else s["velocity_startup_gain"]) * self.gain_scale[0]
        gt_t = (s["tension_stopped_gain"] if stopped else s["tension_steady_gain"] if settled
                else s["tension_startup_gain"]) * self.gain_scale[1]
        alpha_g = dt / (s["gain_ramp_s"] + dt)
        g_v = gv_f + alpha_g * (gv_t - gv_f)
        g_t = gt_f + alpha_g * (gt_t - gt_f)
        e_t = g_t * doc["tension_sensor_gain_v_per_n"] * (T_ref - T_meas)
        e_v = g_v * (v_ref - V)
        t_i, xt_n = self._cascade(self.sos["tension"], self.gain["tension"], xt, e_t)
        v_i, xv_n = self._cascade(self.sos["velocity"], self.gain["velocity"], xv, e_v)
        a = r2n * self.inertia(r1n) / (r1n * self.inertia(r2n))
        u_c = np.array([a * (v_i - t_i), v_i + t_i])
        fb = doc["friction_bias"]
        bias = np.zeros(2)
        if fb["enabled"]:
            for i, w in enumerate((w1, w2)):
                bias[i] = fb["static_v"] * np.sign(u_c[i]) if abs(w) < fb["threshold_rad_s"] else fb["coulomb_v"] * np.sign(w)
        u = u_c + bias + np.asarray(d, dtype=float)
        xc_next = np.concatenate([xt_n, xv_n, [c1, c2, r1n, r2n, v_ref, timer_new, g_v, g_t]])
        return xc_next, u

    def run(self, xc0: np.ndarray, meas: np.ndarray, ref: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The commands ``u`` (N, 2) over a record of measurements (N, 5), references (N, 2), injections (N, 2)."""
        xc = np.asarray(xc0, dtype=float)[:self.n_states]
        out = np.empty((len(meas), 2))
        for k in range(len(meas)):
            xc, out[k] = self.step(xc, meas[k], ref[k], d[k])
        return out
