"""Learned (or any) policies, and running them behind the GP-CBF safety filter.

``load_policy`` turns a saved stable-baselines3 zip (the algorithm read from the sidecar JSON
that :func:`gpcbf_gym.training.train` writes, or detected from the zip itself, or given) or any
callable ``obs -> action`` into a :class:`PolicyController`, which is called like the nominal
PD controller: ``action = controller(obs, info)``. So a learned policy drops into every place a
controller does (``gpcbf_gym.episode.run_episode``, ``gpcbf-gym run --policy``).

``FilteredPolicy`` puts the filter in front of a policy without a Gymnasium wrapper — the loop a
real robot runs: each call ticks Algorithm 1's map/refine schedule with the newest scan, then
solves the filter QP of eq. (20) for the policy's action. ``BoxScaledExtractor`` is the SB3
feature extractor used for training: it scales the raw NavEnv observation to [−1, 1] inside the
network, so a saved model takes raw observations and needs no separate normalisation statistics.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Callable, Optional, Union

import gymnasium as gym
import numpy as np

__all__ = [
    "ALGORITHMS",
    "algorithm_class",
    "BoxScaledExtractor",
    "PolicyController",
    "FilteredPolicy",
    "load_policy",
    "load_model",
    "detect_algorithm",
    "policy_metadata",
]

#: Algorithm names accepted by ``--algo`` → stable-baselines3 class name.
ALGORITHMS: dict[str, str] = {"ppo": "PPO", "sac": "SAC", "a2c": "A2C", "td3": "TD3", "ddpg": "DDPG"}


def _sb3():
    from .._extras import require

    return require("a learned policy", "train", "torch", "stable_baselines3")[1]


def algorithm_class(name: str) -> type:
    """The stable-baselines3 class of ``name`` (a key of ``ALGORITHMS``, any case).

    :raises ValueError: an unknown algorithm.
    """
    key = name.lower()
    if key not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; available: {', '.join(sorted(ALGORITHMS))}")
    return getattr(_sb3(), ALGORITHMS[key])


def _box_scaled_extractor():
    """Define :class:`BoxScaledExtractor` (it subclasses SB3's extractor, so it needs torch and
    SB3); None where they are not installed. Called on the name's first use (the module's
    ``__getattr__``): importing this module, as the command line does, stays free of torch."""
    try:
        import torch as _torch
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor as _BaseFeaturesExtractor

        class BoxScaledExtractor(_BaseFeaturesExtractor):
            """Affinely map a bounded ``Box`` observation to [−1, 1] per dimension, then flatten.

            NavEnv observations mix metres (positions up to the world size, LiDAR ranges up to
            30 m) with unit quantities; scaling by the space's own bounds inside the network keeps
            the saved model self-contained (no running statistics to ship with it). Unbounded
            dimensions pass through unscaled.

            :param observation_space: the env's observation space (a ``Box``).
            """

            def __init__(self, observation_space: gym.spaces.Box) -> None:
                if not isinstance(observation_space, gym.spaces.Box):
                    raise TypeError(f"BoxScaledExtractor expects a Box observation space, got {observation_space}")
                super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
                low = np.asarray(observation_space.low, dtype=np.float64)
                high = np.asarray(observation_space.high, dtype=np.float64)
                bounded = np.isfinite(low) & np.isfinite(high) & (high > low)
                center = np.where(bounded, 0.5 * (low + high), 0.0)
                half = np.where(bounded, 0.5 * (high - low), 1.0)
                self.register_buffer("center", _torch.as_tensor(center, dtype=_torch.float32))
                self.register_buffer("half_range", _torch.as_tensor(half, dtype=_torch.float32))

            def forward(self, observations: "_torch.Tensor") -> "_torch.Tensor":
                return ((observations - self.center) / self.half_range).flatten(1)

    except ImportError:  # pragma: no cover
        return None
    # pickled by reference, as a module-level class: gpcbf_gym.policies.learned.BoxScaledExtractor
    BoxScaledExtractor.__module__, BoxScaledExtractor.__qualname__ = __name__, "BoxScaledExtractor"
    return BoxScaledExtractor


def _extractor_class():
    """:class:`BoxScaledExtractor`, defined on the first call (code in this module reads it
    through here: a bare global name would not reach the module's ``__getattr__``)."""
    if "BoxScaledExtractor" not in globals():
        globals()["BoxScaledExtractor"] = _box_scaled_extractor()
    return globals()["BoxScaledExtractor"]


def __getattr__(name: str):
    # a saved model's pickled policy_kwargs name the class as gpcbf_gym.policies.learned.BoxScaledExtractor
    if name == "BoxScaledExtractor":
        return _extractor_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def policy_metadata(path: Union[str, Path]) -> dict[str, Any]:
    """The sidecar JSON written next to a trained model (``model.zip`` → ``model.json``), or {}."""
    p = Path(path)
    side = p.with_suffix(".json")
    if side.exists():
        return json.loads(side.read_text())
    return {}


def detect_algorithm(path: Union[str, Path]) -> str:
    """The SB3 algorithm that saved ``path``: the sidecar's ``algo``, else read from the zip.

    The zip's ``data`` names the policy class's module (``stable_baselines3.sac.policies`` …);
    on-policy algorithms share ``common.policies``, and PPO alone stores ``clip_range``.

    :param path: a ``.zip`` saved by ``model.save``.
    :raises ValueError: when the file is not an SB3 zip or the algorithm cannot be told.
    """
    meta = policy_metadata(path)
    if meta.get("algo"):
        return str(meta["algo"]).lower()
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is not a stable-baselines3 model zip ({e})") from e
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for key in ("sac", "td3"):
        if f"stable_baselines3.{key}." in module:
            if key == "td3":  # DDPG is TD3 with policy_delay = 1 and no target smoothing
                return "ddpg" if data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0 else "td3"
            return key
    if "clip_range" in data:
        return "ppo"
    if "vf_coef" in data:
        return "a2c"
    raise ValueError(f"cannot tell which algorithm saved {path} (policy module {module!r}); pass algo=...")


def _positional_arity(fn: Callable) -> int:
    """How many positional arguments ``fn`` accepts (0 when it cannot be inspected)."""
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return 0
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return 2
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


class PolicyController:
    """``action = controller(obs, info=None)``: a policy in the controller calling convention.

    :param fn: ``fn(obs) -> action`` (normalised action in [−1, 1]²), or ``fn(obs, info)`` —
        a controller such as ``gpcbf_gym.baselines.PDController`` — when it takes two
        positional arguments.
    :param model: the SB3 model behind ``fn``, if any.
    :param algo: its algorithm name, if any.
    :param metadata: the training sidecar (env, env kwargs, filter config), if any.
    :param bind: ``bind(env)``, what :meth:`bind` runs (None: nothing to bind).
    """

    def __init__(self, fn: Callable[[np.ndarray], Any], model: Any = None, algo: Optional[str] = None,
                 metadata: Optional[dict] = None, bind: Optional[Callable[[Any], None]] = None) -> None:
        self.fn = fn
        self._bind = bind
        self._takes_info = _positional_arity(fn) >= 2
        self.model = model
        self.algo = algo
        self.metadata = dict(metadata or {})

    @property
    def observation_space(self) -> Optional[gym.spaces.Space]:
        """The observation space the model was trained on (None for a plain callable)."""
        return getattr(self.model, "observation_space", None)

    @property
    def lidar_beams(self) -> Optional[int]:
        """LiDAR beams the model expects (NavEnv obs = 7 + beams), or None if unknown."""
        if self.metadata.get("task") is not None:  # the task observation does not depend on the beams
            return self.metadata.get("lidar_beams", self.metadata.get("env_kwargs", {}).get("lidar_beams"))
        space = self.observation_space
        if space is None or space.shape is None or len(space.shape) != 1:
            return self.metadata.get("env_kwargs", {}).get("lidar_beams")
        return int(space.shape[0]) - 7

    def bind(self, env: Any) -> "PolicyController":
        """Attach the env the policy drives (a policy that follows a planner's path builds that
        planner for it; for the others nothing happens); returns the controller."""
        if self._bind is not None:
            self._bind(env)
        return self

    def __call__(self, obs: np.ndarray, info: Optional[dict] = None) -> np.ndarray:
        out = self.fn(obs, info) if self._takes_info else self.fn(obs)
        a = np.asarray(out, dtype=np.float32).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f"the policy must return a 2-vector action, got shape {a.shape}")
        return a


