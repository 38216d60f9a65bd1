"""Controller design files (``tapeid-design/1``): load, validate and save.

A design is the paper's controller of section III written as data (``design/paper.toml``): the
sample rate, the tension and velocity compensators as cascades of factored sections, the tension
sensor gain, the references, the gain schedule, the friction bias of eq. (30) and the radius source
(measured, or computed by eq. (34)). No coefficient lives in code; the lab runs any file of this
schema, and a tuner writes tuned designs in it (each loop then also carries its continuous
``numerator``/``denominator``, which are checked against the sections on load). The run-time
laws the blocks parametrise are plain numpy functions at the end of this module: the gain
schedule's phases (`schedule_phases`, `schedule_gains`), the friction bias of eq. (30)
(`friction_bias_v`) and the radius computation of eq. (34) (`computed_radii`, `update_radii`).

Factor forms (one table each, optional ``count`` for repeated roots):

- ``{ rad_s = w }`` / ``{ hz = f }``: a real root at ``s = -w``, factor ``(s/w + 1)``; ``w = 0``
  is the factor ``s`` (a pole there is the integrator).
- ``{ freq_hz = f, re_over_im = q }``: the complex pair ``z = -2 pi f (q +- j)`` of eq. (20),
  natural frequency ``2 pi f sqrt(1 + q^2)`` and damping ``q / sqrt(1 + q^2)``.
- ``{ wn_rad_s = w, zeta = z }``: the pair ``s^2/w^2 + 2 z s/w + 1``.
"""

from __future__ import annotations

__all__ = [
    "ControllerDesign",
    "Factor",
    "FrictionBias",
    "LOOPS",
    "LoopDesign",
    "PHASES",
    "RadiusSetting",
    "Reference",
    "Schedule",
    "Section",
    "computed_radii",
    "design_from_dict",
    "design_to_dict",
    "design_toml",
    "find_design",
    "friction_bias_v",
    "load_design",
    "schedule_gains",
    "schedule_phases",
    "update_radii",
]

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import tomli_w

from tapeid.errors import ParameterError
from tapeid.files import read_toml
from tapeid.tables import TableReader

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

FORMAT = "tapeid-design/1"
RADIUS_SOURCES = ("measured", "computed")
#: The two loops by name, in the order the paper closes them: the tables of a design file, the
#: `ControllerDesign` attributes and the labels of every loop result (margins, goals, tunables).
LOOPS = ("tension_loop", "velocity_loop")


# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class Factor:
    """One normalised factor of a compensator, unit gain at DC (except the factor ``s``).

    Attributes
    ----------
    wn : float
        Corner or natural frequency [rad/s]; 0 for the factor ``s``.
    zeta : float or None
        Damping of a complex pair; None for a real root.
    """

    wn: float
    zeta: float | None = None
    given: tuple[tuple[str, float], ...] = field(default=(), compare=False, repr=False)

    @property
    def order(self) -> int:
        return 1 if self.zeta is None else 2

    @property
    def at_origin(self) -> bool:
        return self.zeta is None and self.wn == 0.0

    def poly(self) -> np.ndarray:
        """Coefficients in descending powers of s."""
        if self.zeta is None:
            return np.array([1.0, 0.0]) if self.wn == 0.0 else np.array([1.0 / self.wn, 1.0])
        return np.array([1.0 / self.wn**2, 2.0 * self.zeta / self.wn, 1.0])

    @property
    def notch_rad_s(self) -> float:
        """Frequency of least gain of a complex zero pair, ``wn sqrt(1 - 2 zeta^2)`` [rad/s]."""
        if self.zeta is None or self.zeta**2 >= 0.5:
            return self.wn
        return self.wn * math.sqrt(1.0 - 2.0 * self.zeta**2)

    def to_table(self) -> dict[str, float]:
        """The TOML form: the one the file gave (``given``), else ``rad_s``, else the paper's
        ``freq_hz``/``re_over_im`` when it reloads to exactly this factor, else ``wn_rad_s``/
        ``zeta``; so a saved design always reloads bit for bit."""
        if self.given:
            return dict(self.given)
        if self.zeta is None:
            return {"rad_s": self.wn}
        if 0.0 <= self.zeta < 1.0:
            root = math.sqrt(1.0 - self.zeta**2)
            fr, q = self.wn * root / (2 * math.pi), self.zeta / root
            if (2 * math.pi * fr * math.sqrt(1 + q * q), q / math.sqrt(1 + q * q)) == (self.wn, self.zeta):
                return {"freq_hz": fr, "re_over_im": q}
        return {"wn_rad_s": self.wn, "zeta": self.zeta}


