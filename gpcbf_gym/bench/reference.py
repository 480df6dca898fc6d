"""The Oracle reference of ``gpcbf-gym bench``: h* converged on the exact map of a world, cached
per (world, grid, refine config) in memory and on disk (``$GPCBF_GYM_CACHE``, default
``~/.cache/gpcbf_gym``; ``GPCBF_GYM_CACHE=off`` disables the disk cache), and the bit-packed
masks the records keep of certified sets.
"""
from __future__ import annotations

import base64
import dataclasses
import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .._compile_cache import cache_root

__all__ = ["OracleReference", "oracle_reference", "reference_grid", "encode_mask", "decode_mask"]


# --- the Oracle reference ------------------------------------------------------------------------
@dataclass
class OracleReference:
    """The Oracle's converged CBVF h* on a grid and its safe set S* = {h* ≥ 0}.

    :param barrier: the converged :class:`RefinedBarrier` (lookups of h*(x)).
    :param safe: boolean mask of S* on the 4-D grid.
    :param converged: whether the refine reached ``convergence_eps`` within ``max_iterations``.
    :param build_time_s: wall time of the convergence (0 when loaded from a cache).
    """

    barrier: Any
    safe: np.ndarray
    converged: bool
    build_time_s: float

    @property
    def n_safe(self) -> int:
        return int(np.count_nonzero(self.safe))

    def value(self, state: np.ndarray) -> float:
        return float(self.barrier.value_and_grad(state)[0])


_REFERENCES: dict[str, OracleReference] = {}


def _cache_dir() -> Optional[Path]:
    root = cache_root()
    return None if root is None else root / "oracle"


def _reference_key(world, grid2d, dynamics, config) -> str:
    # The world's repr lists every obstacle, so two worlds with the same name but different
    # geometry (a loaded file edited in place) never share a reference.
    # (the frontier only schedules a refine: a converged h does not depend on it)
    refine = tuple(getattr(config, f.name) for f in dataclasses.fields(config) if f.name != "frontier_windows")
    text = repr((world, grid2d.lo, grid2d.hi, tuple(grid2d.shape), type(dynamics).__name__, repr(dynamics), refine))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def oracle_reference(world, grid2d, dynamics=None, config=None) -> OracleReference:
    """h* for ``world`` on ``grid2d``: a RefinedBarrier converged on the ground-truth ℓ.

    Cached in memory and (unless ``GPCBF_GYM_CACHE=off``) on disk, keyed by the world geometry,
    the grid and the refine config.

    :param world: the world (its exact SDF is the constraint).
    :param grid2d: the (px, py) grid, normally the evaluated method's own.
    :param dynamics: robot model (default Jackal4D).
    :param config: ``RefineConfig`` (default the paper preset).
    """
    from ..dynamics import Jackal4D
    from ..mapping import GroundTruthMapper
    from ..barriers import RefinedBarrier
    from ..reachability import RefineConfig

    dynamics = Jackal4D() if dynamics is None else dynamics
    config = RefineConfig.paper() if config is None else config
    key = _reference_key(world, grid2d, dynamics, config)
    if key in _REFERENCES:
        return _REFERENCES[key]
    barrier = RefinedBarrier(grid2d, dynamics, config)
    gt = GroundTruthMapper(world, grid2d)
    barrier.set_constraint(gt.sdf)
    cache = _cache_dir()
    path = None if cache is None else cache / f"{world.name}_{key}.npy"
    t0 = time.perf_counter()
    converged = True
    loaded = False
    if path is not None and path.exists():
        try:
            h = np.load(path)
            barrier.set_values(h)
            loaded = True
        except (ValueError, OSError):  # a truncated or stale file: recompute it
            loaded = False
    if not loaded:
        _, converged = barrier.converge()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            # write-then-rename: parallel workers computing the same reference never read a
            # half-written file
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
            np.save(tmp, np.asarray(barrier.values))
            os.replace(tmp, path)
    ref = OracleReference(barrier, np.asarray(barrier.values) >= 0.0, bool(converged),
                          0.0 if loaded else time.perf_counter() - t0)
    _REFERENCES[key] = ref
    return ref


# --- helpers -------------------------------------------------------------------------------------
def encode_mask(mask: np.ndarray) -> dict[str, Any]:
    """A boolean array as JSON: ``{"shape": [...], "bits": base64(packbits)}``."""
    mask = np.asarray(mask, dtype=bool)
    return {"shape": list(mask.shape), "bits": base64.b64encode(np.packbits(mask.ravel())).decode("ascii")}


def decode_mask(enc: dict[str, Any]) -> np.ndarray:
    """Inverse of :func:`encode_mask`."""
    shape = tuple(int(s) for s in enc["shape"])
    bits = np.frombuffer(base64.b64decode(enc["bits"]), dtype=np.uint8)
    return np.unpackbits(bits, count=int(np.prod(shape))).astype(bool).reshape(shape)


def reference_grid(base, barrier, method_config: dict):
    """The grid and refine config the Oracle reference must use to be comparable with the
    method: the method's own barrier grid where it refines one (a ``RefinedBarrier``), else one
    built from its config keys."""
    from ..barriers import RefinedBarrier
    from ..filters.config import refine_keys
    from ..grid2d import Grid2D

    if isinstance(barrier, RefinedBarrier):
        return barrier.grid2d, barrier.config
    config, resolution = refine_keys(method_config)
    return Grid2D.from_bounds(base.world.bounds, resolution), config