def load_model(cls: type, path: Union[str, Path], **kwargs: Any) -> Any:
    """``cls.load(path, **kwargs)`` for a stable-baselines3 class, also for a zip whose pickled
    ``policy_kwargs`` name a module of this package that has moved (models saved with
    ``gpcbf_gym.training.policies.BoxScaledExtractor``): their readable copy in the zip rebuilds
    them with :class:`BoxScaledExtractor`; the weights load unchanged.

    :param cls: the SB3 algorithm class. :param path: the zip. :param kwargs: ``cls.load``'s.
    """
    try:
        return cls.load(str(path), **kwargs)
    except ModuleNotFoundError as e:
        if not (e.name or "").startswith("gpcbf_gym."):
            raise
        with zipfile.ZipFile(path) as z:
            saved = json.loads(z.read("data")).get("policy_kwargs", {})
        rebuilt = {k: v for k, v in saved.items() if not k.startswith(":")}
        if "features_extractor_class" in rebuilt:
            rebuilt["features_extractor_class"] = _extractor_class()
        custom = {**kwargs.pop("custom_objects", {}), "policy_kwargs": rebuilt}
        return cls.load(str(path), custom_objects=custom, **kwargs)


def load_policy(
    path_or_callable: Union[str, Path, Callable[[np.ndarray], Any]],
    algo: Optional[str] = None,
    deterministic: bool = True,
    device: str = "cpu",
    env: Any = None,
) -> PolicyController:
    """A saved SB3 policy or any callable ``obs -> action`` as a :class:`PolicyController`.

    :param path_or_callable: a ``.zip`` saved by stable-baselines3 (e.g. ``runs/x/model.zip``),
        or a callable returning a normalised action for an observation.
    :param algo: ``"ppo"``, ``"sac"``, … (default: from the sidecar JSON or the zip).
    :param deterministic: use the policy's mean action (SB3 ``predict(deterministic=True)``).
    :param device: torch device for the model.
    :param env: the env the policy will drive (a wrapper of it is fine): a task model that
        observes a :class:`~gpcbf_gym.policies.nav_task.PathGuide`'s path (``guide``) builds its
        planner for it; other policies ignore it.
    A model trained on the :class:`~gpcbf_gym.policies.nav_task.NavTask` observation (``"task"`` in
    its ``model.json``) is rebuilt from the sidecar: the controller computes the task observation
    (sector count, range and goal normalisation, filter features) from each call's ``info`` and
    holds the action for ``action_repeat`` steps, so it drives any world and any LiDAR beam count.
    A model on the raw env observation checks the observation's shape at each call.

    :raises FileNotFoundError: for a missing file; ``ValueError`` (one line) for a file that is
        not an SB3 zip or cannot be loaded, an unknown algorithm, a sidecar that does not match the
        model, or (at call time) an observation of another shape.
    """
    if isinstance(path_or_callable, PolicyController):
        return path_or_callable if env is None else path_or_callable.bind(env)
    if callable(path_or_callable) and not isinstance(path_or_callable, (str, Path)):
        return PolicyController(path_or_callable)
    path = Path(path_or_callable)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        raise FileNotFoundError(f"no policy at {path}")
    meta = policy_metadata(path)
    name = (algo or detect_algorithm(path)).lower()
    cls = algorithm_class(name)  # an unknown algorithm: one-line ValueError
    try:
        model = load_model(cls, path, device=device)
    except (zipfile.BadZipFile, KeyError, ValueError, EOFError, json.JSONDecodeError, RuntimeError, OSError) as e:
        raise ValueError(f"cannot load {path} as a {name.upper()} model: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else e!r}") from None
    shape = tuple(model.observation_space.shape or ())
    if meta.get("task") is not None:
        return _task_controller(model, name, meta, shape, path, deterministic, env)

    def act(obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float32)
        if o.shape != shape:
            beams = f" (7 + {shape[0] - 7} LiDAR beams: make the env with lidar_beams={shape[0] - 7})" if len(shape) == 1 and shape[0] > 7 else ""
            raise ValueError(f"policy {path} takes observations of shape {shape}{beams}; the env gives {o.shape}")
        action, _ = model.predict(o, deterministic=deterministic)
        return action

    return PolicyController(act, model=model, algo=name, metadata=meta)