@dataclass(frozen=True)
class Section:
    """A biquad (at most two zeros, two poles) of a loop compensator.

    ``prewarp_rad_s`` is the frequency [rad/s] at which its bilinear transform is exact; 0 means
    plain Tustin (``s = 2/T (z-1)/(z+1)``). When the file gives none it is the notch frequency of
    the section's complex zeros, else of its complex poles, else the geometric mean of its real
    nonzero corners (the centre of a lead), else 0.
    """

    name: str
    zeros: tuple[Factor, ...]
    poles: tuple[Factor, ...]
    prewarp_rad_s: float
    prewarp_given: bool = False

    def numerator(self) -> np.ndarray:
        return _product(self.zeros)

    def denominator(self) -> np.ndarray:
        return _product(self.poles)


@dataclass(frozen=True)
class LoopDesign:
    """A continuous compensator ``gain * prod(section)`` (input: loop error, output: v_i or t_i [V])."""

    name: str
    gain: float
    sections: tuple[Section, ...]

    def numerator(self) -> np.ndarray:
        """Continuous numerator, descending powers of s, including ``gain``."""
        num = np.array([self.gain])
        for s in self.sections:
            num = np.polymul(num, s.numerator())
        return num

    def denominator(self) -> np.ndarray:
        den = np.array([1.0])
        for s in self.sections:
            den = np.polymul(den, s.denominator())
        return den

    def frequency_response(self, w_rad_s) -> np.ndarray:
        """C(jw) of the continuous compensator."""
        s = 1j * np.asarray(w_rad_s, dtype=float)
        return np.polyval(self.numerator(), s) / np.polyval(self.denominator(), s)


@dataclass(frozen=True)
class Reference:
    """Raised-cosine speed reference to ``speed_m_s`` over ``rise_time_s``; constant tension [N]."""

    speed_m_s: float = 5.08
    rise_time_s: float = 0.1
    tension_n: float = 0.28


@dataclass(frozen=True)
class Schedule:
    """Gain factors of the loops by phase (stopped, start-up, steady); see `schedule_phases`, `schedule_gains`."""

    velocity_startup_gain: float = 2.0
    velocity_steady_gain: float = 1.0
    tension_stopped_gain: float = 0.25
    tension_startup_gain: float = 1.0
    tension_steady_gain: float = 0.7
    stopped_speed_m_s: float = 0.01
    settle_time_s: float = 0.1


@dataclass(frozen=True)
class FrictionBias:
    """Eq. (30): ``static_v sgn(u)`` for ``|omega| < threshold_rad_s``, else ``coulomb_v sgn(omega)`` [V]."""

    enabled: bool = True
    static_v: float = 0.0732
    coulomb_v: float = 0.0610
    threshold_rad_s: float = 7.12


@dataclass(frozen=True)
class RadiusSetting:
    """Where De and V take the radii from: ``"measured"`` or ``"computed"`` (eq. (34))."""

    source: str = "computed"
    min_tension_n: float = 0.05
    min_speed_rad_s: float = 7.12
    filter_time_s: float = 0.02


