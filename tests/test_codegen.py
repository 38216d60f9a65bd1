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


def test_a_function_of_more_values_than_the_stack_holds_keeps_them_on_the_heap(cache, monkeypatch):
    """Beyond `STACK_SCALARS` values the parts share a heap array (freed after), same numbers."""
    import tapeid.model._codegen as codegen

    monkeypatch.setattr(codegen, "STACK_SCALARS", 100)
    f = _long_function()
    split = split_functions(generated_source(f))
    assert "malloc(" in split and "free(a);" in split
    g = compiled(f)
    x = np.array([0.3, -1.2])
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(f(x), g(x)))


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


def test_the_logs_chain_runs_as_many_threads_as_openmp_is_given_with_the_same_numbers(monkeypatch):
    """The compiled chain of the logs fit (one window per thread) takes ``OMP_NUM_THREADS`` when it
    is set (a worker's environment: one thread, a process per core already) and gives the same
    numbers to the bit with one thread or two."""
    from tapeid.ident._logs_chain import SensitivityStep, chain_threads
    from tapeid.model import OperatingPoint, PlantParameters, TransportModel, trim

    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert chain_threads() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "4,2")  # a nested setting: one per core
    assert chain_threads() == (os.cpu_count() or 1)
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert chain_threads() == (os.cpu_count() or 1)
    model = TransportModel()
    plant = PlantParameters()
    p = model.parameter_vector(plant)
    x0, u0 = trim(model, plant, OperatingPoint(), p)
    R, W, nd = 4, 200, 5
    rng = np.random.default_rng(2)
    step = SensitivityStep.of(model, 0.002, 4, nd)
    assert step.chain is not None or (shutil.which("cc") or shutil.which("gcc")) is None  # the compiled chain
    args = dict(x0=np.repeat(x0[None], R, axis=0), S0=1e-3 * rng.normal(size=(R, model.n_states, nd)),
                u_prev=u0 + 0.02 * rng.normal(size=(R, W, 2)), u_now=u0 + 0.02 * rng.normal(size=(R, W, 2)), p=p,
                dP=1e-3 * rng.normal(size=(len(p), nd)), frac=0.0, dfrac=np.zeros(nd), g=0.0, dg=np.zeros(nd))
    runs = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("OMP_NUM_THREADS", threads)
        runs[threads] = step.run(**args)
    assert all(np.array_equal(a, b) for a, b in zip(runs["1"], runs["2"]))
    assert float(np.ptp(runs["1"][1][..., 1])) > 1e-4  # the inputs moved the tension: a real comparison
