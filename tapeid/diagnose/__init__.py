"""Sim-to-real gap diagnosis (``shared/spec/diagnosis.md``): where the nominal model misses, which
unmodelled effect of the library explains it, how far the gap shrinks, and a blind check."""

from tapeid.diagnose.report import MISFIT_MEASURE, Diagnosis, diagnose

__all__ = ["Diagnosis", "MISFIT_MEASURE", "diagnose"]
