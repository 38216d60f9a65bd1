"""Exceptions raised on bad input or failed solvers.

Every error names what was wrong (file, key or field), the value seen and what was expected, so
that a user can fix the input without reading the code. They derive from ``ValueError`` (bad
input) or ``RuntimeError`` (a solver that failed) so that generic handlers still work.
"""


class TapeidError(Exception):
    """Base class of every error tapeid raises on purpose."""


class ParameterError(TapeidError, ValueError):
    """A physical parameter, operating point or setting outside its allowed range."""


class DatasetError(TapeidError, ValueError):
    """A dataset that does not follow the tapeid dataset format (``shared/spec/dataset-format.md``)."""


class SolverError(TapeidError, RuntimeError):
    """A numerical solver (IPOPT, Clarabel, an integrator) that did not succeed; carries its status."""

    def __init__(self, message: str, status: str | None = None):
        super().__init__(message if status is None else f"{message} (solver status: {status})")
        self.status = status


class OutputError(TapeidError):
    """An output that cannot or must not be written: unwritable, in use, or a file tapeid did not write."""


class OutputExistsError(OutputError, FileExistsError):
    """An output that exists where the caller did not ask to replace it."""
