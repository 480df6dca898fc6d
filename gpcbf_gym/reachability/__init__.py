"""Reachability: the state grid and the refineCBF kernel of eq. (18). The refined barrier built
on them lives in :mod:`gpcbf_gym.barriers`.

``hj_backend`` (the same refine through ``hj_reachability``) needs the optional ``hj`` extra and
is imported on use.
"""
import warnings

from .grid import StateGrid
from .refine import RefineConfig, RefineKernel, constraint, get_kernel

__all__ = ["RefineConfig", "RefineKernel", "StateGrid", "constraint", "get_kernel"]


def __getattr__(name: str):
    # the old home of RefinedBarrier, resolved on use: gpcbf_gym.barriers imports this package
    if name == "RefinedBarrier":
        warnings.warn("gpcbf_gym.reachability.RefinedBarrier is deprecated: import it from gpcbf_gym.barriers",
                      DeprecationWarning, stacklevel=2)
        from ..barriers.refined import RefinedBarrier

        return RefinedBarrier
    raise AttributeError(f"module 'gpcbf_gym.reachability' has no attribute {name!r}")