@dataclass(frozen=True)
class ControllerDesign:
    """A whole controller design (schema ``tapeid-design/1``)."""

    name: str
    sample_rate_hz: float
    tension_sensor_gain: float
    tension_loop: LoopDesign
    velocity_loop: LoopDesign
    reference: Reference
    schedule: Schedule
    friction_bias: FrictionBias
    radius: RadiusSetting
    description: str = ""

    @property
    def sample_time(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.sample_rate_hz

    @property
    def loops(self) -> Mapping[str, LoopDesign]:
        """The loop compensators by name, in the order the paper closes them: tension, velocity."""
        return MappingProxyType(dict(zip(LOOPS, (self.tension_loop, self.velocity_loop))))


def _product(factors) -> np.ndarray:
    out = np.array([1.0])
    for f in factors:
        out = np.polymul(out, f.poly())
    return out


def _factor(ctx: TableReader, data: Any, where: str, is_pole: bool) -> list[Factor]:
    d = ctx.table(data, where)
    forms = {("rad_s",), ("hz",), ("freq_hz", "re_over_im"), ("wn_rad_s", "zeta")}
    present = tuple(k for k in ("rad_s", "hz", "freq_hz", "re_over_im", "wn_rad_s", "zeta") if k in d)
    unknown = sorted(set(d) - {"rad_s", "hz", "freq_hz", "re_over_im", "wn_rad_s", "zeta", "count"})
    if unknown or present not in forms:
        raise ctx.fail(where, f"a factor is one of {{rad_s}}, {{hz}}, {{freq_hz, re_over_im}}, {{wn_rad_s, zeta}} "
                              f"(optionally with count); got keys {sorted(d)}")
    count = d.get("count", 1)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 2:
        raise ctx.fail(f"{where}.count", f"{count!r}; expected 1 or 2")
    kind = "pole" if is_pole else "zero"
    if present in (("rad_s",), ("hz",)):
        w = ctx.number(d, present[0], where)
        w = w if present == ("rad_s",) else 2 * math.pi * w
        if is_pole and w < 0:
            raise ctx.fail(where, f"unstable block: real {kind} at s = {-w:g} rad/s lies in the right half plane; "
                                  "a pole must satisfy rad_s > 0 (rad_s = 0 is the integrator)")
        f = Factor(w, None, ((present[0], d[present[0]]),))
    else:
        if present == ("freq_hz", "re_over_im"):
            fr = ctx.number(d, "freq_hz", where, 0.0, open_lower=True)
            q = ctx.number(d, "re_over_im", where)
            wn, zeta = 2 * math.pi * fr * math.sqrt(1 + q * q), q / math.sqrt(1 + q * q)
        else:
            wn = ctx.number(d, "wn_rad_s", where, 0.0, open_lower=True)
            zeta = ctx.number(d, "zeta", where)
        if is_pole and zeta <= 0:
            raise ctx.fail(where, f"unstable block: complex {kind} pair with damping {zeta:g} is not in the open "
                                  "left half plane; poles need re_over_im > 0 (zeta > 0)")
        f = Factor(wn, zeta, tuple((k, d[k]) for k in present))
    return [f] * count


def _default_prewarp(zeros: tuple[Factor, ...], poles: tuple[Factor, ...]) -> float:
    for group in (zeros, poles):
        for f in group:
            if f.zeta is not None:
                return f.notch_rad_s
    corners = [f.wn for f in zeros + poles if f.zeta is None and f.wn > 0]
    return float(np.exp(np.mean(np.log(corners)))) if corners else 0.0


def _loop(ctx: TableReader, data: Any, where: str, fs: float) -> LoopDesign:
    d = ctx.table(data, f"[{where}]")
    ctx.keys(d, f"[{where}]", required=("gain", "section"), optional=("numerator", "denominator", "description"))
    gain = ctx.number(d, "gain", f"[{where}]", 0.0, open_lower=True)
    raw = d["section"]
    if not isinstance(raw, list) or not raw:
        raise ctx.fail(f"[{where}]", "expected one or more [[" + where + ".section]] tables")
    sections = []
    for i, sd in enumerate(raw):
        sw = f"[[{where}.section]] #{i + 1}"
        sd = ctx.table(sd, sw)
        ctx.keys(sd, sw, required=("zeros", "poles"), optional=("name", "prewarp_hz"))
        name = sd.get("name", f"section{i + 1}")
        if not isinstance(name, str):
            raise ctx.fail(f"{sw}.name", f"{name!r} is not a string")
        sw = f"[[{where}.section]] '{name}'"
        facs = {}
        for key in ("zeros", "poles"):
            if not isinstance(sd[key], list):
                raise ctx.fail(f"{sw}.{key}", "expected a list of factor tables (may be empty)")
            facs[key] = tuple(f for j, fd in enumerate(sd[key])
                              for f in _factor(ctx, fd, f"{sw}.{key}[{j}]", key == "poles"))
        nz = sum(f.order for f in facs["zeros"])
        npl = sum(f.order for f in facs["poles"])
        if nz > 2 or npl > 2:
            raise ctx.fail(sw, f"has {nz} zeros and {npl} poles; a biquad section holds at most 2 of each")
        if nz > npl:
            raise ctx.fail(sw, f"is improper ({nz} zeros > {npl} poles); a section needs at least as many poles")
        if "prewarp_hz" in sd:
            pw = 2 * math.pi * ctx.number(sd, "prewarp_hz", sw, 0.0, 0.45 * fs)
            given = True
        else:
            pw, given = _default_prewarp(facs["zeros"], facs["poles"]), False
            if pw >= 2 * math.pi * 0.45 * fs:
                raise ctx.fail(sw, f"its notch/corner frequency {pw / 2 / math.pi:g} Hz is too close to Nyquist "
                                   f"({fs / 2:g} Hz) to prewarp at; give prewarp_hz < {0.45 * fs:g}")
        sections.append(Section(name, facs["zeros"], facs["poles"], pw, given))
    n_int = sum(f.at_origin for s in sections for f in s.poles)
    if n_int > 1:
        raise ctx.fail(f"[{where}]", f"unstable block: {n_int} poles at the origin; one integrator is allowed")
    loop = LoopDesign(where, gain, tuple(sections))
    for key, ref in (("numerator", loop.numerator()), ("denominator", loop.denominator())):
        if key in d:
            given = d[key]
            if (not isinstance(given, list) or not given
                    or any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                           for c in given)):
                raise ctx.fail(f"[{where}].{key}", "expected a list of finite coefficients, descending powers of s")
            g = np.trim_zeros(np.asarray(given, float), "f")
            if len(g) != len(ref) or not np.allclose(g, ref, rtol=1e-6, atol=1e-12 * np.max(np.abs(ref))):
                raise ctx.fail(f"[{where}].{key}", f"{list(g)} does not match the sections, which give {list(ref)}")
    return loop


