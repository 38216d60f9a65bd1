"""Dataset reading and writing (the tapeid dataset format, ``shared/spec/dataset-format.md``)."""

from tapeid.data._clock import Finding
from tapeid.data._dataset import (
    FORMAT,
    KINDS,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    Dataset,
    Run,
    load_dataset,
)
from tapeid.data._matlab import has_mat_table, load_mat_dataset
from tapeid.data._write import dataset_in_memory, write_dataset

__all__ = [
    "FORMAT",
    "KINDS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "Dataset",
    "Finding",
    "Run",
    "dataset_in_memory",
    "has_mat_table",
    "load_dataset",
    "load_mat_dataset",
    "write_dataset",
]
