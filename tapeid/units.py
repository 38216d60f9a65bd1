"""Numbers as an engineer reads them: engineering units and the digits the uncertainty supports.

What a person reads (the reprs, the terminal) shows delays and lags in ms (a time of 0.1 s or more,
such as the air film's build-up, in s), lengths in mm (a reel radius; below 1 mm, a tape thickness or a
reel's eccentricity, in µm), ratios and shrinks in per cent, phases wrapped to (-180, 180] degrees,
and each value with as many digits as its standard error supports: ``2.017 ± 0.007 ms``, not
``0.002017 ± 7.011e-06 s``. The JSON files keep SI units and full precision; this module is for text only.

The digits follow the rounding rule of the Particle Data Group (Review of Particle Physics,
"Introduction: rounding"): the three leading digits of the error decide its significant digits —
100 to 354: two; 355 to 949: one; 950 to 999: rounded up to 1000, two — and the value is rounded
to the same decimal place.
"""

from __future__ import annotations

import math
from decimal import ROUND_HALF_UP, Decimal

#: SI unit -> (factor, unit shown): the unit an engineer reads for it. Times (delays, lags) in
#: ms, lengths (radii) in mm, dimensionless ratios in %; the rest as they are (`display_unit` moves
#: a time of 0.1 s or more to s and a length below 1 mm to µm, one of 1 m or more to m).
DISPLAY_UNITS = {"s": (1e3, "ms"), "m": (1e3, "mm"), "-": (1e2, "%"), "1": (1e2, "%"), "": (1e2, "%"),
                 "rad": (180 / math.pi, "°")}
#: At or above this time [s] a time is shown in s: a build-up or a record length, not a delay
#: (0.42 ± 0.13 s reads better than 420 ± 130 ms; 98 ms stays in ms).
SECONDS_FROM = 0.1
#: Below this length [m] a length is shown in µm (a tape thickness, an eccentricity: 5 µm, not 0.005 mm).
MICROMETRES_BELOW = 1e-3
#: Significant digits of a value shown without a usable error.
BARE_DIGITS = 4


def display_unit(unit: str, value: float | None = None) -> tuple[float, str]:
    """``(factor, unit shown)`` for a quantity in SI ``unit``: a time below 0.1 s in ms, a length
    in mm, a ratio as %; the unit is chosen by the value (its error is shown in the same unit).

    A time of 0.1 s or more stays in seconds (a build-up, a record length: not a delay); a length
    below 1 mm is in µm, one of 1 m or more in m. Without a value: ms, mm.
    """
    factor, shown = DISPLAY_UNITS.get(unit, (1.0, unit))
    known = value is not None and math.isfinite(value)
    if unit == "s" and known and abs(value) >= SECONDS_FROM:
        return 1.0, "s"
    if unit == "m" and known:
        if abs(value) >= 1.0:
            return 1.0, "m"
        if abs(value) < MICROMETRES_BELOW:
            return 1e6, "µm"
    return factor, shown


def _usable(se: float | None) -> bool:
    return se is not None and math.isfinite(se) and se > 0


def error_decimals(se: float) -> int:
    """The decimal place (digits after the point; negative: tens, hundreds) to which a value with
    standard error ``se`` is shown (the PDG rule, see the module doc)."""
    if not _usable(se):
        raise ValueError(f"error_decimals needs a positive finite standard error, got {se!r}")
    e = math.floor(math.log10(se))
    lead = round(se / 10.0 ** (e - 2))  # the three leading digits, 100..1000
    if lead >= 1000:  # 9.996 -> 1000: one more power of ten
        e, lead = e + 1, 100
    if lead <= 354:
        n = 2
    elif lead <= 949:
        n = 1
    else:  # 950..999 rounds up to 1000: two digits of the next power
        e, n = e + 1, 2
    return n - 1 - e


