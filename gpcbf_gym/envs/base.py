"""The ``RobotEnv`` contract: what a safety filter and the nominal policies need of an env.

A safety filter sizes its grids by the env's map bounds, builds its model from the env's
dynamics and period, follows the env's world across resets and turns actions into the physical
input u and back; the planner and the learned policies read the same members. ``NavEnv`` (and
so ``RandomNavEnv`` and ``BarnEnv``) and ``JackalROS2Env`` provide them; an env of your own
that provides them can be filtered and driven the same way.

This module imports nothing heavy, so a filter can name the contract without loading the
simulator.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from ..dynamics import ControlAffineDynamics
    from ..worlds.world import World

__all__ = ["RobotEnv", "ROBOT_ENV_MEMBERS", "check_robot_env"]


@runtime_checkable
class RobotEnv(Protocol):
    """The members of an (unwrapped) env that the filter and the policies read.

    A ``typing.Protocol``: an env need not subclass it, only provide the members;
    ``isinstance(env.unwrapped, RobotEnv)`` checks that they are there.

    * ``dynamics``: the robot model (a :class:`~gpcbf_gym.dynamics.ControlAffineDynamics`).
    * ``dt``: the control period, s (one ``step``).
    * ``world``: the :class:`~gpcbf_gym.worlds.World` simulated now; a reset that changes the
      world makes it a new object.
    * ``map_bounds``: ``(xmin, ymin, xmax, ymax)``, m, a box holding every world the env can
      simulate (the filter's grids span it, so they keep their shapes across worlds).
    * ``world_varies``: whether a reset can change the world (the filter then refines only on
      kernel shapes fixed by ``map_bounds``).
    * ``action_to_control(action)`` / ``control_to_action(u)``: the env's action ↔ the physical
      input u = [a, ω], each the inverse of the other.
    """

    dynamics: "ControlAffineDynamics"
    dt: float
    world: "World"
    world_varies: bool

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """The box holding every world of the env, m."""
        ...

    def action_to_control(self, action: Any) -> np.ndarray:
        """The env's action → the physical input u."""
        ...

    def control_to_action(self, u: Any) -> np.ndarray:
        """The physical input u → the env's action."""
        ...


#: the members :class:`RobotEnv` requires, in the order the error of :func:`check_robot_env` names them
ROBOT_ENV_MEMBERS: tuple[str, ...] = ("dynamics", "dt", "world", "map_bounds", "world_varies", "action_to_control",
                                      "control_to_action")


def check_robot_env(base: Any, who: str) -> RobotEnv:
    """``base`` (an unwrapped env, or any object standing in for one), checked against :class:`RobotEnv`.

    :param base: the object. :param who: the part that needs it, for the error.
    :raises TypeError: a member is missing (the message names them).
    """
    if isinstance(base, RobotEnv):
        return base
    missing = [name for name in ROBOT_ENV_MEMBERS if not hasattr(base, name)]
    raise TypeError(f"{who} needs a gpcbf_gym robot env (gpcbf_gym.envs.base.RobotEnv); {type(base).__name__} has no "
                    f"{', '.join(f'`{m}`' for m in missing)}")
