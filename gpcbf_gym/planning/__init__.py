"""Planning: the D* Lite incremental planner of the paper's D* Lite baseline and of the
planner policy (:class:`gpcbf_gym.policies.PlannerPolicy`)."""
from .dstar_lite import NEIGHBOURS, DStarLitePlanner, nearest_reachable

__all__ = ["DStarLitePlanner", "nearest_reachable", "NEIGHBOURS"]

