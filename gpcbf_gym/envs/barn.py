"""``BarnEnv``: ``NavEnv`` on the BARN challenge's 300 worlds under its rules (``gpcbf_gym/BARN-v0``)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..worlds.barn import BARN_TIME_LIMIT_S, BARN_WORLD_COUNT, BarnResult, barn_world, check_barn_index, parse_barn_indices
from .nav_env import NavEnv

__all__ = ["BarnEnv"]


class BarnEnv(NavEnv):
    """The ICRA BARN Navigation Challenge for our Jackal: one of its 300 worlds per episode.

    ## Description
    ``NavEnv`` (the same Jackal, LiDAR, reward, cost and ``info`` contract) on BARN world
    ``world_index`` (:func:`gpcbf_gym.worlds.barn.barn_world`: cylinders of radius 0.075 m on a
    0.15 m grid in a 4.5 × 9.6 m field walled on the left, right and bottom, open at the top)
    under the challenge's rules: start (−2.25, 3) heading +y, one goal (−2.25, 13), reached within
    1 m, in 100 s, and a collision ends the episode. The world is fixed, or drawn per reset from
    ``world_indices`` (for training and sweeps).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``, as ``NavEnv``.

    ## Observation Space
    As ``NavEnv`` (shape ``(7 + lidar_beams,)``). Every BARN world has the same bounds,
    ``BARN_BOUNDS`` = (−5, −0.5, 0.5, 14.5), so the space is the same for every world.

    ## Rewards
    As ``NavEnv``: progress toward the goal, a bonus on reaching it, a penalty on a collision.

    ## BARN score (``info["barn"]``, at reset and every step)
    ``world_index``, ``success``, ``collided``, ``time_s``, ``path_length_m``, ``score`` (today's
    scale, k = 2, best 0.5) and ``score_k4`` (the older scale, k = 4, best 0.25): the episode as
    it would be scored if it ended at this step (:class:`gpcbf_gym.worlds.barn.BarnResult`), so at
    the last step, terminated or truncated, it is the episode's record. ``success`` is the goal
    reached, no collision since reset, and ``time_s`` < 100 s; until then the scores are 0.
    ``time_s`` is the simulated time since reset (the challenge starts its clock when the robot
    has moved 0.1 m from the start, which makes ours stricter by the second or less that takes).

    ## Starting State
    The start (−2.25, 3, π/2) with v = 0 (or ``options["state"]``). The seed drives the LiDAR
    noise and, with several ``world_indices``, the world drawn: the same seed gives the same episode.

    ## Reset
    ``reset(seed=s)`` draws the world index uniformly from ``world_indices`` with ``np_random``
    (nothing is drawn when there is one). ``reset(options={"world_index": i})`` uses world ``i``
    (any of 0–299) instead. ``env.unwrapped.world_index`` is the current index, the reset ``info``
    carries the world as ``info["world"]``, and a world change is a new ``World`` object (the
    same index gives the same object). ``map_bounds`` is ``BARN_BOUNDS`` for every world, so the
    safety-filter wrappers follow a change at reset without a new grid shape, as on ``RandomNav-v0``.
    ``world_varies`` is True when the env draws among several worlds.

    ## Episode End
    Terminated when the goal is reached or on a collision (``terminate_on_collision``, default
    True); truncated at 100 s by the registration's ``max_episode_steps`` = 4000 (40 Hz). With
    ``terminate_on_collision=False`` the episode goes on after a contact, but it can no longer
    succeed.

    ## Arguments
    - ``world_index``: one BARN world, an int in 0–299.
    - ``world_indices``: the worlds to draw from per reset: a sequence of ints in 0–299, or text
      for :func:`gpcbf_gym.worlds.barn.parse_barn_indices` (``"all"``, ``"0,30,60"``,
      ``"0-299:6"``). Default, with no ``world_index`` either: all 300.
    - every ``NavEnv`` argument except ``world``: ``lidar_range``, ``lidar_noise_std``,
      ``lidar_beams``, ``lidar_fov``, ``terminate_on_collision``, ``goal_bonus``,
      ``collision_penalty``, ``progress_weight``, ``cost_margin``, ``render_mode``.

    Before the first ``reset`` the env holds the first of its worlds.

    ## Version History
    - v0: initial release.
    """

    _reset_options = ("state", "world_index")

    def __init__(
        self,
        world_index: int | None = None,
        world_indices: Sequence[int] | str | None = None,
        **nav_kwargs: Any,
    ) -> None:
        if "world" in nav_kwargs:
            raise TypeError("BARN-v0 takes world_index (or world_indices), not world; use Nav-v0 for another world")
        if world_index is not None and world_indices is not None:
            raise ValueError("give world_index (one world) or world_indices (a draw per reset), not both")
        if world_index is not None:
            indices: tuple[int, ...] = (check_barn_index(world_index),)
        elif world_indices is None:
            indices = tuple(range(BARN_WORLD_COUNT))
        elif isinstance(world_indices, str):
            indices = tuple(parse_barn_indices(world_indices))
        else:
            if not isinstance(world_indices, (Sequence, np.ndarray)):
                raise TypeError(f"world_indices must be a sequence of ints or text such as '0-299:6', got {world_indices!r}")
            indices = tuple(check_barn_index(i) for i in world_indices)
            if not indices:
                raise ValueError("world_indices must name at least one BARN world")
        #: the worlds a reset draws from
        self.world_indices: tuple[int, ...] = indices
        #: the current world's index
        self.world_index: int = indices[0]
        # an instance attribute here (a class attribute on NavEnv): it depends on the arguments
        self.world_varies = len(indices) > 1
        self._collided = False
        super().__init__(world=barn_world(indices[0]), **nav_kwargs)

    def _prepare_world(self, options: dict) -> None:
        if "world_index" in options:
            index = check_barn_index(options["world_index"])
        elif len(self.world_indices) > 1:
            index = self.world_indices[int(self.np_random.integers(len(self.world_indices)))]
        else:
            index = self.world_indices[0]
        self.world_index = index
        world = barn_world(index)
        if world is not self.world:
            self._load_world(world)

    def _barn_info(self, info: dict[str, Any]) -> dict[str, Any]:
        time_s = float(info["sim_time"])
        reached = info["goals_reached"] == info["goals_total"]
        success = bool(reached and not self._collided and time_s < BARN_TIME_LIMIT_S)
        return BarnResult(self.world_index, success, time_s, self._collided).as_dict()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Pick the world (drawn, or ``options["world_index"]``) and start on it; ``info["world"]``
        is the world and ``info["barn"]`` the (empty) BARN record."""
        obs, info = super().reset(seed=seed, options=options)
        self._collided = bool(info["collision"])
        info["world"] = self.world
        info["barn"] = self._barn_info(info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        self._collided = self._collided or bool(info["collision"])
        info["barn"] = self._barn_info(info)
        return obs, reward, terminated, truncated, info
