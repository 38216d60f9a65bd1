"""Tunable parameters of a controller design: which numbers of `design/*.toml` a tuner may move.

A parameter is addressed in a spec by its loop and a path in that loop's sections:

- ``gain``: the loop gain;
- ``SECTION.zeros[i].QUANTITY`` / ``SECTION.poles[i].QUANTITY``: factor ``i`` (after expanding
  ``count``) of the named section, where QUANTITY is the factor's own form: ``rad_s`` (or ``hz``)
  for a real root, ``freq_hz`` and ``re_over_im`` for a complex pair written as in eq. (20)
  (``z = -2 pi f (q +- j)``: the notch frequency and, through q, its depth and width), or
  ``wn_rad_s`` and ``zeta``.

All tuned values are positive; the tuners work on their logarithms. `apply` writes values back
into a new `ControllerDesign` (validated and with its prewarp frequencies recomputed by
`tapeid.control._design`).
"""

from __future__ import annotations

__all__ = ["TunableParameter", "apply", "current_value"]

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

from tapeid.control import LOOPS, ControllerDesign, Factor, LoopDesign, design_from_dict, design_to_dict
from tapeid.errors import ParameterError

_PATH = re.compile(r"^(?P<section>[^.\[\]]+)\.(?P<kind>zeros|poles)\[(?P<index>\d+)\]\.(?P<quantity>\w+)$")
REAL_QUANTITIES = ("rad_s", "hz")
PAIR_QUANTITIES = ("freq_hz", "re_over_im", "wn_rad_s", "zeta")


@dataclass(frozen=True)
class TunableParameter:
    """One tuned number: ``loop``/``path``, bounds and start, all in the path's own unit."""

    loop: str
    path: str
    lower: float
    upper: float
    start: float
    section: str | None = None
    kind: str | None = None
    index: int = 0
    quantity: str = "gain"

    @property
    def key(self) -> str:
        return f"{self.loop}.{self.path}"


def loop_of(design: ControllerDesign, loop: str) -> LoopDesign:
    return design.loops[loop]


def factor_quantities(f: Factor) -> dict[str, float]:
    """Every way of writing factor ``f``: rad_s/hz (real), or freq_hz, re_over_im, wn_rad_s, zeta."""
    if f.zeta is None:
        return {"rad_s": f.wn, "hz": f.wn / (2 * math.pi)}
    out = {"wn_rad_s": f.wn, "zeta": f.zeta}
    if 0.0 <= f.zeta < 1.0:
        root = math.sqrt(1.0 - f.zeta**2)
        out.update(freq_hz=f.wn * root / (2 * math.pi), re_over_im=f.zeta / root)
    return out


def current_value(design: ControllerDesign, p: TunableParameter) -> float:
    """The value of ``p`` in ``design``."""
    loop = loop_of(design, p.loop)
    if p.section is None:
        return loop.gain
    sec = next(s for s in loop.sections if s.name == p.section)
    return factor_quantities(getattr(sec, p.kind)[p.index])[p.quantity]


def resolve(design: ControllerDesign, loop: str, path: str, where: str) -> TunableParameter:
    """A `TunableParameter` for ``path`` in ``design`` (start = its value there), bounds unset.

    Raises `ParameterError` naming ``where`` for an unknown loop, section, factor or quantity.
    """
    if loop not in LOOPS:
        raise ParameterError(f"{where}: unknown loop {loop!r}; valid loops are {list(LOOPS)}")
    ld = loop_of(design, loop)
    if path == "gain":
        return TunableParameter(loop, path, math.nan, math.nan, ld.gain)
    m = _PATH.match(path)
    if not m:
        raise ParameterError(f"{where}: {path!r} is not a tunable parameter; expected 'gain' or "
                             "'SECTION.zeros[i].QUANTITY' / 'SECTION.poles[i].QUANTITY'")
    names = [s.name for s in ld.sections]
    if m["section"] not in names:
        raise ParameterError(f"{where}: the start design's {loop} has no section {m['section']!r}; it has {names}")
    sec = ld.sections[names.index(m["section"])]
    factors = getattr(sec, m["kind"])
    i = int(m["index"])
    if i >= len(factors):
        raise ParameterError(f"{where}: section {sec.name!r} has {len(factors)} {m['kind']}; index {i} is out of range")
    f = factors[i]
    q = m["quantity"]
    valid = factor_quantities(f)
    if f.at_origin or q not in valid:
        what = "the integrator (fixed)" if f.at_origin else ("a real root" if f.zeta is None else "a complex pair")
        raise ParameterError(f"{where}: {m['kind']}[{i}] of section {sec.name!r} is {what}; "
                             f"{q!r} is not tunable there" + ("" if f.at_origin else f" (valid: {sorted(valid)})"))
    if f.zeta is not None and not (0.0 < f.zeta < 1.0) and q in ("freq_hz", "re_over_im"):
        raise ParameterError(f"{where}: the pair is not underdamped; use wn_rad_s/zeta")
    return TunableParameter(loop, path, math.nan, math.nan, valid[q], sec.name, m["kind"], i, q)


def _new_factor(f: Factor, changes: Mapping[str, float]) -> Factor:
    if f.zeta is None:
        w = changes.get("rad_s", 2 * math.pi * changes["hz"] if "hz" in changes else f.wn)
        return Factor(float(w))
    q = factor_quantities(f)
    if "freq_hz" in changes or "re_over_im" in changes:
        fr = changes.get("freq_hz", q.get("freq_hz"))
        r = changes.get("re_over_im", q.get("re_over_im"))
        return Factor(2 * math.pi * fr * math.sqrt(1 + r * r), r / math.sqrt(1 + r * r))
    return Factor(float(changes.get("wn_rad_s", f.wn)), float(changes.get("zeta", f.zeta)))


def apply(design: ControllerDesign, params: Sequence[TunableParameter], values: Sequence[float],
          name: str | None = None) -> ControllerDesign:
    """``design`` with ``params`` set to ``values``; validated by the design schema.

    Raises `ParameterError` if the values make an invalid design (e.g. a corner beyond Nyquist).
    """
    loops = {lp: loop_of(design, lp) for lp in LOOPS}
    for lp in LOOPS:
        ld = loops[lp]
        mine = [(p, float(v)) for p, v in zip(params, values) if p.loop == lp]
        gain = next((v for p, v in mine if p.section is None), ld.gain)
        sections = []
        for s in ld.sections:
            groups = {}
            for kind in ("zeros", "poles"):
                factors = list(getattr(s, kind))
                for i, f in enumerate(factors):
                    ch = {p.quantity: v for p, v in mine if p.section == s.name and p.kind == kind and p.index == i}
                    if ch:
                        factors[i] = _new_factor(f, ch)
                groups[kind] = tuple(factors)
            sections.append(replace(s, zeros=groups["zeros"], poles=groups["poles"]))
        loops[lp] = replace(ld, gain=gain, sections=tuple(sections))
    new = replace(design, tension_loop=loops["tension_loop"], velocity_loop=loops["velocity_loop"],
                  name=name or design.name)
    table = design_to_dict(new)
    for lp in LOOPS:  # recompute the prewarp frequencies and validate, as for a file
        table[lp].pop("numerator")
        table[lp].pop("denominator")
    return design_from_dict(table, f"<tuned design {new.name}>")
