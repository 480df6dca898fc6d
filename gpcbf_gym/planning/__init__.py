"""Planning: the D* Lite incremental planner of the paper's D* Lite baseline and of the
planner policy (:class:`gpcbf_gym.policies.PlannerPolicy`)."""
import warnings

from .dstar_lite import NEIGHBOURS, DStarLitePlanner, nearest_reachable

__all__ = ["DStarLitePlanner", "nearest_reachable", "NEIGHBOURS"]


def __getattr__(name: str):
    # the planner's former name: it collides with the baseline wrapper gpcbf_gym.baselines.DStarLite
    if name == "DStarLite":
        warnings.warn("gpcbf_gym.planning.DStarLite is deprecated: use DStarLitePlanner "
                      "(DStarLite is also the name of the baseline wrapper gpcbf_gym.baselines.DStarLite)",
                      DeprecationWarning, stacklevel=2)
        return DStarLitePlanner
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
