"""The settings of the GP-SDF mapper (section IV-A of the paper): :class:`GPSDFConfig`.

One frozen dataclass for every stage of :class:`~gpcbf_gym.mapping.gp_sdf.GPSDFMapper`: the beam
samples, the BHM, the local domains, the surface extraction, the Log-GPIS (λ, σ²_on), the
softmin fusion (α of eq. (16)) and the bound of eq. (15) (τ, β, the distance cap). Its checks
reject the values that would make eq. (15) unsound (τ ≤ 0.5, a NaN β, a cap beyond a local
domain) with one-line errors.
"""
from __future__ import annotations

import math

from dataclasses import dataclass, replace

from .._checks import check_integer, check_number

__all__ = ["GPSDFConfig", "SOUND_OVERRIDES", "PAPER_BOUND"]

#: The settings :meth:`GPSDFConfig.sound` changes from the paper's (docs/soundness.md): the near
#: hit cap and occlusion-shadow trimming with a margin that grows with range. ``GPCBF(env)`` (joined
#: with the free-space bound) and ``GPCBFSound(env)`` use them by default.
SOUND_OVERRIDES: dict = {"hit_cap": "near", "occlusion_margin": 0.3, "occlusion_margin_per_m": 0.04,
                         "occlusion_margin_beam_gaps": 2.29}
#: The paper's values of those settings: ``GPCBFSound(env, **PAPER_BOUND)``, the method ``gpcbf_paper``,
#: is the paper's bound (eq. 15 as published), for its Tables I and II.
PAPER_BOUND: dict = {"hit_cap": "far", "occlusion_margin": 0.0, "occlusion_margin_per_m": 0.0,
                     "occlusion_margin_beam_gaps": 0.0}


