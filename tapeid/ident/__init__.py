"""Nonparametric identification: MIMO frequency-response estimation (Appendix B)."""

from tapeid.ident.frf import (
    FrequenciesDroppedWarning,
    FrequencyResponse,
    estimate_frf,
    estimate_frf_arrays,
)

__all__ = [
    "FrequenciesDroppedWarning",
    "FrequencyResponse",
    "estimate_frf",
    "estimate_frf_arrays",
]
