"""Safe RL with stable-baselines3 behind the GP-CBF filter, and wrapping learned policies.

``train(TrainConfig(...))`` trains PPO/SAC on any registered env or world file with every
sub-env behind its own GP-CBF filter (or without it), logging collisions, interventions and
goals; ``NavTask`` is the learning task (observation, shaped reward, action repeat) for
generated worlds; ``safe_rl`` holds the buffer-action variants and PPO-Lagrangian;
``load_policy(path_or_callable)`` and ``FilteredPolicy`` run any policy behind the filter, and
``load_pretrained()`` the policies shipped with the package (the default trained behind GP-CBF).
"""
from .policies import ALGORITHMS, BoxScaledExtractor, FilteredPolicy, PolicyController, detect_algorithm, load_policy, policy_metadata
from .pretrained import PRETRAINED_POLICIES, load_pretrained, pretrained_metadata, pretrained_policy
from .task import NavTask, NavTaskConfig, NavTaskObserver
from .train import (
    BUFFER_ACTIONS,
    FAST_FILTER_CONFIG,
    DifficultyCurriculum,
    InterventionPenalty,
    SafetyStatsCallback,
    TrainConfig,
    evaluate_policy_episodes,
    make_training_env,
    make_vec_env,
    plot_training_curves,
    train,
)

__all__ = [
    "ALGORITHMS",
    "BoxScaledExtractor",
    "FilteredPolicy",
    "PolicyController",
    "detect_algorithm",
    "load_policy",
    "policy_metadata",
    "PRETRAINED_POLICIES",
    "load_pretrained",
    "pretrained_metadata",
    "pretrained_policy",
    "BUFFER_ACTIONS",
    "CollisionCounter",
    "ExecutedActionPPO",
    "ExecutedActionSAC",
    "LagrangeMultiplier",
    "LagrangeUpdateCallback",
    "LagrangianReward",
    "NavTask",
    "NavTaskConfig",
    "NavTaskObserver",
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
]

#: Names of ``safe_rl`` (which imports torch and stable-baselines3), loaded on first use.
_SAFE_RL = ("CollisionCounter", "ExecutedActionPPO", "ExecutedActionSAC", "LagrangeMultiplier",
            "LagrangeUpdateCallback", "LagrangianReward")


def __getattr__(name: str):
    if name in _SAFE_RL:
        from . import safe_rl

        return getattr(safe_rl, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
