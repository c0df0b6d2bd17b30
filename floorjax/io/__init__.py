"""Real-data loaders and writers (host-side numpy; never traced).

Every loader raises ``ValueError`` naming the file and the problem for a malformed file, and
``FileNotFoundError`` for a missing one.
"""

from .ros_map import read_map as read_map, write_map as write_map

__all__ = ["read_map", "write_map"]
