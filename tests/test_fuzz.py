"""Property-based fuzzing of the readers (issue 14, item 7).

Hypothesis mutates valid inputs (a small dataset's ``dataset.toml`` and CSV, ``design/paper.toml``,
``design/tune.toml``): keys removed, renamed or added, values replaced by any TOML value (NaN, huge
integers, strings, arrays, tables), text inserted, cut or replaced by bytes that are not UTF-8, CSV
cells, rows and headers broken. Each input must be read, or refused with a `TapeidError` (a named
reason); nothing else may escape and none may take more than a second (Hypothesis's deadline).
Every test counts the inputs it tried; together they are well over 1,000 (`MIN_EXAMPLES` each).
"""

from __future__ import annotations

import copy
import functools
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import tomli_w
from conftest import PAPER_DESIGN, TUNE_SPEC

from tapeid.control import load_design
from tapeid.data import load_dataset, write_dataset
from tapeid.errors import TapeidError
from tapeid.files import read_json_object
from tapeid.tune import load_spec

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

EXAMPLES = 400
MIN_EXAMPLES = 350
COUNTS: dict[str, int] = {}


def _base_dataset() -> tuple[str, str]:
    with tempfile.TemporaryDirectory() as d:
        t = np.arange(32) / 500.0
        cols = {"t": t, "u1": np.sin(t), "u2": np.cos(t), "omega1": 380 + 0 * t, "omega2": -260 + 0 * t,
                "T": 0.28 + 0 * t, "d1": 0 * t}
        write_dataset(Path(d) / "ds", "fuzz", 500.0, [({"file": "run-00.csv", "kind": "noise_injection",
                                                        "r1": 0.013, "r2": 0.019}, cols)],
                      plant={"K": 600.0}, operating_point={"speed": 5.0, "tension": 0.28}, notes="fuzz base")
        return (Path(d) / "ds" / "dataset.toml").read_text(), (Path(d) / "ds" / "run-00.csv").read_text()


@functools.cache
def fuzz_inputs() -> SimpleNamespace:
    """What the fuzz draws with, built on its first use rather than when the tests are collected
    (Hypothesis and the base dataset cost most of a second): the settings (`EXAMPLES` each), the
    strategy of any TOML value and the valid texts it mutates."""
    from hypothesis import HealthCheck, settings  # here, not at the top: the collection does not pay for it
    from hypothesis import strategies as st  # (idem)

    scalars = (st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
               | st.text(max_size=12) | st.sampled_from(["", "noise_injection", "run-00.csv", "tapeid-dataset/1",
                                                         "../../etc/passwd", "run-00.csv\x00"]))
    values = st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(min_size=1, max_size=6),
                                                                                        c, max_size=3), max_leaves=6)
    dataset_toml, run_csv = _base_dataset()
    return SimpleNamespace(settings=settings(max_examples=EXAMPLES, deadline=1000, derandomize=True, database=None,
                                             suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]),
                           values=values, dataset_toml=dataset_toml, run_csv=run_csv,
                           design_toml=PAPER_DESIGN.read_text(), spec_toml=TUNE_SPEC.read_text())


