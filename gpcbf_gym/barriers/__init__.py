"""Barriers: the value function h(x) the safety filter's QP reads.

:class:`Barrier` is the contract; :class:`RefinedBarrier` is the refined CBVF of eq. (18) (the
paper's method), :class:`SDFBarrier` the raw SDF h = ℓ of the GP-SDF baseline.
"""
from .base import Barrier
from .sdf import SDFBarrier

__all__ = ["Barrier", "RefinedBarrier", "SDFBarrier"]


def __getattr__(name: str):
    # RefinedBarrier pulls in JAX; import it on use so the filters and the raw-SDF barrier stay light.
    if name == "RefinedBarrier":
        from .refined import RefinedBarrier

        return RefinedBarrier
    raise AttributeError(f"module 'gpcbf_gym.barriers' has no attribute {name!r}")
