"""Shared test fixtures: the repository's paths, the shipped datasets, the paper's design, its fitted plant, the model.

The paths are module constants: parametrisations, module-level tables and helpers need them at
collection time (``from conftest import PAPER_DESIGN``). The loaded objects are session fixtures: they
are frozen (a `Dataset`, a `ControllerDesign`, an `Identification`) or read only (the model), so one
instance serves every test.
"""

from __future__ import annotations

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
