"""Real-data loaders and writers (host-side numpy; never traced).

Every loader raises ``ValueError`` naming the file and the problem for a malformed file, and
``FileNotFoundError`` for a missing one.
"""

from .carmen import CarmenLog as CarmenLog, carmen_beam_angles as carmen_beam_angles, read_carmen as read_carmen
from .ros_map import parse_map_yaml as parse_map_yaml, read_map as read_map, write_map as write_map

__all__ = ["CarmenLog", "carmen_beam_angles", "parse_map_yaml", "read_carmen", "read_map", "write_map"]
