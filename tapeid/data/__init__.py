"""Dataset reading and writing (the tapeid dataset format, ``shared/spec/dataset-format.md``)."""

from tapeid.data.dataset import (
    FORMAT,
    KINDS,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    Dataset,
    Run,
    load_dataset,
    write_dataset,
)

__all__ = [
    "FORMAT",
    "KINDS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "Dataset",
    "Run",
    "load_dataset",
    "write_dataset",
]
