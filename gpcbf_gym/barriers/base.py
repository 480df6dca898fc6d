"""The ``Barrier`` contract: what the safety filter needs of a value function h(x).

A barrier takes each new map ℓ_sdf from the filter (:meth:`Barrier.set_constraint`), is refined
on Algorithm 1's schedule (:meth:`Barrier.refine`, :meth:`Barrier.converge`) and answers the
40 Hz QP's question, h(x) and ∇h(x) (:meth:`Barrier.value_and_grad`). The refined CBVF of
eq. (18) (:class:`~gpcbf_gym.barriers.RefinedBarrier`) and the raw SDF of the GP-SDF baseline
(:class:`~gpcbf_gym.barriers.SDFBarrier`) both implement it.
"""
from __future__ import annotations

import abc
from typing import TYPE_CHECKING, Any, ClassVar, Optional, Sequence

import numpy as np

if TYPE_CHECKING:
    from ..grid2d import Grid2D
    from ..reachability.grid import StateGrid

__all__ = ["Barrier"]

#: capability flag → the members a barrier declaring it overrides
_CAPABILITIES = {
    "supports_async_refine": ("refine_async", "publish", "pending"),
    "supports_region_convergence": ("converge_region",),
    "has_value_grid": ("values", "v_min"),
    "supports_frontier": ("refine", "refine_async"),
}


class Barrier(abc.ABC):
    """h(x) for the CBF-QP of eq. (20), refined against the newest map.

    An abstract base class rather than a ``typing.Protocol``, for the reasons of
    :class:`~gpcbf_gym.mapping.Mapper`: the optional capabilities come with defaults a barrier
    inherits, and the filter reads declared flags instead of asking ``hasattr``. Subclass it.

    Required (abstract): :meth:`set_constraint`, :meth:`refine` (taking ``center`` by keyword),
    :meth:`converge`, :meth:`value_and_grad` and :meth:`safe_fraction`.

    Declared properties and optional capabilities (class flags, ``False`` here):

    * ``reads_map_at_refine``: ℓ is read only when the barrier refines, never by a lookup, so a
      map handed over and replaced before the next refine is never used; the filter may then
      skip building it (``SchedulerConfig.lazy_map``). False: every map must reach the barrier.
    * ``supports_async_refine``: :meth:`refine_async` dispatches a refine and returns at once,
      lookups answer from the previous h until :meth:`publish`, :attr:`pending` says one is
      dispatched (``SchedulerConfig.async_refine``). The default :meth:`refine_async` refines
      and publishes at once.
    * ``supports_region_convergence``: :meth:`converge_region` converges on a (px, py) box only,
      for the first convergence on a large map. The default converges everywhere.
    * ``supports_frontier``: :meth:`refine` and :meth:`refine_async` take ``frontier=True`` (a
      scheduled update also refines where the map grew beyond the robot's window); the filter
      passes it to a barrier that declares it.
    * ``has_value_grid``: h is stored on a grid, and the pictures, the start check and the
      certified-set counts read it there: :attr:`values` (the array), :attr:`grid2d` (the map
      grid whose (px, py) nodes it uses), :attr:`grid` (the :class:`StateGrid` ``values`` lie
      on, or None where they lie on ``grid2d`` alone, h = ℓ_sdf(px, py) on the speeds ≥ v_min)
      and :attr:`v_min` (the speed floor of eq. (19), m/s). A barrier without it is only asked
      h(x) and ∇h(x).

    :meth:`reset` (forget the episode) and :meth:`warm_up` (compile ahead) default to doing
    nothing. A subclass that sets a capability flag must override that capability's methods
    (checked when the class is defined).
    """

    reads_map_at_refine: ClassVar[bool] = False
    supports_async_refine: ClassVar[bool] = False
    supports_region_convergence: ClassVar[bool] = False
    has_value_grid: ClassVar[bool] = False
    supports_frontier: ClassVar[bool] = False
    #: (has_value_grid) the state grid ``values`` lie on; None: they lie on ``grid2d``
    grid: Optional["StateGrid"] = None
    #: (has_value_grid) the map grid ℓ_sdf arrives on
    grid2d: Optional["Grid2D"] = None

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for flag, names in _CAPABILITIES.items():
            missing = [n for n in names if getattr(cls, flag) and getattr(cls, n) is getattr(Barrier, n)]
            if missing:
                raise TypeError(f"{cls.__name__} declares {flag} but does not override {', '.join(missing)}")

    # --- required ------------------------------------------------------------------------
    @abc.abstractmethod
    def set_constraint(self, l_sdf: np.ndarray, dirty: Optional[tuple[float, float, float, float]] = None) -> None:
        """Take a new map (not yet refined against).

        :param l_sdf: ℓ_sdf on the mapper's grid nodes, negative where not certified free.
        :param dirty: ``(xmin, ymin, xmax, ymax)`` in m where it changed; None: unknown.
        """

    @abc.abstractmethod
    def refine(self, center: Optional[Sequence[float]] = None) -> Any:
        """One scheduled refine update (around ``center``, the robot's state, when given).

        :param center: the state whose (px, py) the update's window is centred on.
        """

    @abc.abstractmethod
    def converge(self) -> Any:
        """Refine to convergence (Algorithm 1, line 2)."""

    @abc.abstractmethod
    def value_and_grad(self, state: Sequence[float]) -> tuple[float, np.ndarray]:
        """h(x) and ∇h(x) at one state, finite.

        :param state: the robot state.
        """

    def value(self, state: Sequence[float]) -> float:
        """h(x) at one state (the filter's sampled-data check reads it); default: from
        :meth:`value_and_grad`.

        :param state: the robot state.
        """
        return float(self.value_and_grad(state)[0])

    @abc.abstractmethod
    def safe_fraction(self) -> float:
        """The share of the barrier's grid with h ≥ 0."""

    # --- lifecycle -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the map and h before a new episode (nothing to forget by default)."""

    def warm_up(self, lean: bool = True) -> None:
        """Compile the scheduled refine before the episode needs it (nothing to compile by default).

        :param lean: the variant :meth:`refine_async` uses; else the one of :meth:`refine`.
        """

    # --- asynchronous refine (supports_async_refine) ----------------------------------------
    def refine_async(self, center: Sequence[float]) -> None:
        """Dispatch one refine update; lookups see it after :meth:`publish`. Default: refine now.

        :param center: as for :meth:`refine`.
        """
        self.refine(center=center)

    def publish(self) -> bool:
        """Make a dispatched update visible to lookups; whether there was one (default: never)."""
        return False

    @property
    def pending(self) -> bool:
        """Whether a dispatched update is not published yet (default: never)."""
        return False

    # --- the stored value function (has_value_grid) ------------------------------------------
    @property
    def values(self) -> np.ndarray:
        """h on :attr:`grid` (or, where it is None, on :attr:`grid2d`); raises ``RuntimeError``
        before the first map. Only a barrier declaring ``has_value_grid`` has it."""
        raise NotImplementedError(f"{type(self).__name__} does not declare has_value_grid")

    @property
    def v_min(self) -> float:
        """The speed floor of eq. (19), m/s. Only a barrier declaring ``has_value_grid`` has it."""
        raise NotImplementedError(f"{type(self).__name__} does not declare has_value_grid")

    # --- region convergence (supports_region_convergence) -----------------------------------
    def converge_region(self, box: tuple[float, float, float, float]) -> Any:
        """Converge on the (px, py) box only. Default: :meth:`converge` everywhere.

        :param box: ``(xmin, ymin, xmax, ymax)`` in m.
        """
        return self.converge()