# --------------------------------------------------------------------------- load / save

def design_from_dict(data: Mapping[str, Any], source: str = "<design>") -> ControllerDesign:
    """Validate a parsed design table and build the `ControllerDesign`."""
    ctx = TableReader(source)
    top = ctx.table(data, "top level")
    blocks = LOOPS + ("reference", "schedule", "friction_bias", "radius")
    ctx.keys(top, "top level", required=("format", "name", "sample_rate_hz", "tension_sensor_gain") + blocks,
             optional=("description",))
    if top["format"] != FORMAT:
        raise ctx.fail("format", f"{top['format']!r}; expected {FORMAT!r}")
    if not isinstance(top["name"], str) or not isinstance(top.get("description", ""), str):
        raise ctx.fail("name/description", "expected strings")
    fs = ctx.number(top, "sample_rate_hz", "top level", 1.0, 1e6)
    gs = ctx.number(top, "tension_sensor_gain", "top level", 0.0, open_lower=True)
    tension = _loop(ctx, top["tension_loop"], "tension_loop", fs)
    velocity = _loop(ctx, top["velocity_loop"], "velocity_loop", fs)

    def block(name, cls, limits):
        d = ctx.table(top[name], f"[{name}]")
        ctx.keys(d, f"[{name}]", required=tuple(limits))
        return cls(**{k: ctx.number(d, k, f"[{name}]", lo, hi, open_lower=op) for k, (lo, hi, op) in limits.items()})

    inf = math.inf
    reference = block("reference", Reference, {"speed_m_s": (-inf, inf, False), "rise_time_s": (0.0, inf, True),
                                              "tension_n": (0.0, inf, True)})
    schedule = block("schedule", Schedule, {
        "velocity_startup_gain": (0.0, 100.0, True), "velocity_steady_gain": (0.0, 100.0, True),
        "tension_stopped_gain": (0.0, 100.0, True), "tension_startup_gain": (0.0, 100.0, True),
        "tension_steady_gain": (0.0, 100.0, True), "stopped_speed_m_s": (0.0, inf, False),
        "settle_time_s": (0.0, inf, False)})
    fb = ctx.table(top["friction_bias"], "[friction_bias]")
    ctx.keys(fb, "[friction_bias]", required=("enabled", "static_v", "coulomb_v", "threshold_rad_s"))
    if not isinstance(fb["enabled"], bool):
        raise ctx.fail("[friction_bias].enabled", f"{fb['enabled']!r}; expected true or false")
    friction = FrictionBias(fb["enabled"], *(ctx.number(fb, k, "[friction_bias]", 0.0, 10.0)
                                             for k in ("static_v", "coulomb_v", "threshold_rad_s")))
    rd = ctx.table(top["radius"], "[radius]")
    ctx.keys(rd, "[radius]", required=("source", "min_tension_n", "min_speed_rad_s", "filter_time_s"))
    if rd["source"] not in RADIUS_SOURCES:
        raise ctx.fail("[radius].source", f"{rd['source']!r}; expected one of {list(RADIUS_SOURCES)}")
    radius = RadiusSetting(rd["source"], *(ctx.number(rd, k, "[radius]", 0.0, inf)
                                           for k in ("min_tension_n", "min_speed_rad_s", "filter_time_s")))
    return ControllerDesign(top["name"], fs, gs, tension, velocity, reference, schedule, friction, radius,
                            top.get("description", ""))


