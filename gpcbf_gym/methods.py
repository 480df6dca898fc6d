"""The method registry: every safety method the package runs, in one place.

A method is a name and a :class:`Method` entry: how to wrap an env with it (``factory(env,
**config)`` returning the wrapped env; the nominal PD controller or a policy drives every
method, so a method is just a wrapper), its label in tables and figures, its rows in the
paper's Tables I and II, its figure colour, whether it maps LiDAR scans (then it takes
``map_hz`` and the per-env presets of ``bench``), and, for methods with a scan-fed safety
filter, how to build that filter alone for bag replay. ``gpcbf-gym run --method``, ``bench``,
``ablation``, the tables, the figures, ``replay`` and the training evaluation all read it, so
adding a method is one :func:`register_method` call::

    from gpcbf_gym.methods import register_method
    register_method("mine", lambda env, **cfg: MyFilter(env, **cfg), label="Mine")

A new map source or value function in GP-CBF's composition is one class and one call too:
:func:`register_mapper` (your :class:`~gpcbf_gym.mapping.Mapper` → RefinedBarrier → CBF-QP) and
:func:`register_barrier` (GP-SDF → your :class:`~gpcbf_gym.barriers.Barrier` → CBF-QP)::

    register_mapper("mine", MyMapper, label="My map")      # MyMapper(grid) is a Mapper
    register_barrier("mine_h", MyBarrier, label="My h")    # MyBarrier(grid2d, dynamics, refine_config)

A method registered this way is seen by the processes that import the registering module; a
``bench`` worker process (spawned, or on Ray) sees it when the worker imports it too, or when
the spec names the factory by import path (``bench --methods NAME=module:attr``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional

import gymnasium as gym

__all__ = [
    "Method",
    "METHODS",
    "register_method",
    "register_mapper",
    "register_barrier",
    "get_method",
    "import_factory",
    "resolve_method",
    "method_label",
    "paper_methods",
    "replay_methods",
    "no_filter",
]

#: (goals reached, goals total, completion time s, distance m): one row of the paper's Tables I / II.
PaperRow = tuple[int, int, float, float]


@dataclass(frozen=True)
class Method:
    """One registered method.

    :param name: the name on the command line and in records.
    :param factory: ``factory(env, **config)`` returns ``env`` wrapped by the method; unknown
        config keys raise ``TypeError``.
    :param label: its name in tables and figures.
    :param paper_table1: world name → its row of the paper's Table I (empty: not in the paper;
        the methods with rows are ``bench``'s default set, in registration order).
    :param paper_table2: (LiDAR range m, noise σ m) → its row of the paper's Table II.
    :param build_filter: ``build_filter(base, config)`` returns the method's ``SafetyFilter``
        for an env (a :class:`~gpcbf_gym.envs.base.RobotEnv`; bag replay wraps it around a
        ``BagEnv``); None: the method cannot be replayed from a bag.
    :param color: its line colour in the figures (None: matplotlib's next colour).
    :param maps: it builds a map from LiDAR scans (takes ``map_hz``, gets ``bench``'s per-env presets).
    """

    name: str
    factory: Callable[..., gym.Env]
    label: str
    paper_table1: Mapping[str, PaperRow] = field(default_factory=dict)
    paper_table2: Mapping[tuple[float, float], PaperRow] = field(default_factory=dict)
    build_filter: Optional[Callable[[Any, dict], Any]] = None
    color: Optional[str] = None
    maps: bool = False

    def __call__(self, env: gym.Env, **config: Any) -> gym.Env:
        """``self.factory(env, **config)``: ``env`` wrapped by the method."""
        return self.factory(env, **config)


#: name → :class:`Method`, in registration order (the tables' row order).
METHODS: dict[str, Method] = {}


def register_method(
    name: str,
    factory: Callable[..., gym.Env],
    *,
    label: Optional[str] = None,
    paper_table1: Optional[Mapping[str, PaperRow]] = None,
    paper_table2: Optional[Mapping[tuple[float, float], PaperRow]] = None,
    build_filter: Optional[Callable[[Any, dict], Any]] = None,
    color: Optional[str] = None,
    maps: bool = False,
) -> Method:
    """Register (or replace) method ``name``; see :class:`Method` for the fields.

    :param name: a non-empty name without ``=`` or ``.`` (``bench --config METHOD.KEY=VALUE``
        and ``--methods NAME=module:attr`` split on them).
    :returns: the entry.
    :raises ValueError: a bad name.
    :raises TypeError: ``factory`` is not callable.
    """
    if not isinstance(name, str) or not name or "=" in name or "." in name or name != name.strip():
        raise ValueError(f"a method name must be a non-empty string without '=', '.' or surrounding spaces, got {name!r}")
    if not callable(factory):
        raise TypeError(f"method {name!r}: factory must be callable, got {factory!r}")
    if build_filter is not None and not callable(build_filter):
        raise TypeError(f"method {name!r}: build_filter must be callable or None, got {build_filter!r}")
    method = Method(name=name, factory=factory, label=name if label is None else str(label),
                    paper_table1=dict(paper_table1 or {}), paper_table2=dict(paper_table2 or {}),
                    build_filter=build_filter, color=color, maps=bool(maps))
    METHODS[name] = method
    return method


def _composed(name: str, make_mapper: Optional[Callable] = None, make_barrier: Optional[Callable] = None,
              mapper_keys: Optional[Callable[[dict], Any]] = None) -> tuple[Callable[..., gym.Env], Callable[[Any, Any], Any]]:
    """``(factory, build_filter)`` of GP-CBF's composition (``build_gpcbf_filter``) with the parts
    ``make_mapper`` / ``make_barrier`` swapped in and the mapper's section of the flat keys
    ``mapper_keys`` (``gpcbf_gym.filters.config``)."""

    def build_filter(base: Any, config: Any) -> Any:
        from .filters.compose import build_gpcbf_filter

        return build_gpcbf_filter(base, config, make_mapper=make_mapper, make_barrier=make_barrier, name=name,
                                  mapper_keys=mapper_keys)

    def factory(env: gym.Env, threaded: bool = False, timing: bool = False, config: Any = None,
                **flat: Any) -> gym.Env:
        from .wrappers.filter_wrapper import SafetyFilterWrapper

        if config is not None and flat:
            raise TypeError(f"{name} takes config= or flat config keys, not both; got config= and {sorted(flat)}")
        given = flat if config is None else config
        return SafetyFilterWrapper(env, make_filter=lambda base: build_filter(base, given), threaded=threaded,
                                   timing=timing)

    factory.__qualname__ = factory.__name__ = f"make_{name}"
    return factory, build_filter


def register_mapper(name: str, mapper: type, *, config: Optional[type] = None, label: Optional[str] = None,
                    color: Optional[str] = None) -> Method:
    """Register method ``name``: ``mapper`` → RefinedBarrier → CBF-QP, GP-CBF with another map source.

    It takes the keys of GP-CBF but the GP-SDF mapper's (``RefineConfig``, ``FilterConfig``,
    ``SchedulerConfig`` fields, ``map_resolution``), and those of ``config``; it maps scans
    (``bench``'s per-env presets apply) and can replay a bag.

    :param name: the method's name (as :func:`register_method`).
    :param mapper: a :class:`~gpcbf_gym.mapping.Mapper` subclass, built as ``mapper(grid)`` on the
        map grid, or ``mapper(grid, config)``.
    :param config: the mapper's config dataclass (with a ``paper()`` preset); its fields become
        method keys. None: the mapper takes none.
    :param label: its name in tables (default: ``name``). :param color: its figure colour.
    :raises TypeError: ``mapper`` is not a Mapper subclass.
    """
    from .mapping.base import Mapper

    if not (isinstance(mapper, type) and issubclass(mapper, Mapper)):
        raise TypeError(f"method {name!r}: mapper must be a gpcbf_gym.mapping.Mapper subclass, got {mapper!r}")

    def make_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
        return mapper(grid) if config is None else mapper(grid, mapper_config)

    def mapper_keys(flat: dict) -> Any:
        from .filters.config import take_fields

        return take_fields(config, flat)

    factory, build_filter = _composed(name, make_mapper=make_mapper, mapper_keys=None if config is None else mapper_keys)
    return register_method(name, factory, label=label, color=color, maps=True, build_filter=build_filter)


def register_barrier(name: str, barrier: type, *, label: Optional[str] = None, color: Optional[str] = None) -> Method:
    """Register method ``name``: the GP-SDF mapper (its sound bound, as in ``gpcbf_sound``) → ``barrier`` →
    CBF-QP, GP-CBF with another value function.

    It takes GP-CBF's keys; the ``RefineConfig`` ones reach the barrier as its config. It maps
    scans (``bench``'s per-env presets apply) and can replay a bag.

    :param name: the method's name (as :func:`register_method`).
    :param barrier: a :class:`~gpcbf_gym.barriers.Barrier` subclass, built as
        ``barrier(grid2d, dynamics, refine_config)`` (``RefinedBarrier``'s signature).
    :param label: its name in tables (default: ``name``). :param color: its figure colour.
    :raises TypeError: ``barrier`` is not a Barrier subclass.
    """
    from .barriers.base import Barrier

    if not (isinstance(barrier, type) and issubclass(barrier, Barrier)):
        raise TypeError(f"method {name!r}: barrier must be a gpcbf_gym.barriers.Barrier subclass, got {barrier!r}")

    def make_barrier(base_env: Any, grid: Any, refine_cfg: Any) -> Any:
        return barrier(grid, base_env.dynamics, refine_cfg)

    from .filters.config import sound_gp_sdf_keys

    factory, build_filter = _composed(name, make_barrier=make_barrier, mapper_keys=sound_gp_sdf_keys)
    return register_method(name, factory, label=label, color=color, maps=True, build_filter=build_filter)


def get_method(name: str) -> Method:
    """The entry of ``name``.

    :raises KeyError: no method of that name (the message lists the registered ones).
    """
    try:
        return METHODS[name]
    except KeyError:
        raise KeyError(f"unknown method {name!r}; available: {', '.join(sorted(METHODS))}") from None


def import_factory(path: str) -> Callable[..., gym.Env]:
    """The method factory at ``"module:attr"`` (``factory(env, **config) -> wrapped env``).

    :raises ValueError: ``path`` is not ``module:attr``, or the module or attribute is missing.
    :raises TypeError: the attribute is not callable.
    """
    import importlib

    module, sep, attr = str(path).partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"a method factory is given as module:attr, got {path!r}")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise ValueError(f"method factory {path!r}: cannot import {module!r} ({exc})") from None
    except AttributeError:
        raise ValueError(f"method factory {path!r}: module {module!r} has no attribute {attr!r}") from None
    if not callable(factory):
        raise TypeError(f"method factory {path!r} is not callable")
    return factory


def resolve_method(item: str) -> str:
    """The method name of ``item``: a registered name, or ``NAME=module:attr``, which imports the
    factory and registers it under NAME (so it reaches the episode loop, the records and the plots).

    :raises KeyError: an unregistered name without a factory.
    :raises ValueError: a malformed ``NAME=module:attr``, a factory that cannot be imported, or a
        NAME registered already for another factory (a built-in is never replaced by accident).
    """
    name, sep, path = str(item).partition("=")
    if not sep:
        get_method(name)
        return name
    if name in METHODS and METHODS[name].factory is not import_factory(path):
        raise ValueError(f"method {name!r} is registered already; give the factory another name")
    register_method(name, import_factory(path))
    return name


def method_label(name: str) -> str:
    """The table/figure label of ``name`` (the name itself for an unregistered one)."""
    method = METHODS.get(name)
    return name if method is None else method.label


def paper_methods() -> list[str]:
    """The registered methods that have a row in the paper's Table I, in registration order."""
    return [m.name for m in METHODS.values() if m.paper_table1]


def replay_methods() -> list[str]:
    """The registered methods that a bag can be replayed through (those with ``build_filter``)."""
    return [m.name for m in METHODS.values() if m.build_filter is not None]


# --- the built-in methods ------------------------------------------------------------------------
def no_filter(env: gym.Env, **config: Any) -> gym.Env:
    """The nominal controller alone, no safety filter: the unsafe reference.

    It filters nothing, but takes the grid keys (``map_resolution`` and the ``RefineConfig``
    fields) that ``bench`` gives every method, because they set the grid its Oracle reference is
    computed on; any other key raises ``TypeError``, as every method's unknown keys do.

    :param env: the env, returned as it is.
    :param config: grid keys only.
    """
    from .reachability import RefineConfig

    grid_keys = {f.name for f in dataclasses.fields(RefineConfig)} | {"map_resolution"}
    unknown = sorted(set(config) - grid_keys)
    if unknown:
        raise TypeError(f"method 'none' got unknown config keys: {unknown} (it takes only the reference grid's keys)")
    return env


def _wrapper(module: str, cls_name: str, doc: str) -> Callable[..., gym.Env]:
    """A factory for ``module.cls_name(env, **config)``, imported on use (keeps the CLI import light)."""

    def factory(env: gym.Env, **config: Any) -> gym.Env:
        import importlib

        return getattr(importlib.import_module(module), cls_name)(env, **config)

    factory.__doc__ = doc
    factory.__qualname__ = factory.__name__ = f"make_{cls_name}"
    return factory


def _filter_builder(name: str, part_module: Optional[str] = None, **part_names: str) -> Callable[[Any, Any], Any]:
    """``build_filter`` of a method composed by ``build_gpcbf_filter``, with the parts
    ``part_names`` (``make_mapper="isdf_mapper"``, ``mapper_keys="isdf_keys"``) read from
    ``part_module`` on use; it takes a ``GPCBFConfig`` or flat keys."""

    def build(base: Any, config: Any) -> Any:
        import importlib

        from .filters.compose import build_gpcbf_filter

        parts = {}
        if part_module is not None:
            mod = importlib.import_module(part_module)
            parts = {role: getattr(mod, attr) for role, attr in part_names.items()}
        return build_gpcbf_filter(base, config, name=name, **parts)

    return build


_build_composed = _filter_builder("GPCBF")
_build_gpcbf_sound = _filter_builder("GPCBFSound", "gpcbf_gym.filters.config", mapper_keys="sound_gp_sdf_keys")

# The paper's Table I (section V) and Table II (GP-CBF, Warehouse, first 7 goals).
register_method(
    "oracle", _wrapper("gpcbf_gym.baselines", "Oracle", "Oracle: the true SDF → refineCBF → QP (upper bound)."),
    label="Oracle", color="#000000",
    paper_table1={"SimpleNav": (5, 5, 125, 44), "Warehouse": (9, 9, 896, 262)})
register_method(
    "gpsdf", _wrapper("gpcbf_gym.baselines", "GPSDF", "GP-SDF used directly as h in the QP, no refinement."),
    label="GP-SDF", color="#1f77b4", maps=True,
    paper_table1={"SimpleNav": (4, 5, 56, 30), "Warehouse": (0, 9, 7, 2)},
    build_filter=_filter_builder("GPSDF", "gpcbf_gym.baselines.gp_sdf", make_barrier="raw_sdf_barrier"))
register_method(
    "sdfcbf", _wrapper("gpcbf_gym.baselines", "SDFCBF", "SDF-CBF (No GP): occupancy + distance transform → refineCBF → QP."),
    label="SDF-CBF (No GP)", color="#ff7f0e", maps=True,
    paper_table1={"SimpleNav": (5, 5, 142, 64), "Warehouse": (2, 9, 178, 55)},
    build_filter=_filter_builder("SDFCBF", "gpcbf_gym.baselines.sdf_cbf", make_mapper="occupancy_mapper",
                                  mapper_keys="occupancy_keys"))
register_method(
    "dstar", _wrapper("gpcbf_gym.baselines", "DStarLite", "D* Lite on the GP-SDF map, PD waypoint tracking, no filter."),
    label="D* Lite", color="#9467bd", maps=True,
    paper_table1={"SimpleNav": (5, 5, 96, 28), "Warehouse": (2, 9, 98, 57)})
register_method(
    "isdf", _wrapper("gpcbf_gym.baselines", "ISDF", "iSDF: online neural SDF → refineCBF → QP."),
    label="iSDF", color="#2ca02c", maps=True,
    paper_table1={"SimpleNav": (5, 5, 134, 44), "Warehouse": (0, 9, 43, 12.5)},
    build_filter=_filter_builder("ISDF", "gpcbf_gym.baselines.isdf", make_mapper="isdf_mapper",
                                  mapper_keys="isdf_keys"))
def _gpcbf_paper(env: gym.Env, config: Any = None, **flat: Any) -> gym.Env:
    """GP-CBF with the paper's map bound (eq. 15 as published), the GP-SDF bound alone: the
    method of its tables. The bound's keys (:data:`~gpcbf_gym.mapping.gp_sdf_config.PAPER_BOUND`)
    lie below the flat keys; a whole ``config=`` is used as it is."""
    from .mapping.gp_sdf_config import PAPER_BOUND
    from .wrappers import GPCBFSound

    if config is not None:
        return GPCBFSound(env, config=config, **flat)
    return GPCBFSound(env, **{**PAPER_BOUND, **flat})


def _build_gpcbf_paper(base: Any, config: Any) -> Any:
    from .mapping.gp_sdf_config import PAPER_BOUND

    return _build_composed(base, {**PAPER_BOUND, **config} if isinstance(config, Mapping) else config)


# The paper's GP-CBF, with the paper's rows of Tables I and II; the default GP-CBF differs from it
# in the map's bound: GPSDFConfig.sound() joined with the free-space bound (docs/soundness.md).
register_method(
    "gpcbf_paper", _gpcbf_paper, label="GP-CBF (paper's bound)", color="#d62728", maps=True,
    paper_table1={"SimpleNav": (5, 5, 165, 63), "Warehouse": (9, 9, 1780, 422)},
    paper_table2={(30.0, 0.01): (7, 7, 1120, 284), (30.0, 0.05): (7, 7, 1780, 422), (15.0, 0.03): (7, 7, 1701, 580),
                  (8.0, 0.01): (0, 7, 48, 10), (8.0, 0.05): (0, 7, 47, 7)},
    build_filter=_build_gpcbf_paper)
register_method(
    "gpcbf", _wrapper("gpcbf_gym.wrappers", "GPCBF",
                      "GP-CBF (the GP-SDF mapper's sound bound joined with the free-space bound → refineCBF → OSQP QP)."),
    label="GP-CBF (ours)", color="#8c564b", maps=True,
    build_filter=_filter_builder("GPCBF", "gpcbf_gym.filters.config", make_mapper="gp_free_space_mapper",
                                  mapper_keys="sound_gp_sdf_keys"))
register_method(
    "gpcbf_sound", _wrapper("gpcbf_gym.wrappers", "GPCBFSound",
                            "GP-CBF on the GP-SDF mapper's sound bound alone (no free-space bound)."),
    label="GP-CBF, GP-SDF bound only", color="#bcbd22", maps=True, build_filter=_build_gpcbf_sound)
register_method(
    "freespace", _wrapper("gpcbf_gym.baselines.free_space", "FreeSpaceCBF",
                          "Free-space CBF: the beams' free-space bound → refineCBF → QP."),
    label="Free-space CBF", color="#17becf", maps=True,
    build_filter=_filter_builder("FreeSpaceCBF", "gpcbf_gym.baselines.free_space", make_mapper="free_space_mapper",
                                  mapper_keys="free_space_keys"))
register_method("none", no_filter, label="PD only (no filter)", color="#7f7f7f")
