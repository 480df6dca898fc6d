"""Worlds: the ``World`` dataclass, built-in worlds, a name registry, file loaders, the seeded
generator of world kinds and the feasibility check."""
from .builtin import get_world, list_worlds, register_world, simple_nav, simple_nav_hw, warehouse
from .feasibility import ClearanceGrid, FeasibilityReport, check_world, clearance_grid, shortest_path_lengths
from .generator import (
    WORLD_KINDS,
    WorldGenConfig,
    WorldGenerationError,
    WorldKind,
    generate_world,
    register_world_kind,
    world_config,
)
from .loaders import WorldFileError, load_map_server, load_world, world_from_dict, world_to_dict
from .world import JACKAL_FOOTPRINT, JACKAL_RADIUS, Box, Circle, Obstacle, Polygon, World

__all__ = [
    "World",
    "Circle",
    "Box",
    "Polygon",
    "Obstacle",
    "JACKAL_FOOTPRINT",
    "JACKAL_RADIUS",
    "simple_nav",
    "simple_nav_hw",
    "warehouse",
    "get_world",
    "list_worlds",
    "register_world",
    "load_world",
    "load_map_server",
    "world_from_dict",
    "world_to_dict",
    "WorldFileError",
    "WORLD_KINDS",
    "WorldKind",
    "WorldGenConfig",
    "WorldGenerationError",
    "generate_world",
    "register_world_kind",
    "world_config",
    "check_world",
    "clearance_grid",
    "shortest_path_lengths",
    "ClearanceGrid",
    "FeasibilityReport",
]