def load_design(path: str | os.PathLike) -> ControllerDesign:
    """Read and validate a design file.

    Raises
    ------
    ParameterError
        For a missing file, bad TOML, an unknown or missing key or block, a non-finite number or
        one out of range, a section of more than two zeros/poles, or an unstable block (a pole in
        the right half plane or on the imaginary axis, other than one integrator per loop). The
        message names the file and the key or block, and what is valid.
    """
    path = Path(path)
    return design_from_dict(read_toml(path, "design file", ParameterError), str(path))


def find_design(name: str = "paper.toml") -> Path:
    """The controller design file ``name`` shipped with tapeid (package data, ``tapeid/control/designs``).

    ``paper.toml`` is the paper's controller of section III, the same file as the source tree's
    ``design/paper.toml`` (a test holds them equal); it is what the blind check's lab runs unless
    given another design.
    """
    shipped = resources.files(__package__) / "designs"
    resource = shipped / name
    if not resource.is_file():
        known = sorted(p.name for p in shipped.iterdir() if p.name.endswith(".toml"))
        raise ParameterError(f"no design {name!r} ships with tapeid (it has {', '.join(known)}); pass the design "
                             f"file (--design PATH)")
    # an installed package is a folder of files (not a zip), so the resource is a path on disk
    return Path(str(resource))


def _loop_table(loop: LoopDesign) -> dict[str, Any]:
    sections = []
    for s in loop.sections:
        sd: dict[str, Any] = {"name": s.name, "zeros": [f.to_table() for f in s.zeros],
                              "poles": [f.to_table() for f in s.poles]}
        if s.prewarp_given:
            sd["prewarp_hz"] = s.prewarp_rad_s / (2 * math.pi)
        sections.append(sd)
    return {"gain": loop.gain, "numerator": [float(c) for c in loop.numerator()],
            "denominator": [float(c) for c in loop.denominator()], "section": sections}


