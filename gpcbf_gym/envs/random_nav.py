"""``RandomNavEnv``: ``NavEnv`` on a freshly generated world at every reset (``gpcbf_gym/RandomNav-v0``)."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .._checks import check_number
from ..worlds.generator import WORLD_KINDS, generate_world, world_config
from ..worlds.world import World
from .navigation import nav_observation_space
from .nav_env import NavEnv

__all__ = ["RandomNavEnv"]


class RandomNavEnv(NavEnv):
    """Goal-sequence navigation on a new generated world per episode.

    ## Description
    ``NavEnv`` (the same Jackal, LiDAR, reward, cost and ``info`` contract) whose world, start and
    goals are drawn by ``gpcbf_gym.worlds.generate_world`` at every ``reset``. Every drawn world is
    feasible: the start and all goals are connected in free space inflated by the robot radius plus
    ``margin`` (0.15 m by default), the start has at least ``start_clearance`` (0.5 m) of clearance
    and each goal ``goal_clearance`` (0.2 m). World kinds: ``forest``, ``rooms``, ``maze``,
    ``warehouse`` (``gpcbf_gym.worlds.WORLD_KINDS``; a registered kind is accepted too).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``, as ``NavEnv``.

    ## Observation Space
    As ``NavEnv`` (shape ``(7 + lidar_beams,)``), but its position bounds are those of the largest
    world the env can draw, ``(0, 0, W_max, H_max)`` (``max_size``), so the space is the same for
    every world. The number of goals may differ between worlds; the observation holds only the
    current goal, so its shape does not.

    ## Starting State
    The drawn world's ``start`` with v = 0 (or ``options["state"]``).

    ## Reset
    ``reset(seed=s)`` seeds ``np_random`` and draws the world from it: the same seed gives the same
    world, start, goals and LiDAR noise. ``reset()`` without a seed draws the next world from the
    running ``np_random``. ``reset(options={"world": w})`` uses the ``World`` ``w`` instead (its
    bounds must lie inside the observation bounds); ``options["state"]`` still overrides the start.

    ## Following a world change
    ``env.unwrapped.world`` is always the current world, and the reset ``info`` carries it as
    ``info["world"]`` (a frozen ``World``; a new world is a new object, so ``is`` tells a change).
    ``map_bounds`` is ``(0, 0, W_max, H_max)``, the box every drawn world lies in: the safety-filter
    wrappers size their grids by it, so a new world changes no array shape and compiles no new
    JAX kernel. On a world change they rebuild only what the world itself determines (the
    Oracle's ground-truth map); a learned map starts empty at every reset anyway. A wrapper that
    sizes a map or grid from the world compares ``info["world"]`` (or ``env.unwrapped.world``)
    after ``reset`` with the one it built for and rebuilds on a change.

    ## Episode End
    As ``NavEnv``: terminated when the last goal is reached or on a collision
    (``terminate_on_collision``); truncation is the registration's ``max_episode_steps``
    (900 s of simulated time).

    ## Arguments
    - ``kind``: a kind name or a sequence of them (one is picked uniformly per reset). Default
      ``"forest"``.
    - ``difficulty``: a number in [0, 1], or ``(lo, hi)`` to draw it uniformly per reset. Default 0.5.
    - ``generator``: a dict of ``WorldGenConfig`` fields that override what ``difficulty`` gives
      (e.g. ``{"size": (12, 12), "n_goals": 3}``).
    - ``max_size``: ``(W_max, H_max)`` of the observation bounds; default the largest size the
      chosen kinds allow (``WORLD_KINDS[k].size_range``) or ``generator["size"]``.
    - every ``NavEnv`` argument except ``world``: ``lidar_range``, ``lidar_noise_std``,
      ``lidar_beams``, ``lidar_fov``, ``terminate_on_collision``, ``goal_bonus``,
      ``collision_penalty``, ``progress_weight``, ``render_mode``.

    Before the first ``reset`` the env holds the world drawn from ``numpy.random.default_rng(0)``,
    so a wrapper built around a fresh env has bounds to size itself by.

    ## Version History
    - v0: initial release.
    """

    _reset_options = ("state", "world")
    #: every reset loads another world
    world_varies = True

    def __init__(
        self,
        kind: str | Sequence[str] = "forest",
        difficulty: float | tuple[float, float] = 0.5,
        generator: dict[str, Any] | None = None,
        max_size: tuple[float, float] | None = None,
        **nav_kwargs: Any,
    ) -> None:
        if "world" in nav_kwargs:
            raise TypeError("RandomNav-v0 draws its worlds; pass reset(options={'world': w}) or use Nav-v0 for a fixed one")
        kinds = (kind,) if isinstance(kind, str) else tuple(kind)
        if not kinds:
            raise ValueError("kind must name at least one world kind")
        for k in kinds:
            if k not in WORLD_KINDS:
                raise ValueError(f"unknown world kind {k!r}; registered kinds: {', '.join(sorted(WORLD_KINDS))}")
        self.kinds: tuple[str, ...] = kinds
        if np.isscalar(difficulty):
            lo = hi = check_number("difficulty", difficulty)
        else:
            lo, hi = (check_number("difficulty", d) for d in difficulty)
        if not (0.0 <= lo <= hi <= 1.0):
            raise ValueError(f"difficulty must be in [0, 1] (or lo ≤ hi in [0, 1]), got {difficulty!r}")
        self.difficulty_range: tuple[float, float] = (lo, hi)
        self.generator_overrides: dict[str, Any] = dict(generator or {})
        for k in kinds:  # a bad override or an infeasible setting fails here, not at the first reset
            world_config(k, lo, **self.generator_overrides)
            world_config(k, hi, **self.generator_overrides)
        if max_size is None:
            if "size" in self.generator_overrides:
                s = self.generator_overrides["size"]
                max_size = (s, s) if np.isscalar(s) else tuple(s)
            else:
                top = max(WORLD_KINDS[k].size_range[1] for k in kinds)
                max_size = (top, top)
        self.max_size: tuple[float, float] = tuple(check_number("max_size", s, positive=True) for s in max_size)
        first = self._draw_world(np.random.default_rng(0))
        super().__init__(world=first, **nav_kwargs)
        self.observation_space = nav_observation_space((0.0, 0.0, *self.max_size), self.lidar.beams, self.lidar.range_max)

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """``(0, 0, W_max, H_max)``, m: holds every world this env draws (the observation bounds)."""
        return (0.0, 0.0, float(self.max_size[0]), float(self.max_size[1]))

    def _draw_world(self, rng: np.random.Generator) -> World:
        kind = self.kinds[int(rng.integers(len(self.kinds)))] if len(self.kinds) > 1 else self.kinds[0]
        lo, hi = self.difficulty_range
        d = float(rng.uniform(lo, hi)) if hi > lo else lo
        seed = int(rng.integers(2**31 - 1))
        # a drawn seed, not the rng itself, so the world's name says how to make it again
        return generate_world(kind, seed=seed, difficulty=d, **self.generator_overrides)

    def _prepare_world(self, options: dict) -> None:
        world = options.get("world")
        if world is None:
            world = self._draw_world(self.np_random)
        elif not isinstance(world, World):
            raise TypeError(f"options['world'] must be a World, got {type(world).__name__}")
        else:
            xmin, ymin, xmax, ymax = world.bounds
            if xmin < 0.0 or ymin < 0.0 or xmax > self.max_size[0] or ymax > self.max_size[1]:
                raise ValueError(f"options['world'] bounds {list(world.bounds)} do not fit the observation bounds "
                                 f"[0, 0, {self.max_size[0]}, {self.max_size[1]}]; make the env with a larger max_size")
        self._load_world(world)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a new world (or take ``options["world"]``) and start on it; ``info["world"]`` is it."""
        obs, info = super().reset(seed=seed, options=options)
        info["world"] = self.world
        return obs, info
