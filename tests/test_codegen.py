"""The compile cache (`tapeid.model._codegen`): long generated functions compiled in parts give the
virtual machine's numbers to the bit, and processes that need one library at once compile it once."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tapeid.model._codegen import PART_LINES, compiled, compiled_library, generated_source, split_functions


def _long_function() -> ca.Function:
    """An SX function of some 7000 statements with ~1100 values live at once (CasADi then names its
    locals a0000 ...: the four-digit names must not be read as octal), three outputs."""
    x = ca.SX.sym("x", 2)
    y = [ca.sin(x[0] * k * 1e-3 + x[1]) for k in range(1, 1101)]
    first = sum(v * k for k, v in enumerate(y))  # every y_k computed and kept for the second
    second = sum(v * v / (1 + k) for k, v in reversed(list(enumerate(y))))
    return ca.Function("tapeid_test_long", [x], [first, second, ca.vertcat(*y[:5])])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TAPEID_CACHE", str(tmp_path / "cache"))
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    return tmp_path / "cache"


def test_a_long_function_is_compiled_in_parts_with_the_virtual_machines_numbers(cache):
    f = _long_function()
    text = generated_source(f)
    split = split_functions(text)
    statements = text.count("\n  a")
    assert statements > 10 * PART_LINES
    assert split.count("casadi_f0_part") >= 2 * (statements // PART_LINES)  # each part defined and called
    assert "a0010" in text and "a[10]" in split and "a[0010]" not in split
    g = compiled(f)
    assert g.class_name() == "External" and list(cache.glob("codegen/tapeid_test_long-*.so"))
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=2)
        want, got = f(x), g(x)
        assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(want, got))
        assert abs(float(want[0])) > 1.0  # a real number, not a zero from an unwritten output


def test_a_function_of_another_form_is_left_as_generated():
    x = ca.MX.sym("x", 4)
    f = ca.Function("tapeid_test_mx", [x], [ca.mtimes(ca.DM.ones(4, 4), ca.sin(x))])
    assert split_functions(generated_source(f)) == generated_source(f)
    y = ca.SX.sym("y")
    short = ca.Function("tapeid_test_short", [y], [ca.sin(y)])
    assert split_functions(generated_source(short)) == generated_source(short)


def test_processes_that_need_one_library_at_once_compile_it_once(cache, tmp_path, monkeypatch):
    real = shutil.which("cc") or shutil.which("gcc")
    log = tmp_path / "compiles.log"
    wrapper = tmp_path / "slow-cc"
    wrapper.write_text(f"#!/bin/sh\necho compile >> {log}\nsleep 1\nexec {real} \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    f = _long_function()
    out: list[Path | None] = []
    threads = [threading.Thread(target=lambda: out.append(compiled_library(
        "tapeid_test_once", lambda: generated_source(f), ("-O0",), key="the same library"))) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 3 and out[0] is not None and len(set(out)) == 1 and out[0].exists()
    assert log.read_text().split() == ["compile"]
    assert not [p for p in os.listdir(out[0].parent) if p.endswith(".tmp")]
