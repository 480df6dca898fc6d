"""Baselines (paper section V) and the nominal controller. Each filter baseline (``Oracle``,
``GPSDF``, ``SDFCBF``, ``ISDF``) is a wrapper with the GP-CBF wrapper's ``info["safety_filter"]``
schema, swappable for ``GPCBF`` in one line; ``DStarLite`` has no filter: the planning navigator
drives in place of the nominal policy and reports ``info["navigator"]``."""
from ..policies.pd import PDController, pd_control
from .dstar_lite import DStarLite
from .gp_sdf import GPSDF
from .isdf import ISDF
from .oracle import Oracle
from .sdf_cbf import SDFCBF

__all__ = ["PDController", "pd_control", "Oracle", "GPSDF", "SDFCBF", "ISDF", "DStarLite"]
