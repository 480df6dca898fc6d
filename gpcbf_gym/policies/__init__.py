"""Nominal policies: ``action = policy(obs, info)``, a normalised action for a gpcbf_gym env,
reading only ``info`` so they run alone, in front of any safety filter, and on the robot.

- :class:`PDController`: the paper's naive PD goal-sequence controller.
- :class:`PlannerPolicy`: its own occupancy map, D* Lite, path tracking and stall recovery.
- :class:`RandomPolicy`, :class:`AdversarialPolicy`: stress policies for safety claims.
"""
from ..baselines.pd import PDController, pd_control
from .planner import PlannerConfig, PlannerPolicy
from .stress import AdversarialPolicy, RandomPolicy

__all__ = ["PDController", "pd_control", "PlannerConfig", "PlannerPolicy", "RandomPolicy", "AdversarialPolicy"]