def fixed(x: float, decimals: int) -> str:
    """``x`` rounded half up to ``decimals`` places (negative: to tens, hundreds), never ``-0``.

    The rounding is of the number as written (its shortest repr), as a person rounds it:
    0.9925 is 99.3 %, not the 99.2 % of its binary value 99.24999....
    """
    q = Decimal(1).scaleb(-decimals)
    r = Decimal(repr(float(x))).quantize(q, rounding=ROUND_HALF_UP)
    if r.is_zero():
        r = abs(r)
    return f"{r:.{max(decimals, 0)}f}"


def significant(x: float, digits: int = BARE_DIGITS) -> str:
    """``x`` to ``digits`` significant digits, in positional notation from 1e-4 to 1e9."""
    if not math.isfinite(x):
        return "—"
    if x == 0:
        return "0"
    e = math.floor(math.log10(abs(x)))
    if not -4 <= e < 9:
        return f"{x:.{digits - 1}e}"
    return fixed(x, digits - 1 - e)


def signed(x: float, decimals: int = 1) -> str:
    """``x`` with its sign always written (``+0.02``, ``-1.3``) and never ``-0.0``."""
    text = fixed(x, decimals)
    return text if text.startswith("-") else f"+{text}"


def quantity_parts(value: float, se: float | None = None, unit: str = "", at_bound: bool = False) -> tuple[str, str, str]:
    """``(value, error, unit)`` texts of a quantity in SI ``unit``, for a table's three columns.

    The error is ``± e`` with the digits of `error_decimals`; ``at its bound`` for an estimate on
    a bound of its fit (its error is not meaningful); ``no error`` without a finite one.
    """
    factor, shown = display_unit(unit, value)
    v = float(value) * factor
    if at_bound:
        return significant(v), "at its bound", shown
    if not _usable(se):
        return significant(v), "no error", shown
    s = float(se) * factor
    d = error_decimals(s)
    return fixed(v, d), f"± {fixed(s, d)}", shown


def quantity(value: float, se: float | None = None, unit: str = "", at_bound: bool = False) -> str:
    """``2.017 ± 0.007 ms``: a value in SI ``unit`` with its standard error, in the unit an engineer reads.

    >>> quantity(0.00201696, 7.011e-6, "s")
    '2.017 ± 0.007 ms'
    >>> quantity(590.566, 0.5106, "N/m")
    '590.6 ± 0.5 N/m'
    >>> quantity(0.9925, None, "-")
    '99.25 % (no error)'
    """
    v, e, u = quantity_parts(value, se, unit, at_bound)
    sep = "" if u in ("", "°") else " "
    if e.startswith("±"):
        return f"{v} {e}{sep}{u}"
    return f"{v}{sep}{u} ({e})"


def percent(ratio: float, decimals: int = 1) -> str:
    """A ratio or a shrink in per cent: ``0.9925`` -> ``99.3 %``."""
    if not math.isfinite(ratio):
        return "—"
    return f"{fixed(100.0 * ratio, decimals)} %"


def wrap_phase(deg: float) -> float:
    """A phase [deg] on (-180, 180] (a phase is only defined modulo one turn)."""
    w = math.fmod(float(deg), 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w + 0.0


def phase(deg: float, decimals: int = 1) -> str:
    """A phase wrapped to (-180, 180] degrees: ``-183.3`` -> ``176.7°``."""
    if not math.isfinite(deg):
        return "—"
    text = fixed(wrap_phase(deg), decimals)
    if text == fixed(-180.0, decimals):  # -180.0 after rounding is +180.0 on (-180, 180]
        text = fixed(180.0, decimals)
    return f"{text}°"


def frequency(hz: float, digits: int = 3) -> str:
    """A frequency: ``22.06`` -> ``22.1 Hz``."""
    return f"{significant(hz, digits)} Hz"


def milliseconds(seconds: float, decimals: int = 2) -> str:
    """A time in ms without an error: ``0.002`` -> ``2.00 ms``."""
    return f"{fixed(seconds * 1e3, decimals)} ms"


__all__ = ["BARE_DIGITS", "DISPLAY_UNITS", "MICROMETRES_BELOW", "SECONDS_FROM", "display_unit", "error_decimals",
           "fixed", "frequency", "milliseconds", "percent", "phase", "quantity", "quantity_parts", "significant", "signed",
           "wrap_phase"]
