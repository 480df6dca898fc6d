"""Gymnasium wrappers: the GP-CBF safety filter in front of any policy."""
from .filter_wrapper import (GPCBF, TIMING_KEYS, SafetyFilterWrapper, UncertifiedStartWarning, build_gpcbf_filter,
                            filter_timing, start_certificate)

__all__ = ["GPCBF", "SafetyFilterWrapper", "build_gpcbf_filter", "TIMING_KEYS", "filter_timing",
           "UncertifiedStartWarning", "start_certificate"]