@dataclass(frozen=True)
class GPSDFConfig:
    """Parameters of the GP-SDF mapper. Use :meth:`paper` for the paper's values.

    :param cell_half_width: half-width of a local domain, m (paper: 2.5).
    :param hinges_per_cell: BHM hinge points per axis per local domain (paper: 10, i.e. 100 basis
        functions, 0.5 m apart).
    :param rbf_scale: RBF std as a fraction of the hinge spacing.
    :param prior_var: prior variance of each BHM weight.
    :param bhm_iterations: Jaakkola EM iterations per update.
    :param free_samples_per_beam: stratified free samples along each beam.
    :param near_samples_per_beam: extra free samples in the last ``near_distance`` m before the hit.
    :param near_distance: see above, m.
    :param free_gap: free samples stop this far before the hit (at least 3·noise_std), m.
    :param occupied_weight: weight of a hit relative to a free sample.
    :param surface_resolution: fine sub-grid spacing for marching squares, m. The map
        resolution (0.1 m), not finer: the fine grid and its contour points shrink fourfold and
        twofold, and the GP kernel's cost is ∝ points. Contour vertices interpolate q linearly
        between fine nodes, and the RBF width (0.3 m) is three fine cells, so the τ-contour is
        still resolved.
    :param max_surface_points: surface points per local GP (paper: 256).
    :param tau: BHM decision threshold τ on q = P(free) (sign and surface level).
    :param lam: Log-GPIS λ (Matérn 3/2 with kernel scale √3/λ; paper: 20).
    :param noise_var: GP observation noise variance σ²_on (erl_gp_sdf: 0.01).
    :param softmin_temperature: α of eq. (16) (erl_gp_sdf: 10).
    :param invalid_position_var: position variance of a surface point whose BHM gradient
        vanishes (erl_gp_sdf: 0.25), and the cap on every position variance.
    :param position_std_floor: smallest position std of a surface point, m.
    :param beta: confidence multiplier β of eq. (15).
    :param distance_cap: saturation distance, m; must be ≤ cell_half_width. Default 1.5 m, not
        the local-domain half-width: the refine engine only needs clearance up to about the
        braking distance plus a turning margin (~1.5 m), and each local GP is evaluated on the
        nodes within the cap of its domain, (C + 2·cap)² nodes: 6561 instead of 10201 at 0.1 m.
        Saturating lower keeps a lower bound a lower bound.
    :param max_range_used: beams are used up to this range, m (``None``: the full range). A
        beam whose hit lies more than ``near_distance`` beyond it still gives free evidence up
        to ``max_range_used`` but no hit; a hit closer than that is used as usual. The paper's
        local domains make the work local; without this a scan in a large world touches many
        local domains, most of them only with grazing, far, low-information beams.
        8 m covers the refine engine's window with margin.
    :param occlusion_margin: free samples within this lateral distance of another beam's shadow
        (its ray beyond its hit, unseen) are dropped, m (0, the default: none; :meth:`sound`: 0.3). The RBFs spread a free sample's
        evidence over their width (``rbf_scale`` · hinge spacing = 0.3 m), and beside an
        occlusion edge or a surface seen at a grazing angle that certifies unseen space; see
        :func:`~gpcbf_gym.mapping.beams.shadowed`.
    :param occlusion_margin_per_m: growth of that lateral distance with the sample's range, m
        per m (0, the default; :meth:`sound`: 0.04): at range t the margin is
        ``occlusion_margin + occlusion_margin_per_m · t``. Beams fan out (t·Δθ apart), so a
        surface seen edge-on from far is hit by few beams or none, and the free samples of the
        beams beside it lie within the RBFs' reach of it; the generated-world benchmark measured
        such surfaces certified from 6–7 m with a flat 0.3 m margin (docs/soundness.md).
    :param occlusion_margin_beam_gaps: the margin's growth with range is at least this many of
        the scan's beam gaps (its median angle between neighbouring beams, rad) per m (0, the
        default; :meth:`sound`: 2.29, which is 0.04 m per m at 360 beams and 0.16 at 90): the
        fan-out that ``occlusion_margin_per_m`` covers at 360 beams, for any beam count. At 90
        beams a grazing surface 7 m off was certified 0.10 m beyond the truth without it
        (``benchmarks/soundness.py --beams 90``).
    :param hit_cap: ``"near"`` (:meth:`sound`): a node enters the safe set only with ℓ(x) ≤
        |x − hit| − ``hit_cap_sigmas``·σ − snap − radius for every hit so far, the near end of
        the hit's noise interval, also where the BHM's RBFs smooth the q = τ contour back from a
        thin wall's end or a convex corner; ``"far"`` (the default, the paper's bound): only the cap |x − hit| + 3σ + snap −
        radius, which lets ℓ over-estimate by up to 3σ + snap there (see
        :class:`~gpcbf_gym.mapping.bound.HitCap`).
    :param hit_cap_sigmas: k of the near (entry) cap, in range-noise stds (default 1).
    :param monotone: enforce Assumption 2 (the safe set only grows).
    :param monotone_floor: the monotone rule keeps ``max(new, old)`` where the previous ℓ was ≥
        this, m (≤ 0). 0 for the disk robot the map subtracts; a filter for a polygon footprint
        reads ℓ down to its cover disks' radius less the map's, and sets this there
        (:meth:`~gpcbf_gym.filters.GPCBFConfig.from_flat`), so that its ℓ(x, y, θ) only grows
        too. Any ℓ above −radius is the free branch's lower bound on a positive distance, so
        keeping the larger of two such bounds stays a lower bound.
    :param seed: seed of the free-sample positions.
    """

    cell_half_width: float = 2.5
    hinges_per_cell: int = 10
    rbf_scale: float = 0.6
    prior_var: float = 1.0
    bhm_iterations: int = 2
    free_samples_per_beam: int = 8
    near_samples_per_beam: int = 4
    near_distance: float = 1.0
    free_gap: float = 0.1
    occupied_weight: float = 2.0
    surface_resolution: float = 0.1
    max_surface_points: int = 256
    tau: float = 0.7
    lam: float = 20.0
    noise_var: float = 0.01
    softmin_temperature: float = 10.0
    invalid_position_var: float = 0.25
    position_std_floor: float = 0.05
    beta: float = 2.0
    distance_cap: float = 1.5
    max_range_used: float | None = 8.0
    occlusion_margin: float = 0.0
    occlusion_margin_per_m: float = 0.0
    occlusion_margin_beam_gaps: float = 0.0
    hit_cap: str = "far"
    hit_cap_sigmas: float = 1.0
    monotone: bool = True
    monotone_floor: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 < self.distance_cap <= self.cell_half_width + 1e-12):
            raise ValueError(
                f"distance_cap ({self.distance_cap}) must be in (0, cell_half_width={self.cell_half_width}]: "
                "beyond it a surface in a non-neighbouring local GP could be nearer"
            )
        if not (0.5 < self.tau < 1.0):
            raise ValueError(f"tau must be in (0.5, 1) so that unobserved space (q = 0.5) is unsafe, got {self.tau}")
        if self.max_range_used is not None and not self.max_range_used > 0:
            raise ValueError(f"max_range_used must be positive or None, got {self.max_range_used}")
        if self.hit_cap not in ("near", "far"):
            raise ValueError(f"hit_cap must be 'near' or 'far', got {self.hit_cap!r}")
        if self.hinges_per_cell < 2 or self.max_surface_points < 1:
            raise ValueError("hinges_per_cell must be ≥ 2 and max_surface_points ≥ 1")
        positive = ("cell_half_width", "rbf_scale", "prior_var", "surface_resolution", "lam", "noise_var",
                    "softmin_temperature", "invalid_position_var", "occupied_weight", "near_distance")
        for name in positive:  # a NaN, zero or negative one made the bound unsound or divided by zero
            check_number(name, getattr(self, name), positive=True)
        for name in ("beta", "free_gap", "position_std_floor", "occlusion_margin", "occlusion_margin_per_m",
                     "occlusion_margin_beam_gaps", "hit_cap_sigmas"):
            check_number(name, getattr(self, name))
        floor = float(self.monotone_floor) if isinstance(self.monotone_floor, (int, float)) else math.nan
        if isinstance(self.monotone_floor, bool) or not (math.isfinite(floor) and floor <= 0.0):
            raise ValueError(f"monotone_floor must be a finite number <= 0 m (the rule covers at least the safe set), "
                             f"got {self.monotone_floor!r}")
        for name in ("bhm_iterations", "free_samples_per_beam", "near_samples_per_beam"):
            check_integer(name, getattr(self, name), 0)

    @classmethod
    def paper(cls, **overrides) -> "GPSDFConfig":
        """The paper's numbers (section IV-A, V) and those of its erl_gp_sdf code."""
        return replace(cls(), **overrides)

    @classmethod
    def sound(cls, **overrides) -> "GPSDFConfig":
        """The paper's numbers with the bound tightened where generated worlds showed it
        over-estimating (docs/soundness.md): the near hit cap and occlusion-shadow trimming
        with a margin that grows with range (:data:`SOUND_OVERRIDES`). It certifies less free
        space; it is the GP-SDF bound of ``GPCBF(env)`` and the methods ``gpcbf`` and ``gpcbf_sound``."""
        return replace(cls(), **{**SOUND_OVERRIDES, **overrides})

    @property
    def cell_size(self) -> float:
        """Side of a local domain, m."""
        return 2.0 * self.cell_half_width

    @property
    def hinge_spacing(self) -> float:
        """Distance between neighbouring BHM hinges, m."""
        return self.cell_size / self.hinges_per_cell
