"""Nominal policies: ``action = policy(obs, info)``, a normalised action for a gpcbf_gym env,
reading only ``info`` so they run alone, in front of any safety filter, and on the robot, and the
registry of them by name (:mod:`.registry`: ``register_policy``, ``make_policy``, ``POLICIES``)
that ``--policy`` reads.

- :class:`PDController`: the paper's naive PD goal-sequence controller.
- :class:`PlannerPolicy`: D* Lite over a map of the scans (by default an occupancy map), path
  tracking and stall recovery.
- :class:`RandomPolicy`, :class:`AdversarialPolicy`: stress policies for safety claims.
- Learned policies: :func:`load_policy` runs a stable-baselines3 model (or any callable) as a
  controller, :class:`FilteredPolicy` puts it behind the GP-CBF filter, :func:`load_pretrained`
  loads the ones shipped with the package; :class:`NavTask` is the observation, shaped reward and
  action repeat they are trained on (:mod:`.nav_task`).
"""
from .nav_task import NavTask, NavTaskConfig, NavTaskObserver, step_collisions
from .pd import PDController, pd_control
from .planner import PlannerConfig, PlannerPolicy
from .registry import (DEFAULT_POLICY, POLICIES, NominalPolicy, get_policy, make_policy, policy_label, register_policy,
                       resolve_policy)
from .stress import AdversarialPolicy, RandomPolicy

__all__ = ["PDController", "pd_control", "PlannerConfig", "PlannerPolicy", "RandomPolicy", "AdversarialPolicy",
           "NominalPolicy", "POLICIES", "DEFAULT_POLICY", "register_policy", "get_policy", "resolve_policy", "make_policy",
           "policy_label", "ALGORITHMS", "BoxScaledExtractor", "FilteredPolicy", "PolicyController", "detect_algorithm",
           "load_policy", "load_model", "policy_metadata", "NavTask", "NavTaskConfig", "NavTaskObserver", "step_collisions",
           "PRETRAINED_POLICIES", "load_pretrained", "pretrained_metadata", "pretrained_policy"]

#: names of ``learned`` and ``pretrained`` (which import torch and stable-baselines3 where they are
#: installed), loaded on first use so that importing the policies stays light
_LAZY = {"ALGORITHMS": "learned", "BoxScaledExtractor": "learned", "FilteredPolicy": "learned",
         "PolicyController": "learned", "detect_algorithm": "learned", "load_policy": "learned", "load_model": "learned",
         "policy_metadata": "learned", "PRETRAINED_POLICIES": "pretrained", "load_pretrained": "pretrained",
         "pretrained_metadata": "pretrained", "pretrained_policy": "pretrained"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value  # looked up once
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
