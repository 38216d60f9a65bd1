"""Dataset reading and writing (the tapeid dataset format, ``shared/spec/dataset-format.md``)."""

from tapeid.data._clock import *
from tapeid.data._dataset import *
from tapeid.data._matlab import *
from tapeid.data._write import *

__all__ = [s for s in dir() if not s.startswith("_")]
