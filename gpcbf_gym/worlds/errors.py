"""``WorldFileError``, the one error every world-file reader raises (YAML/JSON, map_server, Gazebo SDF)."""
from __future__ import annotations

__all__ = ["WorldFileError"]


class WorldFileError(ValueError):
    """A world file is malformed; the message names the file and the field."""
