"""Reachability: the state grid and the refineCBF kernel of eq. (18). The refined barrier built
on them lives in :mod:`gpcbf_gym.barriers`.

``hj_backend`` (the same refine through ``hj_reachability``) needs the optional ``hj`` extra and
is imported on use.
"""
from .grid import StateGrid
from .refine import RefineConfig, RefineKernel, constraint, get_kernel

__all__ = ["RefineConfig", "RefineKernel", "StateGrid", "constraint", "get_kernel"]