def design_to_dict(design: ControllerDesign) -> dict[str, Any]:
    """The TOML table of ``design`` (loops carry their continuous numerator/denominator)."""
    return {
        "format": FORMAT, "name": design.name, "description": design.description,
        "sample_rate_hz": design.sample_rate_hz, "tension_sensor_gain": design.tension_sensor_gain,
        "tension_loop": _loop_table(design.tension_loop), "velocity_loop": _loop_table(design.velocity_loop),
        "reference": asdict(design.reference), "schedule": asdict(design.schedule),
        "friction_bias": asdict(design.friction_bias), "radius": asdict(design.radius),
    }


def design_toml(design: ControllerDesign, source: str = "design") -> str:
    """``design`` as the TOML text of a design file (``tapeid-design/1``).

    The text loads back to an equal design (up to floating-point rounding of the factor
    conversion): it is read back here and refused (`ParameterError` naming ``source``) otherwise,
    so that no file is ever written that tapeid would refuse to read. The edge writes it
    (`tapeid.artefacts.write_design`).
    """
    text = tomli_w.dumps(design_to_dict(design))
    design_from_dict(tomllib.loads(text), source)
    return text


# --------------------------------------------------------------------------- run-time laws of a design
# Plain numpy versions of what the controller does each sample; the lab mirrors them symbolically.

#: Gain-schedule phases, in the order of the integer codes `schedule_phases` returns.
PHASES = ("stopped", "startup", "steady")


