"""Safe RL with stable-baselines3 behind the GP-CBF filter.

``train(TrainConfig(...))`` trains PPO/SAC on any registered env or world file with every
sub-env behind its own GP-CBF filter (or without it), logging collisions, interventions and
goals. The modules hold one concern each: :mod:`.config` (the run's settings), :mod:`.envs` (the
sub-envs and their vector env), :mod:`.callbacks` (safety statistics, the curriculum),
:mod:`.evaluate` (episodes of the trained policy), :mod:`.plots` (training curves), :mod:`.train`
(the run) and :mod:`.safe_rl` (the buffer-action variants and PPO-Lagrangian).

What a trained policy is at run time — loading it (``load_policy``), putting it behind the filter
(``FilteredPolicy``), the shipped ones (``load_pretrained``) and the task it observes
(``NavTask``) — lives with the other policies in :mod:`gpcbf_gym.policies`.
"""
from .config import BUFFER_ACTIONS, FAST_FILTER_CONFIG, TrainConfig
from .envs import InterventionPenalty, make_training_env, make_vec_env
from .evaluate import evaluate_policy_episodes
from .plots import EPISODE_FIELDS, plot_training_curves
from .train import train, training_algorithm_class

__all__ = [
    "BUFFER_ACTIONS",
    "EPISODE_FIELDS",
    "CollisionCounter",
    "ExecutedActionPPO",
    "ExecutedActionSAC",
    "LagrangeMultiplier",
    "LagrangeUpdateCallback",
    "LagrangianReward",
    "DifficultyCurriculum",
    "FAST_FILTER_CONFIG",
    "InterventionPenalty",
    "SafetyStatsCallback",
    "TrainConfig",
    "evaluate_policy_episodes",
    "make_training_env",
    "make_vec_env",
    "plot_training_curves",
    "train",
    "training_algorithm_class",
]

#: Names whose modules subclass stable-baselines3's classes (so they import it, and torch, where
#: installed), loaded on first use: the command line reads ``config``, and a command's start stays
#: free of torch.
_LAZY = {**dict.fromkeys(("DifficultyCurriculum", "SafetyStatsCallback"), "callbacks"),
         **dict.fromkeys(("CollisionCounter", "ExecutedActionPPO", "ExecutedActionSAC", "LagrangeMultiplier",
                          "LagrangeUpdateCallback", "LagrangianReward"), "safe_rl")}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
