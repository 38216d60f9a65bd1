"""Physical parameters of the transport (paper Table II) and operating points.

`PlantParameters` holds the nominal physics in SI units. It is built from a dataset's ``[plant]``
table (``shared/spec/dataset-format.md``); a missing key takes the Table II value. Every value is
checked against its allowed range on construction, so that no model is ever built on a negative
inertia or a hub larger than the full reel.
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_OPERATING_POINT",
    "OperatingPoint",
    "PARAMETER_SPECS",
    "ParameterSpec",
    "PlantParameters",
]

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from types import MappingProxyType

from tapeid.errors import ParameterError


@dataclass(frozen=True)
class ParameterSpec:
    """Name, unit, range and meaning of one physical parameter."""

    name: str
    unit: str
    default: float | None
    lower: float
    upper: float
    description: str

    def check(self, value: object, source: str) -> float:
        """Return ``value`` as a float, or raise `ParameterError` naming key, value and range."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(
                f"{source}: '{self.name}' = {value!r} is not a number; expected a {self.description} "
                f"in [{self.lower:g}, {self.upper:g}] {self.unit}"
            )
        value = float(value)
        if not (math.isfinite(value) and self.lower <= value <= self.upper) or value <= 0.0:
            raise ParameterError(
                f"{source}: '{self.name}' = {value!r} is outside its allowed range; expected a "
                f"{self.description} in ({max(self.lower, 0.0):g}, {self.upper:g}] {self.unit}"
            )
        return value


# Table II of the paper; the ranges are generous physical bounds (positive, and no more than
# a few orders of magnitude from the prototype's values).
PARAMETER_SPECS: dict[str, ParameterSpec] = {
    s.name: s
    for s in (
        ParameterSpec("density", "kg/m^3", 1607.0, 1e-3, 1e5, "tape density"),
        ParameterSpec("modulus", "N/m^2", 8.29e9, 1e3, 1e13, "tape elastic modulus"),
        ParameterSpec("thickness", "m", 10e-6, 1e-9, 1e-3, "tape thickness (epsilon)"),
        ParameterSpec("width", "m", 8e-3, 1e-5, 1.0, "tape width"),
        ParameterSpec("span", "m", 0.33, 1e-3, 100.0, "unsupported tape length"),
        ParameterSpec("K", "N/m", None, 1e-3, 1e9, "tape spring constant"),
        ParameterSpec("D", "N s/m", 2.0, 1e-9, 1e6, "tape damping coefficient"),
        ParameterSpec("r_inner", "m", 9.75e-3, 1e-5, 10.0, "empty-reel (hub) radius"),
        ParameterSpec("r_outer", "m", 21.2e-3, 1e-5, 10.0, "full-reel radius"),
        ParameterSpec("J_m", "kg m^2", 103.5e-7, 1e-12, 1e3, "motor plus empty-reel inertia"),
        ParameterSpec("Kt", "N m/V", 24.8e-3, 1e-9, 1e3, "torque constant including the amplifier gain"),
        ParameterSpec("beta", "N m s/rad", 1.03e-4, 1e-12, 1e3, "viscous friction coefficient"),
    )
}
#: The Table II value of every parameter that has one (K has none: it follows from the tape).
_TABLE_II = MappingProxyType({name: s.default for name, s in PARAMETER_SPECS.items() if s.default is not None})


