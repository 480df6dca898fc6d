"""Deprecated location of the filter wrappers: import them from ``gpcbf_gym.wrappers`` (the module is
``gpcbf_gym.wrappers.filter_wrapper``; ``safety_filter`` is the pure core's module in ``gpcbf_gym.filters``)."""
import warnings

from .filter_wrapper import *  # noqa: F401,F403
from .filter_wrapper import __all__  # noqa: F401

warnings.warn("gpcbf_gym.wrappers.safety_filter is deprecated: import from gpcbf_gym.wrappers "
              "(module gpcbf_gym.wrappers.filter_wrapper)", DeprecationWarning, stacklevel=2)
