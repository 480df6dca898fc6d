"""Safety filters: the CBF-QP of eq. (20) on OSQP with its explicit fallback, Algorithm 1's clock,
the pure GP-CBF filter object that uses them, and the typed config of a composed method."""
from .cbf_qp import CBFQP, FilterConfig, QPResult, solve_box_halfspace_qp
from .config import GPCBFConfig, GridConfig
from .safety_filter import FilterInfo, SafetyFilter, check_parts
from .scheduler import Algorithm1Clock, Schedulable, SchedulerConfig, ThreadedScheduler, Tick

__all__ = [
    "CBFQP",
    "FilterConfig",
    "GPCBFConfig",
    "GridConfig",
    "QPResult",
    "solve_box_halfspace_qp",
    "FilterInfo",
    "SafetyFilter",
    "SchedulerConfig",
    "ThreadedScheduler",
    "Algorithm1Clock",
    "Tick",
    "Schedulable",
    "check_parts",
]
