"""Real-data loaders and writers (host-side numpy; never traced).

Every loader raises ``ValueError`` naming the file and the problem for a malformed file, and
``FileNotFoundError`` for a missing one.
"""

from .carmen import CarmenLog as CarmenLog, carmen_beam_angles as carmen_beam_angles, read_carmen as read_carmen
from .pcd import (
    PcdData as PcdData,
    estimate_intrinsics as estimate_intrinsics,
    load_pcd as load_pcd,
    load_pcd_cloud as load_pcd_cloud,
    load_pcd_frame as load_pcd_frame,
    unpack_pcl_rgb as unpack_pcl_rgb,
)
from .pcl_tiff import (
    PclFramePaths as PclFramePaths,
    list_pcl_frames as list_pcl_frames,
    load_pcl_frame as load_pcl_frame,
    read_depth_factor_xml as read_depth_factor_xml,
    read_intrinsics_xml as read_intrinsics_xml,
)
from .ros_map import parse_map_yaml as parse_map_yaml, read_map as read_map, write_map as write_map
from .tum_rgbd import (
    TumSequence as TumSequence,
    associate as associate,
    load_tum_sequence as load_tum_sequence,
    read_tum_file_list as read_tum_file_list,
)
from .tum_trajectory import (
    TumTrajectory as TumTrajectory,
    read_tum_trajectory as read_tum_trajectory,
    write_tum_trajectory as write_tum_trajectory,
    yaw_quaternions as yaw_quaternions,
)

__all__ = [
    "CarmenLog", "PcdData", "PclFramePaths", "TumSequence", "TumTrajectory",
    "associate", "carmen_beam_angles", "estimate_intrinsics", "list_pcl_frames", "load_pcd", "load_pcd_cloud",
    "load_pcd_frame", "load_pcl_frame", "load_tum_sequence", "parse_map_yaml", "read_carmen",
    "read_depth_factor_xml", "read_intrinsics_xml", "read_map", "read_tum_file_list", "read_tum_trajectory",
    "unpack_pcl_rgb", "write_map", "write_tum_trajectory", "yaw_quaternions",
]
