"""Deprecated location of :class:`~gpcbf_gym.barriers.RefinedBarrier`: import it from
``gpcbf_gym.barriers``."""
import warnings

from ..barriers.refined import RefinedBarrier

__all__ = ["RefinedBarrier"]

warnings.warn("gpcbf_gym.reachability.barrier is deprecated: import RefinedBarrier from gpcbf_gym.barriers",
              DeprecationWarning, stacklevel=2)
