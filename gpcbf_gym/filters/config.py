"""A composed method's settings as one typed object: :class:`GPCBFConfig`.

GP-CBF's composition (GPSDFMapper → RefinedBarrier → CBF-QP, a part swapped in by the
baselines) is set by one frozen object of frozen sections: the map grid (:class:`GridConfig`),
the mapper's config (``GPSDFConfig`` by default), ``RefineConfig``, ``FilterConfig`` (the QP of
eq. 20) and ``SchedulerConfig`` (Algorithm 1's rates). It is built once, by
:meth:`GPCBFConfig.from_flat`, and handed down to the parts; ``KEY=VALUE`` (the command line, a
record's ``method_config``) is only how it is spelled, and :meth:`GPCBFConfig.flat` spells it.

:meth:`GPCBFConfig.from_flat` is where every default that depends on something else is derived:

* the map resolution: ``map_resolution``, else ``RefineConfig.xy_resolution``
  (:func:`map_resolution`, which D* Lite's grid and the Oracle reference's grid use too);
* the QP's sampled-data period ``sample_dt``: the env's ``dt`` unless given (``sample_dt=None``
  is the continuous-time row alone);
* ``RefineConfig.clearance_margin``: what the grid and the period cannot resolve
  (:func:`~gpcbf_gym.filters.margin.clearance_margin` + the sampled row's slack) unless given;
* the mapper's config: its section's preset (``GPSDFConfig.paper()``; ``GPSDFConfig.sound()``
  for the method ``gpcbf``, :func:`sound_gp_sdf_keys`) unless a whole one is given.

The imports of the mapping and reachability packages happen on use: importing this module, like
the wrappers', loads no JAX.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional

from ..footprint import Footprint, filter_cover, point_speed
from ..grid2d import Grid2D
from .cbf_qp import FilterConfig
from .margin import clearance_margin
from .scheduler import SchedulerConfig

if TYPE_CHECKING:
    from ..envs.base import RobotEnv
    from ..reachability import RefineConfig

__all__ = ["GridConfig", "GPCBFConfig", "MapperKeys", "gp_sdf_keys", "sound_gp_sdf_keys", "gp_free_space_mapper",
           "GPCBF_PARTS", "take_fields", "check_footprint", "map_resolution", "refine_keys", "env_map_bounds", "GRID_KEY"]

#: The flat key of the map grid's spacing, m.
GRID_KEY = "map_resolution"

#: ``mapper_keys(flat) -> section``: pops the flat keys of a composition's mapper from ``flat``
#: and returns its config (or None: the mapper takes none).
MapperKeys = Callable[[dict], Any]


def env_map_bounds(env: RobotEnv) -> tuple[float, float, float, float]:
    """The box a filter for ``env`` sizes its grids by: ``env.map_bounds``, the box holding every
    world it can simulate (so the grids and their compiled kernels survive a world change), as floats.

    :param env: the env (:class:`~gpcbf_gym.envs.base.RobotEnv`).
    """
    return tuple(float(b) for b in env.map_bounds)


def take_fields(cls: type, flat: dict, base: Any = None) -> Any:
    """``base`` (default ``cls.paper()``) with the keys of ``flat`` that are fields of the frozen
    dataclass ``cls`` replaced; those keys are removed from ``flat``.

    :param cls: a config dataclass with a ``paper()`` preset. :param flat: flat keys (changed).
    :param base: the instance to start from.
    """
    names = {f.name for f in fields(cls)}
    mine = {k: flat.pop(k) for k in list(flat) if k in names}
    return replace(cls.paper() if base is None else base, **mine)


def gp_sdf_keys(flat: dict) -> Any:
    """The GP-SDF mapper's section: ``GPSDFConfig.paper()`` (or a whole ``gp_config``) with its
    fields of ``flat`` replaced.

    :param flat: flat keys; the section's are removed.
    """
    from ..mapping.gp_sdf_config import GPSDFConfig

    return take_fields(GPSDFConfig, flat, flat.pop("gp_config", None))


def sound_gp_sdf_keys(flat: dict) -> Any:
    """:func:`gp_sdf_keys` from ``GPSDFConfig.sound()``: the map bound of the method ``gpcbf``
    (a whole ``gp_config`` is the caller's choice and is used as it is).

    :param flat: flat keys; the section's are removed.
    """
    from ..mapping.gp_sdf_config import GPSDFConfig

    return take_fields(GPSDFConfig, flat, flat.pop("gp_config", None) or GPSDFConfig.sound())


def gp_free_space_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
    """GP-CBF's mapper, :func:`gpcbf_gym.mapping.union.gp_free_space_mapper` (imported on use).

    :param base_env: the env. :param grid: the map grid. :param mapper_config: its ``GPSDFConfig``.
    """
    from ..mapping.union import gp_free_space_mapper as joined

    return joined(base_env, grid, mapper_config)


#: The parts of ``build_gpcbf_filter`` that make GP-CBF (``wrappers.GPCBF``, the method ``gpcbf``,
#: ``FilteredPolicy``): the GP-SDF bound of ``GPSDFConfig.sound()`` joined with the free-space bound.
GPCBF_PARTS: dict = {"make_mapper": gp_free_space_mapper, "mapper_keys": sound_gp_sdf_keys}


def map_resolution(flat: Mapping[str, Any], refine: Optional[RefineConfig] = None) -> float:
    """The map grid's spacing, m: ``flat["map_resolution"]``, else ``refine.xy_resolution``
    (default ``RefineConfig.paper()``'s, 0.1 m). Every grid a method's keys size reads it here.

    :param flat: flat keys (read, not changed). :param refine: the method's refine config.
    """
    if GRID_KEY in flat:
        return float(flat[GRID_KEY])
    if refine is None:
        from ..reachability import RefineConfig

        refine = RefineConfig.paper()
    return float(refine.xy_resolution)


def refine_keys(flat: Mapping[str, Any]) -> tuple[RefineConfig, float]:
    """The refine config and map resolution that ``flat``'s grid keys give (``RefineConfig``
    fields and ``map_resolution``; the others are ignored): the grid of a method's Oracle
    reference, and all that the method ``none`` takes.

    :param flat: flat keys (not changed).
    """
    from ..reachability import RefineConfig

    refine = take_fields(RefineConfig, dict(flat))
    return refine, map_resolution(flat, refine)


@dataclass(frozen=True)
class GridConfig:
    """The (px, py) map grid every part shares.

    :param bounds: ``(xmin, ymin, xmax, ymax)``, m: the env's ``map_bounds``, the box holding
        every world it can simulate (so the grids, and their compiled kernels, survive a world change).
    :param resolution: the largest spacing, m (``Grid2D.from_bounds`` rounds it down to fit).
    """

    bounds: tuple[float, float, float, float]
    resolution: float

    def build(self) -> Grid2D:
        """The grid: ``Grid2D.from_bounds(bounds, resolution)``."""
        return Grid2D.from_bounds(self.bounds, self.resolution)


@dataclass(frozen=True)
class GPCBFConfig:
    """The settings of one composed method (GP-CBF and the baselines built like it).

    Build it with :meth:`from_flat` (which derives the defaults that depend on the env or on
    other settings), or by hand from its sections; pass it as ``GPCBF(env, config=...)``.

    :param grid: the map grid (:class:`GridConfig`).
    :param mapper: the mapper's config (``GPSDFConfig`` for GP-CBF; None: the mapper takes none).
    :param refine: the value function's ``RefineConfig`` (its ``clearance_margin`` included).
    :param qp: the filter QP's ``FilterConfig`` (its ``sample_dt`` included).
    :param schedule: Algorithm 1's ``SchedulerConfig``.
    :param footprint: the robot's :class:`~gpcbf_gym.footprint.Footprint` the value function
        certifies (the env's unless the flat key ``footprint`` names another).
    """

    grid: GridConfig
    mapper: Any
    refine: RefineConfig
    qp: FilterConfig
    schedule: SchedulerConfig
    footprint: Footprint = Footprint.disk()

    @classmethod
    def from_flat(cls, env: RobotEnv, flat: Optional[Mapping[str, Any]] = None, *,
                  mapper_keys: Optional[MapperKeys] = gp_sdf_keys, name: str = "GPCBF") -> "GPCBFConfig":
        """The config that flat keys give for ``env``; every derived default is set here.

        :param env: the env (:class:`~gpcbf_gym.envs.base.RobotEnv`: its ``dt``, ``map_bounds``
            and ``dynamics.max_speed()``).
        :param flat: fields of ``RefineConfig``, the mapper's config, ``FilterConfig`` and
            ``SchedulerConfig``, ``map_resolution`` (m), or whole configs as ``refine_config``,
            ``gp_config`` (the mapper's own key), ``filter_config``, ``scheduler_config``, and
            ``footprint`` (any spelling :meth:`Footprint.parse` reads; default: the env's).
        :param mapper_keys: the mapper's section (:func:`gp_sdf_keys`; None: it takes no keys).
        :param name: labels errors.
        :raises TypeError: a key no section takes, or a model without ``max_speed()`` whose
            clearance margin is to be derived.
        """
        from ..reachability import RefineConfig

        cfg = dict(flat or {})
        # Derived unless the flat key says otherwise (sample_dt=None: the continuous row alone;
        # clearance_margin=0: none), also when a whole config object is given with the core's
        # defaults, so that passing refine_config= or filter_config= never drops them silently.
        margin_given = "clearance_margin" in cfg
        sample_dt_given = "sample_dt" in cfg
        refine = take_fields(RefineConfig, cfg, cfg.pop("refine_config", None))
        qp = take_fields(FilterConfig, cfg, cfg.pop("filter_config", None))
        if not sample_dt_given and qp.sample_dt is None:  # the held input's period: the env's step
            qp = replace(qp, sample_dt=float(env.dt))
        schedule = take_fields(SchedulerConfig, cfg, cfg.pop("scheduler_config", None))
        grid = GridConfig(bounds=env_map_bounds(env), resolution=map_resolution(cfg, refine))
        cfg.pop(GRID_KEY, None)
        footprint = Footprint.parse(cfg.pop("footprint", getattr(env, "footprint", None)))
        # last: a mapper's own config may share a field name with the sections above, which take it
        mapper = None if mapper_keys is None else mapper_keys(cfg)
        if cfg:
            raise TypeError(f"{name} got unknown config keys: {sorted(cfg)}")
        if not margin_given and refine.clearance_margin == 0.0:
            speed = env.dynamics.max_speed()
            if speed is None and qp.sample_dt is not None:
                raise TypeError(f"{name}: {type(env.dynamics).__name__} declares no max_speed(), which the clearance "
                                "margin's motion-between-samples term needs; define it or pass clearance_margin=")
            # the disk's radius, or the radius of the footprint's cover disks, whose centres move
            # at v + ω·ρ as the robot turns
            spacing = grid.build().spacing
            radius = filter_cover(footprint, spacing, refine.n_theta).radius
            if speed is not None and not footprint.is_disk:
                speed = point_speed(footprint, spacing, refine.n_theta, speed, _max_turn_rate(env.dynamics))
            refine = replace(refine, clearance_margin=clearance_margin(
                *spacing, radius, speed, qp.sample_dt)
                + (qp.sample_slack if qp.sample_dt is not None else 0.0))
        check_footprint(footprint, getattr(env, "footprint", None), name)
        return cls(grid=grid, mapper=mapper, refine=refine, qp=qp, schedule=schedule, footprint=footprint)

    def flat(self) -> dict[str, Any]:
        """Every setting as flat keys (``map_resolution`` and the sections' fields; the grid's
        bounds are the env's): ``from_flat(env, config.flat())`` rebuilds ``config`` for an env
        with the same map bounds."""
        out: dict[str, Any] = {}
        for section in (self.mapper, self.refine, self.qp, self.schedule):
            if section is not None:
                out.update({f.name: getattr(section, f.name) for f in fields(section)})
        out[GRID_KEY] = self.grid.resolution
        out["footprint"] = self.footprint.to_dict()
        return out

    def check_env(self, env: RobotEnv, name: str = "GPCBF") -> "GPCBFConfig":
        """This config, checked against ``env``: its grid must span ``env.map_bounds``.

        :raises ValueError: the grid was built for other map bounds, or the config certifies a
            footprint that does not hold the env's (:func:`check_footprint`).
        """
        check_footprint(self.footprint, getattr(env, "footprint", None), name)
        bounds = env_map_bounds(env)
        if tuple(self.grid.bounds) != bounds:
            raise ValueError(f"{name}: config's grid spans {tuple(self.grid.bounds)}, but the env's map bounds are "
                             f"{bounds}; build it with GPCBFConfig.from_flat(env, ...)")
        return self


def check_footprint(certified: Footprint, robot: Any, name: str = "GPCBF") -> None:
    """Refuse a filter whose certified footprint may not hold the robot's: it must be the robot's
    own, or a disk at least the robot's circumradius.

    :param certified: the config's footprint. :param robot: the env's (None: the default disk).
    :raises ValueError: otherwise.
    """
    robot = Footprint.parse(robot)
    if certified.same_shape(robot) or (certified.is_disk and certified.radius >= robot.circumradius - 1e-12):
        return
    raise ValueError(f"{name}: the filter certifies the footprint {certified.name!r} but the robot is "
                     f"{robot.name!r}, which it does not hold; give the env footprint={certified.name!r} or leave "
                     "the filter's footprint to the env")


def _max_turn_rate(dynamics: Any) -> float:
    """The model's largest |ω|, rad/s (its control named ``omega``).

    :raises TypeError: a model without an ``omega`` control.
    """
    names = tuple(getattr(dynamics, "control_names", ()))
    if "omega" not in names:
        raise TypeError(f"{type(dynamics).__name__} has no control named 'omega'; a polygon footprint needs the "
                        "turn rate to bound how fast its corners move")
    k = names.index("omega")
    return float(max(abs(dynamics.control_lo[k]), abs(dynamics.control_hi[k])))
