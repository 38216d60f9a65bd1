"""Shared test fixtures: the repository's paths, the shipped datasets, the paper's design, its fitted plant, the model.

The paths are module constants: parametrisations, module-level tables and helpers need them at
collection time (``from conftest import PAPER_DESIGN``). The loaded objects are session fixtures: they
are frozen (a `Dataset`, a `ControllerDesign`, an `Identification`) or read only (the model), so one
instance serves every test.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import pytest

from tapeid.control import load_design
from tapeid.data import load_dataset
from tapeid.ident import identify
from tapeid.model import TransportModel

ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT / "datasets"
DESIGNS = ROOT / "design"
#: The paper's controller design (section III) and the tuning spec of the tension loop.
PAPER_DESIGN = DESIGNS / "paper.toml"
TUNE_SPEC = DESIGNS / "tune.toml"
#: The shipped datasets: the Fig. 4 experiment on the calibrated lab, noise injection on the bare
#: model of section II, the start-up runs of Table I.
PAPER_FIG4 = DATASETS / "paper-fig4"
NOMINAL_NOISE = DATASETS / "nominal-noise"
PAPER_STARTUP = DATASETS / "paper-startup"
#: The stored fit of paper-fig4 (tests/data/README.md), the tuner's input.
PAPER_FIT_JSON = ROOT / "tests" / "data" / "fit-paper-fig4.json"
#: The calibration's parameters (tapeid/lab/_calibration.py) named explicitly: one fit instead of
#: the automatic selection's trials.
PAPER_FIT_PARAMETERS = ("K", "D", "tau", "sensor_lag", "amplifier_lag")


#: The values of ``$CI`` that mean "this is the CI run" (GitHub Actions, GitLab and ``.ci/run`` set ``CI=true``).
CI_VALUES = ("true", "1", "yes")


def in_ci(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether this is a CI run (``CI=true``), where every tool the suite uses is installed by ``.ci/run``."""
    return environ.get("CI", "").strip().lower() in CI_VALUES


def absent_tool(tool: str, install: str, environ: Mapping[str, str] = os.environ) -> tuple[str, str]:
    """What a test does when ``tool`` is missing: ``("fail", reason)`` in CI, else ``("skip", reason)``.

    A fresh machine without the tool (the README's Quickstart) skips the test with its reason; CI,
    where ``.ci/run`` installs the tool, must run it, so there a missing tool is a failure.
    """
    where = "CI=true: .ci/run installs it, so it must be there" if in_ci(environ) else "set CI=true to require it"
    reason = f"{tool} is not installed ({install}); {where}"
    return ("fail" if in_ci(environ) else "skip"), reason


def require_tool(names, tool: str, install: str, environ: Mapping[str, str] = os.environ) -> str:
    """The path of the first of ``names`` on PATH; otherwise the test is skipped, or failed in CI
    (`absent_tool`)."""
    for name in names:
        if name and shutil.which(name):
            return shutil.which(name)
    outcome, reason = absent_tool(tool, install, environ)
    (pytest.fail if outcome == "fail" else pytest.skip)(reason)


@pytest.fixture(scope="session")
def paper_design():
    """The paper's controller design, loaded once."""
    return load_design(PAPER_DESIGN)


@pytest.fixture(scope="session")
def paper_fig4():
    """The shipped paper-fig4 dataset (20 noise-injection runs on the calibrated lab)."""
    return load_dataset(PAPER_FIG4)


@pytest.fixture(scope="session")
def nominal_noise():
    """The shipped nominal-noise dataset (noise injection on the bare model)."""
    return load_dataset(NOMINAL_NOISE)


@pytest.fixture(scope="session")
def paper_plant():
    """paper-fig4 identified with the calibration's parameters: the fitted paper plant, fitted once."""
    return identify(PAPER_FIG4, parameters=list(PAPER_FIT_PARAMETERS))


@pytest.fixture(scope="session")
def transport_model():
    """The bare model of section II (no effects): the one CasADi model, built once."""
    return TransportModel()
