"""Faults of the transport that need the physics (section V), as extensions of the one model.

Only stiction at the guides needs a new law; the other faults of the lab are switched parameters
or measurement-side changes (`tapeid.lab._closedloop.FAULT_ROWS`).

`GuideStiction`: the tape drags on a guide between the reels, with the dry-friction force
``F = engaged F_s tanh(V/v_s)`` opposing its motion (V of eq. (10)). The guide and the tension
sensor post sit on reel 2's side, so the tension there, which the sensor reads and which reel 2
winds against, is ``T + F``: eq. (7)'s tension torque becomes ``(T + F) r2`` (through the friction
stage) and the measured tension ``T + F``. At rest F = 0; as the tape starts to move the force
appears at once (v_s small), the "higher tension transients during start-up" of section V-B.
``engaged`` (0 or 1) lets the lab switch the fault on at a time.
"""

from __future__ import annotations

import casadi as ca

from tapeid.model._physics import BuildContext, Effect, EffectParameter


class GuideStiction(Effect):
    """Dry friction of the tape on a guide on reel 2's side of the span (see the module docstring)."""

    name = "guide_stiction"
    description = "tape drags on a guide: the take-up side and the sensor see T + F_s tanh(V/v_s)"
    parameters = (
        EffectParameter("F_s", "N", 0.35, 0.0, 5.0, "friction force of the tape on the guide"),
        EffectParameter("v_s", "m/s", 0.05, 1e-3, 1.0, "smoothing speed of the dry friction"),
        EffectParameter("engaged", "-", 1.0, 0.0, 1.0, "1: the fault is present, 0: absent"),
    )
    #: The parameter the lab switches at the fault time.
    switch = "engaged"

    def _force(self, ctx: BuildContext):
        s = ctx.state
        V = (s["r1"] * s["omega1"] + s["r2"] * s["omega2"]) / 2  # eq. (10)
        return ctx.param(self, "engaged") * ctx.param(self, "F_s") * ca.tanh(V / ctx.param(self, "v_s"))

    def friction_torque(self, ctx: BuildContext) -> None:
        f1, f2 = ctx.friction_torque
        ctx.friction_torque = [f1, f2 + self._force(ctx) * ctx.state["r2"]]  # reel 2 winds against T + F

    def measured_tension(self, ctx: BuildContext) -> None:
        ctx.measured_tension = ctx.measured_tension + self._force(ctx)

    def __repr__(self) -> str:
        return "GuideStiction()"


__all__ = ["GuideStiction"]
