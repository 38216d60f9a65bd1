"""The subcommands of the ``tapeid`` command line, one private module each.

Each ``register_NAME(subparsers)`` adds the subcommand ``NAME`` (its options and the function that
runs it) to the parser `tapeid.cli` builds; the modules import the numerical libraries only when a
subcommand runs.
"""

from tapeid.commands._dataset import register as register_dataset
from tapeid.commands._diagnose import register as register_diagnose
from tapeid.commands._excite import register as register_excite
from tapeid.commands._export import register as register_export
from tapeid.commands._identify import register as register_identify
from tapeid.commands._lab import register as register_lab
from tapeid.commands._model import register as register_model
from tapeid.commands._report import register as register_report
from tapeid.commands._tune import register as register_tune

__all__ = [
    "register_dataset",
    "register_diagnose",
    "register_excite",
    "register_export",
    "register_identify",
    "register_lab",
    "register_model",
    "register_report",
    "register_tune",
]
