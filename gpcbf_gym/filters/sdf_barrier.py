"""Deprecated location of :class:`~gpcbf_gym.barriers.SDFBarrier`: import it from
``gpcbf_gym.barriers``."""
import warnings

from ..barriers.sdf import SDFBarrier

__all__ = ["SDFBarrier"]

warnings.warn("gpcbf_gym.filters.sdf_barrier is deprecated: import SDFBarrier from gpcbf_gym.barriers",
              DeprecationWarning, stacklevel=2)
