"""Every effect defined once (issue 22, item 3): the effect registry is the one table.

Each library effect's `EffectParameter` rows carry what every consumer needs (neutral value,
fit bounds, scale, resolution, unit, evidence, multimodality, the diagnosis's hint); the engine's
slots, the selection's candidates, the logs fit's tables, the diagnosis's tables, the lab's
options and the blind check's draws are derived from it. A toy effect registered inside a test
reaches all of them with no other edit, and no module of the identification, the diagnosis or
the commands names an effect in a string literal of its own.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

import numpy as np
import pytest

import tapeid.model._effects as registry
from tapeid.commands import _effects as effects_command
from tapeid.commands._lab import register as register_lab
from tapeid.diagnose import _adequacy, _blindcheck, _compare, _which
from tapeid.ident import _engine, _fit_logs, _identify, _selection
from tapeid.model import (
    EFFECTS,
    FREQUENCY_RESPONSE,
    LAG_NEUTRAL,
    TIME_DOMAIN,
    BuildContext,
    EffectParameter,
    LibraryEffect,
    PlantParameters,
    build_effects,
    parse_effect_option,
)

ROOT = Path(__file__).resolve().parents[1]
#: The packages that must take every effect name from the registry.
SCANNED = ("tapeid/ident", "tapeid/diagnose", "tapeid/commands")


class ToyLag(LibraryEffect):
    """A second first-order filter on the measured tension, for these tests only."""

    name = "toy_lag"
    description = "a toy low-pass on the measured tension (tests only)"
    parameters = (EffectParameter("tau", "s", 0.004, 1e-4, 0.1, "toy time constant", neutral=LAG_NEUTRAL,
                                  fit_lower=LAG_NEUTRAL, fit_upper=0.03, scale=2e-3, resolution=2e-4,
                                  evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), starts=(5e-3,), probe=2e-3,
                                  absent="no toy lag", hint="a toy: filters T only"),)
    states = ("T_toy",)
    reported = ("tau",)
    blind_ranges = {"tau": (0.002, 0.004)}

    def measured_tension(self, ctx: BuildContext) -> None:
        Tm = ctx.state[f"{self.name}.T_toy"]
        ctx.extra_rhs[f"{self.name}.T_toy"] = (ctx.measured_tension - Tm) / ctx.param(self, "tau")
        ctx.measured_tension = Tm

    def initial_states(self, values, params):
        return {"T_toy": float(values["T"])}


@pytest.fixture
def toy(monkeypatch):
    """The toy effect registered for the duration of one test."""
    monkeypatch.setitem(registry._REGISTRY, ToyLag.name, ToyLag)
    return ToyLag


def test_toy_effect_reaches_every_derived_table_with_no_other_edit(toy):
    assert EFFECTS["toy_lag"] is ToyLag  # every holder of EFFECTS sees the registration
    # the engine and the selection
    assert "toy_lag.tau" in _engine.engine_slots() and "toy_lag" in _engine.engine_effects()
    assert _selection.candidate_slots()["toy_lag"] == ("toy_lag.tau",)
    assert "toy_lag" in _identify.candidates()
    assert _selection.resolution("toy_lag.tau") == 2e-4
    assert _selection.extra_starts("toy_lag.tau") == (5e-3,)
    plant = PlantParameters()
    assert _engine.slot_bounds("toy_lag.tau", plant) == (LAG_NEUTRAL, 0.03)
    assert _engine.neutral_value("toy_lag.tau", plant) == LAG_NEUTRAL
    assert _engine.slot_reference("toy_lag.tau", plant) == 2e-3
    assert _engine.slot_unit("toy_lag.tau") == "s"
    # the logs fit
    assert "toy_lag.tau" in _fit_logs.fittable() and "toy_lag" in _fit_logs.candidates()
    assert _fit_logs.probe_value("toy_lag.tau") == 2e-3
    # the diagnosis's tables
    assert "toy_lag" in _adequacy.effects_tested_by(FREQUENCY_RESPONSE)
    assert "toy_lag" in _compare.small_signal_effects()
    assert _adequacy.hint_of("toy_lag") == "a toy: filters T only"
    assert _which.own_block("toy_lag") is None
    # the blind check draws it
    assert _blindcheck.blind_ranges()["toy_lag"] == {"tau": (0.002, 0.004)}
    assert 0.002 <= _blindcheck._draw_params(np.random.default_rng(1), "toy_lag")["tau"] <= 0.004
    # the lab's options: ``--effect toy_lag:tau=...`` parses and builds, ``lab effects`` lists it
    assert parse_effect_option("toy_lag:tau=0.005") == ("toy_lag", {"tau": 0.005})
    effects, values = build_effects(["toy_lag:tau=0.005"])
    assert [e.name for e in effects] == ["toy_lag"] and values == {"toy_lag.tau": 0.005}
    table = {e["name"]: e for e in effects_command.effects_table()}
    assert table["toy_lag"]["parameters"][0]["upper"] == 0.1
    assert "toy_lag" in effects_command.format_effects_table()
    parser = argparse.ArgumentParser()
    register_lab(parser.add_subparsers())
    args = parser.parse_args(["lab", "run", "--design", "d.toml", "--experiment", "steady", "-o", "x",
                              "--effect", "toy_lag:tau=0.005"])
    assert args.effect == ["toy_lag:tau=0.005"]


def test_toy_effect_is_gone_after_its_test():
    assert "toy_lag" not in EFFECTS and "toy_lag.tau" not in _engine.engine_slots()


def test_the_tables_at_import_are_the_registry_s():
    # the module constants kept for the public API equal what the functions derive now
    assert _engine.SLOTS == _engine.engine_slots() and _selection.CANDIDATE_SLOTS == _selection.candidate_slots()
    assert _identify.CANDIDATES == _identify.candidates() and _fit_logs.FITTABLE == _fit_logs.fittable()
    assert _blindcheck.RANGES == _blindcheck.blind_ranges()
    # and every fit bound of a slot lies where the engine can hold it: a neutral value inside its bounds
    for slot in _engine.SLOTS[len(_engine.NOMINAL_SLOTS):]:
        lo, hi = _engine.slot_bounds(slot, PlantParameters())
        assert lo <= _engine.neutral_value(slot, PlantParameters()) <= hi, slot


def test_fit_bounds_are_explicit_where_they_differ_from_the_library():
    # the engine bounds the lags and delays tighter than the library simulates: fields, not disagreements
    for name in ("sensor_lag", "transport_delay", "measurement_delay"):
        q = EFFECTS[name].parameters[0]
        assert q.fit_bounds != (q.lower, q.upper) and (q.fit_lower is not None or q.fit_upper is not None)
    assert EFFECTS["sensor_lag"].parameters[0].fit_bounds == (LAG_NEUTRAL, 0.05)
    assert EFFECTS["transport_delay"].parameters[0].fit_bounds == (0.0, 0.02)
    with pytest.raises(Exception, match="unknown evidence"):
        EffectParameter("x", "-", 1.0, 0.0, 2.0, "x", evidence=("hearsay",))


def _names_in_literals(path: Path, names: set[str]) -> list[str]:
    """``file:line: 'literal'`` for every string constant (f-string parts included, docstrings
    excluded) that is an effect name, or starts with one followed by '.' or ':' (a key or an
    option: ``"sensor_lag.tau"``, ``f"reel_eccentricity.e{i}"``, ``"air_entrainment:K_eff=600"``)."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docstrings.add(id(first.value))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            v = node.value
            if any(v == n or v.startswith(n + ".") or v.startswith(n + ":") for n in names):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {v!r}")
    return found


def test_no_effect_name_is_a_string_literal_outside_the_registry():
    names = set(EFFECTS)
    found = [hit for pkg in SCANNED for path in sorted((ROOT / pkg).glob("*.py"))
             for hit in _names_in_literals(path, names)]
    assert not found, "effect names written by hand (take them from the registry):\n" + "\n".join(found)


def test_the_scan_finds_what_it_looks_for(tmp_path):
    # the scanner itself: a name, a key and an option are found; a docstring and prose are not
    probe = ROOT / "tests" / "_registry_probe.py"
    try:
        probe.write_text('"""sensor_lag in a docstring."""\nA = "sensor_lag"\nB = f"reel_eccentricity.e{1}"\n'
                         'C = "air_entrainment:K_eff=600"\nD = "the sensor_lag of a run"\n')
        hits = _names_in_literals(probe, set(EFFECTS))
    finally:
        probe.unlink()
    assert sorted(h.split(": ", 1)[1] for h in hits) == ["'air_entrainment:K_eff=600'", "'reel_eccentricity.e'",
                                                          "'sensor_lag'"]
