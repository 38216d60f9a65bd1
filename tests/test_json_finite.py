"""Every JSON output is finite or explained (issue 24 item 3): no NaN or infinity reaches a JSON
writer; a value that cannot be computed is null with a reason, and the writer refuses a non-finite
number with a message that names the field."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tapeid.atomic import NonFiniteJSONError, dumps_json, write_json
from tapeid.cli import main
from tapeid.control import load_design
from tapeid.data import write_dataset
from tapeid.ident import FitResult
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, steady
from tapeid.lab._experiments import DATASET_COLUMNS
from tapeid.model import PlantParameters

ROOT = Path(__file__).resolve().parents[1]
NOMINAL_NOISE = ROOT / "datasets" / "nominal-noise"
PAPER_FIT_JSON = ROOT / "tests" / "data" / "fit-paper-fig4.json"


def _non_finite(text: str) -> list[str]:
    """The NaN and infinity constants of a JSON text (``json.loads`` accepts them unless told)."""
    seen: list[str] = []
    json.loads(text, parse_constant=seen.append)
    return seen


def _fields(doc, where=""):
    """Every (path, number) of a parsed JSON document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _fields(v, f"{where}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _fields(v, f"{where}[{i}]")
    elif isinstance(doc, float):
        yield where, doc


def test_the_writer_refuses_a_non_finite_number_naming_the_field(tmp_path):
    doc = {"params": {"K": {"value": 2000.0, "se": math.inf}}, "covariance": [[1.0, np.float64("nan")]]}
    with pytest.raises(NonFiniteJSONError, match=r"params\.K\.se = inf, covariance\[0\]\[1\] = nan"):
        dumps_json(doc)
    with pytest.raises(NonFiniteJSONError, match=r"fit\.json: not written: params\.K\.se = inf"):
        write_json(tmp_path / "fit.json", doc)
    assert not (tmp_path / "fit.json").exists()          # the file is left as it was: absent
    assert json.loads(dumps_json({"a": [1, 2.5, None, True]})) == {"a": [1, 2.5, None, True]}


def test_an_infinite_standard_error_is_null_with_its_reason():
    """The producer: a parameter the data carry nothing on (infinite se, an infinite covariance) is
    written as null, and the parameter says why."""
    fit = FitResult.from_json(json.loads(PAPER_FIT_JSON.read_text()))
    n = len(fit.names)
    se = fit.se.copy()
    se[0] = math.inf
    cov = fit.covariance.copy()
    cov[0, :] = cov[:, 0] = math.inf
    broken = FitResult(fit.names, fit.values, se, fit.units, cov, fit.cost, fit.dof, fit.status, fit.plant,
                       fit.effect_params, fit.effects, fit.tension_gain, fit.operating_point, fit.method, fit.hold,
                       fit.velocity_average, se, np.full(n, np.nan), fit.at_bound)
    doc = broken.to_json()
    text = dumps_json(doc)
    assert _non_finite(text) == []
    first = doc["params"][fit.names[0]]
    assert first["se"] is None and "not identifiable" in first["se_reason"]
    assert doc["covariance"][0][0] is None and doc["covariance"][1][1] is not None
    assert "single realisation" in first["se_runs_reason"]


@pytest.fixture(scope="module")
def steady_logs(tmp_path_factory):
    """One 1 s steady run of the Fig. 4 plant (no injection): the lags are not identifiable from it,
    the paths where a bound is unbounded."""
    lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), PAPER_FIG4_EFFECTS)
    res = steady(lab, duration_s=1.0, seed=3).runs[0]
    meta = {"file": "run-00.csv", "kind": "steady", "r1": float(res["r1_true"][0]), "r2": float(res["r2_true"][0])}
    return write_dataset(tmp_path_factory.mktemp("steady") / "steady", "steady", 500.0,
                         [(meta, {"t": res.t, **{c: res[c] for c in DATASET_COLUMNS["steady"]}})],
                         plant=PlantParameters().as_dict(), operating_point={"speed": 5.0, "tension": 0.28}, digits=9)


def _command_json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr().out
    assert code in (0, 3), (argv, code)              # 3: an inadequate fit with --strict (not given here)
    assert _non_finite(out) == [], argv
    doc = json.loads(out)
    assert all(math.isfinite(v) for _, v in _fields(doc))
    return doc


def test_every_command_s_json_is_finite(capsys, steady_logs, tmp_path):
    """identify --json on a noise dataset and on logs, diagnose --json, model --json, tune --json and
    the files they write: no NaN or infinity anywhere."""
    doc = _command_json(capsys, ["model", "--json"])
    assert doc
    noise = _command_json(capsys, ["identify", str(NOMINAL_NOISE), "--json", "-q", "--fit", "K,D,tau",
                                   "-o", str(tmp_path / "ident")])
    assert noise["params"]["K"]["se"] > 0
    assert _non_finite((tmp_path / "ident" / "fit.json").read_text()) == []
    logs = _command_json(capsys, ["identify", str(steady_logs), "--json", "-q"])
    assert logs["method"] == "time" and logs["identifiability"]
    for v in logs["identifiability"]:
        assert v["crlb"] is None or v["crlb"] > 0
    for name, p in logs["params"].items():
        assert (p["se"] is not None and p["se"] > 0) or p.get("se_reason"), name
    diag = _command_json(capsys, ["diagnose", str(NOMINAL_NOISE), "--json", "-q", "-o", str(tmp_path / "diag")])
    assert diag
    assert _non_finite((tmp_path / "diag" / "diagnosis.json").read_text()) == []
    tuned = _command_json(capsys, ["tune", str(ROOT / "design" / "tune.toml"), "--plant", str(PAPER_FIT_JSON),
                                   "--json", "-q", "-o", str(tmp_path / "tuned.toml")])
    assert tuned