def _task_controller(model: Any, name: str, meta: dict, shape: tuple, path: Path, deterministic: bool,
                     env: Any = None) -> PolicyController:
    """A controller that rebuilds the NavTask observation from ``info`` and holds each action
    for the task's ``action_repeat`` env steps (a new episode is told by ``sim_time`` going back)."""
    from .nav_task import NavTaskConfig, NavTaskObserver, PathGuide

    task = NavTaskConfig.from_dict(meta["task"])
    if shape != (task.obs_dim,):
        raise ValueError(f"{path.with_suffix('.json')} describes a task observation of {task.obs_dim} entries "
                         f"but the model takes shape {shape}: the files do not belong together")
    observer = NavTaskObserver(task)
    guide: dict[str, Any] = {"guide": None}

    def bind(env: Any) -> None:
        if task.guide:
            guide["guide"] = PathGuide(env)
    state: dict[str, Any] = {"t": None, "count": 0, "prev": np.zeros(2, np.float32), "a": np.zeros(2, np.float32)}

    def act(obs: np.ndarray, info: Optional[dict]) -> np.ndarray:
        if info is None or "scan" not in info or "state" not in info:
            raise ValueError(f"policy {path} observes the env's info (state, scan, goal); call it as controller(obs, info)")
        t = float(info.get("sim_time", 0.0))
        if state["t"] is None or t <= 0.0 or t < state["t"]:
            state.update(count=0, prev=np.zeros(2, np.float32))
        state["t"] = t
        if state["count"] % task.action_repeat == 0:
            sf = info.get("safety_filter")
            if task.filter_features and sf is None:
                raise ValueError(f"policy {path} was trained with the filter's h as an observation: run it behind the GP-CBF filter")
            waypoint = planned = None
            if task.guide:
                if guide["guide"] is None:
                    raise ValueError(f"policy {path} observes a planner's path on its own map of the scans: load it "
                                     "with load_policy(path, env=env), or call controller.bind(env), for the env it drives")
                waypoint, _, planned = guide["guide"](info)  # it tells a new episode from info itself
            o = observer(info, state["prev"], sf, waypoint, planned)
            a, _ = model.predict(o, deterministic=deterministic)
            state["prev"] = np.clip(np.asarray(a, np.float32).reshape(2), -1.0, 1.0)
            # a residual policy corrects its planner's action
            state["a"] = np.clip(state["prev"] + planned, -1.0, 1.0) if task.residual else state["prev"]
        state["count"] += 1
        return state["a"]

    controller = PolicyController(act, model=model, algo=name, metadata=meta, bind=bind)
    if env is not None:
        controller.bind(env)
    return controller