@dataclass(frozen=True)
class PlantParameters:
    """Nominal physical parameters of the transport, SI units (paper Table II).

    Attributes
    ----------
    density : float
        Tape density t_rho [kg/m^3].
    modulus : float
        Tape elastic modulus t_em [N/m^2].
    thickness : float
        Tape thickness epsilon [m]; the radius changes by one thickness per revolution (eqs. 1-2).
    width : float
        Tape width t_w [m].
    span : float
        Unsupported tape length t_l [m].
    K : float
        Tape spring constant [N/m]; ``modulus*thickness*width/span`` unless given.
    D : float
        Tape damping coefficient [N s/m].
    r_inner, r_outer : float
        Empty-reel (hub) and full-reel radii [m].
    J_m : float
        Inertia of a motor plus its empty reel [kg m^2].
    Kt : float
        Torque constant including the amplifier gain [N m/V].
    beta : float
        Viscous friction of each motor [N m s/rad].
    """

    density: float = _TABLE_II["density"]
    modulus: float = _TABLE_II["modulus"]
    thickness: float = _TABLE_II["thickness"]
    width: float = _TABLE_II["width"]
    span: float = _TABLE_II["span"]
    K: float = _TABLE_II["modulus"] * _TABLE_II["thickness"] * _TABLE_II["width"] / _TABLE_II["span"]
    D: float = _TABLE_II["D"]
    r_inner: float = _TABLE_II["r_inner"]
    r_outer: float = _TABLE_II["r_outer"]
    J_m: float = _TABLE_II["J_m"]
    Kt: float = _TABLE_II["Kt"]
    beta: float = _TABLE_II["beta"]

    def __post_init__(self) -> None:
        self._validate("PlantParameters")

    def _validate(self, source: str) -> None:
        for f in fields(self):
            PARAMETER_SPECS[f.name].check(getattr(self, f.name), source)
        if self.r_outer <= self.r_inner:
            raise ParameterError(
                f"{source}: 'r_outer' = {self.r_outer!r} must exceed 'r_inner' = {self.r_inner!r} [m]"
            )

    @classmethod
    def table_ii(cls) -> PlantParameters:
        """The paper's Table II values, with K = 2000 N/m as the table states."""
        return cls(K=2000.0)

    @classmethod
    def from_table(cls, table: Mapping[str, object] | None, source: str = "[plant]") -> PlantParameters:
        """Build from a dataset's ``[plant]`` table; missing keys take the Table II value.

        K, when absent, is computed as ``modulus*thickness*width/span`` from the (possibly
        overridden) tape properties, as the dataset format prescribes.

        Raises
        ------
        ParameterError
            For an unknown key, a non-numeric, zero or negative value, or r_outer <= r_inner; the
            message names ``source``, the key, the value and the allowed range.
        """
        table = dict(table or {})
        unknown = sorted(set(table) - set(PARAMETER_SPECS))
        if unknown:
            raise ParameterError(
                f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; valid keys are "
                f"{', '.join(PARAMETER_SPECS)}"
            )
        values = {}
        for name, spec in PARAMETER_SPECS.items():
            if name in table:
                values[name] = spec.check(table[name], source)
        base = cls()
        merged = {f.name: values.get(f.name, getattr(base, f.name)) for f in fields(cls)}
        if "K" not in values:
            merged["K"] = merged["modulus"] * merged["thickness"] * merged["width"] / merged["span"]
        if merged["r_outer"] <= merged["r_inner"]:
            raise ParameterError(
                f"{source}: 'r_outer' = {merged['r_outer']!r} must exceed 'r_inner' = "
                f"{merged['r_inner']!r} [m]"
            )
        return cls(**merged)

    @property
    def K_J(self) -> float:
        """Inertia coefficient K_J = t_rho t_w pi / 2 [kg/m^2] of eq. (3)."""
        return self.density * self.width * math.pi / 2.0

    def with_values(self, **changes: float) -> PlantParameters:
        """A copy with some values replaced (validated)."""
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """All values by name, SI units."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def check_radius(self, name: str, value: float, source: str = "operating point") -> float:
        """Refuse a reel radius outside [r_inner, r_outer]."""
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParameterError(f"{source}: '{name}' = {value!r} is not a number; expected metres")
        if not (self.r_inner <= value <= self.r_outer):
            raise ParameterError(
                f"{source}: '{name}' = {value!r} m is outside the reel, expected a radius in "
                f"[r_inner, r_outer] = [{self.r_inner:g}, {self.r_outer:g}] m"
            )
        return float(value)


@dataclass(frozen=True)
class OperatingPoint:
    """A steady operating point: reel radii [m], tape speed [m/s] and tension [N].

    The tension must be positive: the linearisation is taken on the taut branch of eq. (9).
    """

    r1: float = 13e-3  # the paper's Fig. 4 point: r1 = 13 mm, r2 = 19 mm, 5 m/s, 0.28 N
    r2: float = 19e-3
    speed: float = 5.0
    tension: float = 0.28

    def validated(self, params: PlantParameters, source: str = "operating point") -> OperatingPoint:
        """Return self after checking radii and tension against ``params``."""
        params.check_radius("r1", self.r1, source)
        params.check_radius("r2", self.r2, source)
        if not isinstance(self.speed, (int, float)) or not math.isfinite(self.speed):
            raise ParameterError(f"{source}: 'speed' = {self.speed!r} is not a finite number [m/s]")
        if not isinstance(self.tension, (int, float)) or not math.isfinite(self.tension) or self.tension <= 0:
            raise ParameterError(
                f"{source}: 'tension' = {self.tension!r} N is refused; expected a positive tension "
                "(the tape carries no compression, eq. (9))"
            )
        return self


#: The operating point of the paper's measurements (Fig. 4, Table I): r1 = 13 mm, r2 = 19 mm,
#: 5 m/s, 0.28 N. Every default radius, speed and tension of the commands, the lab and the
#: report is this one.
DEFAULT_OPERATING_POINT = OperatingPoint()
