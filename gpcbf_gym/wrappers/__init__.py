"""Gymnasium wrappers: the GP-CBF safety filter in front of any policy."""
from .filter_wrapper import (GPCBF, TIMING_KEYS, GPCBFSound, SafetyFilterWrapper, UncertifiedStartWarning, active_filter,
                             build_gpcbf_filter, filter_barrier, filter_timing, find_filter_wrapper, start_certificate)

__all__ = ["GPCBF", "GPCBFSound", "SafetyFilterWrapper", "build_gpcbf_filter", "TIMING_KEYS", "filter_timing", "filter_barrier",
           "find_filter_wrapper", "active_filter", "UncertifiedStartWarning", "start_certificate"]