class FilteredPolicy:
    """A policy behind a safety filter, as one callable: ``a_safe = fp(obs, info)``.

    Each call first ticks Algorithm 1's schedule with ``info``'s time, state and scan (a map
    update every 1/map_hz, a refine every 1/refine_hz of ``info["sim_time"]``), then filters the
    policy's action with the QP of eq. (20). Call :meth:`reset` with the first ``(obs, info)`` of
    an episode (it maps the first scan and refines to convergence). ``last_info`` holds the
    latest :class:`~gpcbf_gym.filters.FilterInfo` as a dict.

    :param policy: anything :func:`load_policy` accepts (a path, a callable, a controller).
    :param env: the env (or wrapper) whose ``unwrapped`` gives the world, dynamics and action map.
    :param safety_filter: a ready :class:`~gpcbf_gym.filters.SafetyFilter`; default: the
        GP-CBF composition built with ``config``, as ``gpcbf_gym.wrappers.GPCBF`` builds it (keys
        as for it; the map is ``GPSDFConfig.sound()``, unless they set another GP-SDF bound,
        joined with the free-space bound).
    """

    def __init__(self, policy: Any, env: gym.Env, safety_filter: Any = None, **config: Any) -> None:
        from ..envs.base import check_robot_env
        from ..filters.compose import build_gpcbf_filter
        from ..filters.config import GPCBF_PARTS

        self.policy = load_policy(policy, env=env)  # a controller is bound to this env
        self.base = check_robot_env(env.unwrapped, "FilteredPolicy")
        self.safety_filter = safety_filter if safety_filter is not None else build_gpcbf_filter(self.base, config, **GPCBF_PARTS)
        self.last_info: Optional[dict] = None
        self._t_last: Optional[float] = None
        self.interventions = 0

    def reset(self, obs: np.ndarray, info: dict) -> None:
        """Start an episode from its first observation and info."""
        t = float(info.get("sim_time", 0.0))
        self.safety_filter.reset(np.asarray(info["state"], dtype=float), info.get("scan"), t=t)
        self._t_last = t
        self.interventions = 0

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        if self._t_last is None:
            raise gym.error.ResetNeeded("call FilteredPolicy.reset(obs, info) at the start of an episode")
        state = np.asarray(info["state"], dtype=float)
        t = float(info.get("sim_time", self._t_last))
        if t > self._t_last:  # a new step: the scheduler sees each scan once
            self.safety_filter.observe(t, state, info.get("scan"))
            self._t_last = t
        a_nom = np.clip(self.policy(obs, info), -1.0, 1.0)
        u_safe, finfo = self.safety_filter(state, self.base.action_to_control(a_nom))
        self.interventions += int(finfo.intervened)
        rec = finfo.as_dict()
        rec["action_nom"] = a_nom
        a_safe = np.clip(np.asarray(self.base.control_to_action(u_safe), dtype=np.float32), -1.0, 1.0)
        rec["action_safe"] = a_safe
        self.last_info = rec
        return a_safe
