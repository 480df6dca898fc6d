"""The nominal-policy registry: every policy that drives an episode behind a method, by name.

A nominal policy proposes ``action = policy(obs, info)`` and the method (a safety filter, or
none) corrects it. ``gpcbf-gym run --policy``, ``bench --policy`` and ``ablation --policy`` read
this registry; each entry is one :func:`register_policy` call:

- ``pd`` (the default): the paper's naive PD goal-sequence controller (``PDController``);
- ``planner``: :class:`~gpcbf_gym.policies.PlannerPolicy`, D* Lite on an occupancy map of the scans;
- ``rollout``: the same with its local planner (``local_planner=True``): unicycle rollouts along the
  path, checked on the scans and, behind a filter, on the filter's own h;
- ``random``, ``adversarial``: stress policies for safety claims (``gpcbf_gym.policies.stress``);
- ``pretrained``: residual PPO trained behind GP-CBF to correct a planner's action, shipped with the
  package (``nav_ppo_gpcbf``; ``name=nav_ppo``:
  the one trained without a filter; ``gpcbf_gym.policies.load_pretrained``);
- a model file path (``--policy runs/train/model.zip``): a saved SB3 policy
  (``gpcbf_gym.policies.load_policy``), the ``model`` entry.

Adding a policy is one call::

    from gpcbf_gym.policies import register_policy
    register_policy("mine", lambda env, **cfg: MyPolicy(env, **cfg), label="Mine")

A factory is called as ``factory(env, **config)`` with the wrapped env. One registered with
``needs_env=False`` also works as ``factory(None, **config)`` before any env exists (e.g. a
loaded model, whose observation fixes the env's LiDAR beam count: the command line reads the
returned object's ``lidar_beams`` and ``metadata`` where it has them, and then calls its
``bind(env)``, where it has one, once the env is made).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

__all__ = [
    "NominalPolicy",
    "POLICIES",
    "DEFAULT_POLICY",
    "register_policy",
    "get_policy",
    "resolve_policy",
    "make_policy",
    "policy_label",
]

#: ``action = controller(obs, info)``.
Controller = Callable[[Any, dict], Any]

#: The policy that drives an episode when none is named (the paper's experiment).
DEFAULT_POLICY = "pd"


@dataclass(frozen=True)
class NominalPolicy:
    """One registered nominal policy.

    :param name: its name on the command line and in records.
    :param factory: ``factory(env, **config)`` returns the controller ``action = c(obs, info)``.
    :param label: its name in tables (appended to the method's label, except for the default).
    :param needs_env: the factory needs the env; False: it also takes ``env=None`` (before the
        env is made), and uses the env only when it gets one.
    :param description: one line for ``--help``.
    :param reads_filter: the factory takes ``safety_filter=``, a function returning the method's
        :class:`~gpcbf_gym.filters.SafetyFilter` (None: no filter), and plans on it;
        :func:`make_policy` passes it.
    """

    name: str
    factory: Callable[..., Controller]
    label: str
    needs_env: bool = True
    description: str = ""
    reads_filter: bool = False

    def __call__(self, env: Any, **config: Any) -> Controller:
        """``self.factory(env, **config)``: the controller."""
        return self.factory(env, **config)


#: name → :class:`NominalPolicy`, in registration order.
POLICIES: dict[str, NominalPolicy] = {}


def register_policy(name: str, factory: Callable[..., Controller], *, label: Optional[str] = None,
                    needs_env: bool = True, description: str = "", reads_filter: bool = False) -> NominalPolicy:
    """Register (or replace) nominal policy ``name``; see :class:`NominalPolicy` for the fields.

    :param name: a non-empty name without path separators or surrounding spaces (a value of
        ``--policy`` that is not a registered name is read as a model file path).
    :returns: the entry.
    :raises ValueError: a bad name. :raises TypeError: ``factory`` is not callable.
    """
    if not isinstance(name, str) or not name or name != name.strip() or "/" in name or "\\" in name:
        raise ValueError(f"a policy name must be a non-empty string without '/' or surrounding spaces, got {name!r}")
    if not callable(factory):
        raise TypeError(f"policy {name!r}: factory must be callable, got {factory!r}")
    entry = NominalPolicy(name=name, factory=factory, label=name if label is None else str(label),
                          needs_env=bool(needs_env), description=str(description), reads_filter=bool(reads_filter))
    POLICIES[name] = entry
    return entry


def get_policy(name: str) -> NominalPolicy:
    """The entry of ``name``.

    :raises KeyError: no policy of that name (the message lists the registered ones).
    """
    try:
        return POLICIES[name]
    except KeyError:
        raise KeyError(f"unknown policy {name!r}; available: {', '.join(POLICIES)} or a model file path") from None


def resolve_policy(policy: Optional[str]) -> tuple[NominalPolicy, dict[str, Any]]:
    """The entry and config that ``--policy VALUE`` names: a registered name, else a model file
    (an existing file, or a path ending in ``.zip``) for the ``model`` entry.

    :param policy: a name, a path, or None (the default, ``pd``).
    :raises ValueError: neither a registered name nor a model file.
    """
    name = DEFAULT_POLICY if policy is None else str(policy)
    if name in POLICIES:
        return POLICIES[name], {}
    if name.endswith(".zip") or Path(name).is_file() or Path(name).with_suffix(".zip").is_file():
        return POLICIES["model"], {"path": name}
    raise ValueError(f"--policy {name!r} is neither a registered policy ({', '.join(POLICIES)}) nor a model file")


def make_policy(policy: Optional[str], env: Any, safety_filter: Optional[Callable[[], Any]] = None,
                **config: Any) -> Controller:
    """The controller of ``--policy VALUE`` for ``env`` (see :func:`resolve_policy`).

    :param policy: a name, a model path, or None (``pd``).
    :param env: the env as the method wrapped it (entries with ``needs_env=False`` also take None).
    :param safety_filter: a function returning the method's SafetyFilter (None: no filter), given
        to entries with ``reads_filter``.
    :param config: the factory's keyword arguments (e.g. ``resolution=0.2`` for the planner).
    """
    entry, cfg = resolve_policy(policy)
    cfg = {**cfg, **config}
    if entry.reads_filter and safety_filter is not None:
        cfg["safety_filter"] = safety_filter
    return entry(env, **cfg)


def policy_label(policy: Optional[str]) -> str:
    """The table label of ``policy`` (a model path is shown by its file name)."""
    name = DEFAULT_POLICY if policy is None else str(policy)
    entry = POLICIES.get(name)
    if entry is not None:
        return entry.label
    return Path(name).name


# --- the built-in policies -----------------------------------------------------------------------
def _pd(env: Any, **config: Any) -> Controller:
    from .pd import PDController

    return PDController(env, **config)


def _planner(env: Any, **config: Any) -> Controller:
    from .planner import PlannerPolicy

    return PlannerPolicy(env, **config)


def _rollout(env: Any, **config: Any) -> Controller:
    from .planner import PlannerPolicy

    return PlannerPolicy(env, **{"local_planner": True, **config})


def _model(env: Any, path: str, **config: Any) -> Controller:
    from .learned import load_policy

    return load_policy(path, env=env, **config)


def _random(env: Any, seed: int = 0, **config: Any) -> Controller:
    from .stress import RandomPolicy

    return RandomPolicy(env, seed=seed, **config)


def _adversarial(env: Any, **config: Any) -> Controller:
    from .stress import AdversarialPolicy

    return AdversarialPolicy(env, **config)


def _pretrained(env: Any, **config: Any) -> Controller:
    from .pretrained import load_pretrained

    return load_pretrained(env=env, **config)  # name=..., default the first shipped policy


register_policy("pd", _pd, label="PD", description="the paper's PD goal-sequence controller (default)")
register_policy("planner", _planner, label="planner",
                description="PlannerPolicy: D* Lite on an occupancy map of the scans, path tracking, stall recovery",
                reads_filter=True)
register_policy("model", _model, label="model", needs_env=False,
                description="a saved SB3 policy; given as --policy PATH.zip")
register_policy("pretrained", _pretrained, label="pretrained", needs_env=False,
                description="the residual PPO policy shipped with the package: corrections to a planner's action, "
                            "trained behind GP-CBF on generated and BARN training worlds"
                            " (--policy-config name=nav_ppo: the one trained without a filter)")
register_policy("rollout", _rollout, label="rollout planner", reads_filter=True,
                description="PlannerPolicy with its local planner: rollouts along the D* Lite path, checked on the"
                            " scans and scored on the filter's own h")
register_policy("random", _random, label="random",
                description="uniform random actions from a seeded generator (a stress test of the filter)")
register_policy("adversarial", _adversarial, label="adversarial",
                description="full throttle at the nearest observed obstacle (a stress test of the filter)")