def schedule_phases(t_s, v_ref_m_s, schedule: Schedule, change_tol_m_s: float = 1e-9) -> np.ndarray:
    """Phase code (index into `PHASES`) of each sample of a velocity reference (section III-B).

    stopped: ``|v_ref| <= stopped_speed_m_s``; start-up: moving, and ``v_ref`` changed (by more
    than ``change_tol_m_s`` from the previous sample) less than ``settle_time_s`` ago; steady:
    moving, with ``v_ref`` constant for at least ``settle_time_s``. The record is taken as
    constant before its first sample.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_ref_m_s, dtype=float)
    if t.ndim != 1 or v.shape != t.shape or not np.all(np.isfinite(t)) or not np.all(np.isfinite(v)):
        raise ParameterError("schedule_phases: expected finite 1-D t and v_ref of equal length; "
                             f"got {t.shape}, {v.shape}")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("schedule_phases: t must increase strictly")
    changed = np.concatenate([[False], np.abs(np.diff(v)) > change_tol_m_s])
    last = np.maximum.accumulate(np.where(changed, np.arange(t.size), -1))
    since = np.where(last >= 0, t - t[np.maximum(last, 0)], np.inf)
    phase = np.where(since < schedule.settle_time_s, 1, 2)
    return np.where(np.abs(v) <= schedule.stopped_speed_m_s, 0, phase)


def schedule_gains(phase, schedule: Schedule) -> tuple[np.ndarray, np.ndarray]:
    """(velocity factor, tension factor) for phase codes (`PHASES`), section III-B.

    Velocity loop: doubled during start-up ("velocity_startup_gain"), and already so while
    stopped, so that a start begins at the start-up gain; back to the steady factor once settled.
    Tension loop: divided by four when stopped, the start-up factor during start-up, reduced once
    settled. (`tapeid.control._runtime` applies the same targets symbolically.)
    """
    ph = np.asarray(phase)
    if not np.all(np.isin(ph, (0, 1, 2))):
        raise ParameterError(f"schedule_gains: phase codes must be 0, 1, 2 for {list(PHASES)}")
    kv = np.choose(ph, (schedule.velocity_startup_gain, schedule.velocity_startup_gain, schedule.velocity_steady_gain))
    kt = np.choose(ph, (schedule.tension_stopped_gain, schedule.tension_startup_gain, schedule.tension_steady_gain))
    return np.asarray(kv, float), np.asarray(kt, float)


def friction_bias_v(u_v, omega_rad_s, bias: FrictionBias) -> np.ndarray:
    """Eq. (30): the bias [V] added to a motor command ``u`` [V] at reel speed ``omega`` [rad/s].

    ``static_v sgn(u)`` while ``|omega| < threshold_rad_s`` (eq. (28): holds the motor at its
    breakaway point), ``coulomb_v sgn(omega)`` otherwise (Coulomb friction / Kt); 0 if disabled.
    """
    u = np.asarray(u_v, dtype=float)
    w = np.asarray(omega_rad_s, dtype=float)
    if not bias.enabled:
        return np.zeros(np.broadcast(u, w).shape)
    return np.where(np.abs(w) < bias.threshold_rad_s, bias.static_v * np.sign(u), bias.coulomb_v * np.sign(w))


def computed_radii(omega1_rad_s, omega2_rad_s, r1_0_m: float, r2_0_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (32)-(34): reel radii [m] from the speed ratio, conserving the tape cross-section.

    ``r1 = sqrt((r1o^2 + r2o^2) / ((omega1/omega2)^2 + 1))`` (eq. (34)), ``r2 = r1 omega1/omega2``
    (eq. (33)). Needs ``omega2 != 0`` and both reels turning the same way; see `update_radii`.
    """
    w1 = np.asarray(omega1_rad_s, dtype=float)
    w2 = np.asarray(omega2_rad_s, dtype=float)
    if not (r1_0_m > 0 and r2_0_m > 0 and math.isfinite(r1_0_m) and math.isfinite(r2_0_m)):
        raise ParameterError(f"computed_radii: initial radii {r1_0_m!r}, {r2_0_m!r} m; expected positive radii")
    if np.any(w2 == 0) or np.any(w1 * w2 <= 0) or not np.all(np.isfinite(w1 * w2)):
        raise ParameterError("computed_radii: eq. (34) needs both reels turning in the same direction "
                             "(omega1 omega2 > 0); gate the update with update_radii")
    ratio = w1 / w2
    r1 = np.sqrt((r1_0_m**2 + r2_0_m**2) / (ratio**2 + 1.0))  # eq. (34)
    return r1, ratio * r1  # eq. (33)


def update_radii(r_prev_m: tuple[float, float], omega1_rad_s: float, omega2_rad_s: float, tension_n: float,
                 r0_m: tuple[float, float], setting: RadiusSetting, dt_s: float) -> tuple[float, float]:
    """One controller step of the radius computation of Appendix C.

    The radii are recomputed by eq. (34) only while the tension exceeds ``min_tension_n`` and both
    reels turn faster than ``min_speed_rad_s`` in the same direction; ``r1`` is smoothed by a
    first-order filter of time constant ``filter_time_s`` (factor ``dt/(tau + dt)``, none at 0)
    and ``r2`` follows from the conserved area, eq. (32). Otherwise the previous radii are held.
    (`tapeid.control._runtime` does the same symbolically.)
    """
    w1, w2 = float(omega1_rad_s), float(omega2_rad_s)
    if not (tension_n > setting.min_tension_n and min(abs(w1), abs(w2)) > setting.min_speed_rad_s and w1 * w2 > 0):
        return float(r_prev_m[0]), float(r_prev_m[1])
    r1, _ = computed_radii(w1, w2, r0_m[0], r0_m[1])
    a = 1.0 if setting.filter_time_s == 0 else dt_s / (setting.filter_time_s + dt_s)
    r1_f = float(r_prev_m[0] + a * (float(r1) - r_prev_m[0]))
    return r1_f, math.sqrt(max(r0_m[0] ** 2 + r0_m[1] ** 2 - r1_f**2, 1e-12))  # eq. (32)