def _paths(doc, prefix=()):
    """Every (container, key) of a parsed TOML document, depth first."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        out.append((prefix, k))
        if isinstance(v, (dict, list)):
            out += _paths(v, prefix + (k,))
    return out


def _get(doc, prefix):
    for k in prefix:
        doc = doc[k]
    return doc


def mutate_toml(data, text: str) -> bytes:
    """A mutated TOML document: structure edits on the parsed table, or raw text/byte edits."""
    from hypothesis import strategies as st  # here, not at the top: the collection does not pay for it

    kind = data.draw(st.sampled_from(["structure", "structure", "structure", "text", "bytes"]))
    if kind == "structure":
        doc = copy.deepcopy(tomllib.loads(text))
        for _ in range(data.draw(st.integers(1, 4))):
            paths = _paths(doc)
            op = data.draw(st.sampled_from(["delete", "replace", "rename", "add"]))
            prefix, key = data.draw(st.sampled_from(paths))
            parent = _get(doc, prefix)
            if op == "add":
                target = parent if isinstance(parent, dict) else doc
                target[data.draw(st.text(min_size=1, max_size=8))] = data.draw(fuzz_inputs().values)
            elif op == "delete":
                del parent[key]
            elif op == "replace":
                parent[key] = data.draw(fuzz_inputs().values)
            elif isinstance(parent, dict):
                parent[str(key) + data.draw(st.sampled_from(["x", "_", "s", "X"]))] = parent.pop(key)
        try:
            return tomli_w.dumps(doc).encode("utf-8")
        except (TypeError, ValueError):  # a document TOML cannot hold (the generator's, not the reader's, limit)
            return text.encode("utf-8")
    raw = text.encode("utf-8")
    pos = data.draw(st.integers(0, len(raw)))
    if kind == "text":
        cut = data.draw(st.integers(0, 40))
        return raw[:pos] + data.draw(st.text(max_size=20)).encode("utf-8") + raw[pos + cut:]
    return raw[:pos] + data.draw(st.binary(min_size=1, max_size=8)) + raw[pos:]


def mutate_csv(data, text: str) -> bytes:
    from hypothesis import strategies as st  # here, not at the top: the collection does not pay for it

    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["cell", "cell", "drop", "dup", "header", "truncate", "bytes", "swap"]))
        i = data.draw(st.integers(0, len(lines) - 1)) if lines else 0
        if not lines:
            break
        if op == "cell":
            cells = lines[i].split(",")
            j = data.draw(st.integers(0, len(cells) - 1))
            cells[j] = data.draw(st.sampled_from(["nan", "inf", "", "1e400", "0x10", "1,5", " 3 ", "-0", "1e-320"])
                                 | st.text(max_size=6))
            lines[i] = ",".join(cells)
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "header":
            lines[0] = data.draw(st.sampled_from(["t,u1,u2,omega1,omega2", "t,u1,u2,omega1,omega2,T,T",
                                                  "time,u1,u2,omega1,omega2,T", "", "t;u1;u2;omega1;omega2;T"]))
        elif op == "swap" and len(lines) > 2:
            lines[1], lines[-1] = lines[-1], lines[1]
        elif op == "truncate":
            lines = lines[:i]
    raw = ("\n".join(lines) + "\n").encode("utf-8")
    if data.draw(st.booleans()) and data.draw(st.booleans()):
        pos = data.draw(st.integers(0, len(raw)))
        raw = raw[:pos] + data.draw(st.binary(min_size=1, max_size=4)) + raw[pos:]
    return raw


def _read_or_refuse(read, path) -> None:
    try:
        read(path)
    except TapeidError as exc:
        assert str(exc).strip(), "a refusal must name its reason"
        assert "np.float64" not in str(exc)


def _fuzz(name: str, read_mutated) -> None:
    """``read_mutated(data, folder)`` on every input Hypothesis draws (`fuzz_inputs`), each in a fresh
    temporary folder; at least `MIN_EXAMPLES` of them counted under ``name``."""
    from hypothesis import given  # here, not at the top: the collection does not pay for it
    from hypothesis import strategies as st  # (idem)

    @fuzz_inputs().settings
    @given(st.data())
    def check(data):
        COUNTS[name] = COUNTS.get(name, 0) + 1
        with tempfile.TemporaryDirectory() as d:
            read_mutated(data, Path(d))

    check()
    assert COUNTS[name] >= MIN_EXAMPLES


def test_dataset_reader_reads_or_refuses_every_malformed_dataset():
    from hypothesis import strategies as st  # here, not at the top: the collection does not pay for it

    def read(data, folder):
        ds = folder / "ds"
        ds.mkdir()
        which = data.draw(st.sampled_from(["toml", "csv", "both"]))
        base = fuzz_inputs()
        (ds / "dataset.toml").write_bytes(mutate_toml(data, base.dataset_toml) if which != "csv"
                                          else base.dataset_toml.encode())
        (ds / "run-00.csv").write_bytes(mutate_csv(data, base.run_csv) if which != "toml" else base.run_csv.encode())
        _read_or_refuse(load_dataset, ds)

    _fuzz("dataset", read)


def test_design_reader_reads_or_refuses_every_malformed_design():
    def read(data, folder):
        p = folder / "design.toml"
        p.write_bytes(mutate_toml(data, fuzz_inputs().design_toml))
        _read_or_refuse(load_design, p)

    _fuzz("design", read)


def test_spec_and_fit_readers_read_or_refuse_every_malformed_input():
    from hypothesis import strategies as st  # here, not at the top: the collection does not pay for it

    def read(data, folder):
        (folder / "paper.toml").write_text(fuzz_inputs().design_toml)
        p = folder / "tune.toml"
        p.write_bytes(mutate_toml(data, fuzz_inputs().spec_toml))
        _read_or_refuse(load_spec, p)
        j = folder / "fit.json"
        j.write_bytes(data.draw(st.binary(max_size=30) | st.text(max_size=30).map(str.encode)))
        _read_or_refuse(lambda q: read_json_object(q, "fit", TapeidError), j)

    _fuzz("spec", read)


def test_the_fuzz_tried_over_a_thousand_inputs():
    if len(COUNTS) < 3:
        pytest.skip("run with the three fuzz tests above")
    assert sum(COUNTS.values()) >= 1000, COUNTS
