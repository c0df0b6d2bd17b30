"""Real-data loaders and writers (host-side numpy; never traced).

Every loader raises ``ValueError`` naming the file and the problem for a malformed file, and
``FileNotFoundError`` for a missing one.
"""

from floorjax.io._files import atomic_write_bytes as atomic_write_bytes
from floorjax.io._files import atomic_write_text as atomic_write_text
from floorjax.io.bags import BagImages as BagImages
from floorjax.io.bags import BagRGBDSequence as BagRGBDSequence
from floorjax.io.bags import TopicInfo as TopicInfo
from floorjax.io.bags import bag_topics as bag_topics
from floorjax.io.bags import default_topics as default_topics
from floorjax.io.bags import is_bag as is_bag
from floorjax.io.bags import load_bag_images as load_bag_images
from floorjax.io.bags import load_bag_rgbd as load_bag_rgbd
from floorjax.io.bags import read_bag_odometry as read_bag_odometry
from floorjax.io.bags import read_bag_scans as read_bag_scans
from floorjax.io.carmen import CarmenLog as CarmenLog
from floorjax.io.carmen import carmen_beam_angles as carmen_beam_angles
from floorjax.io.carmen import read_carmen as read_carmen
from floorjax.io.datasets import DATASETS as DATASETS
from floorjax.io.datasets import NamedFrame as NamedFrame
from floorjax.io.datasets import load_home_frame as load_home_frame
from floorjax.io.datasets import load_nyu_raw_frame as load_nyu_raw_frame
from floorjax.io.datasets import load_tum_pair as load_tum_pair
from floorjax.io.datasets import nyu_disparity_to_metres as nyu_disparity_to_metres
from floorjax.io.datasets import read_home_poses as read_home_poses
from floorjax.io.datasets import read_nyu_raw_depth as read_nyu_raw_depth
from floorjax.io.datasets import real_rgbd_frames as real_rgbd_frames
from floorjax.io.datasets import register_nyu_depth as register_nyu_depth
from floorjax.io.pcd import PcdData as PcdData
from floorjax.io.pcd import estimate_intrinsics as estimate_intrinsics
from floorjax.io.pcd import load_pcd as load_pcd
from floorjax.io.pcd import load_pcd_cloud as load_pcd_cloud
from floorjax.io.pcd import load_pcd_frame as load_pcd_frame
from floorjax.io.pcd import unpack_pcl_rgb as unpack_pcl_rgb
from floorjax.io.pcl_tiff import PclFramePaths as PclFramePaths
from floorjax.io.pcl_tiff import list_pcl_frames as list_pcl_frames
from floorjax.io.pcl_tiff import load_pcl_frame as load_pcl_frame
from floorjax.io.pcl_tiff import read_depth_factor_xml as read_depth_factor_xml
from floorjax.io.pcl_tiff import read_intrinsics_xml as read_intrinsics_xml
from floorjax.io.rgbd import load_rgbd as load_rgbd
from floorjax.io.ros_map import parse_map_yaml as parse_map_yaml
from floorjax.io.ros_map import read_map as read_map
from floorjax.io.ros_map import write_map as write_map
from floorjax.io.tum_rgbd import TumSequence as TumSequence
from floorjax.io.tum_rgbd import associate as associate
from floorjax.io.tum_rgbd import load_tum_sequence as load_tum_sequence
from floorjax.io.tum_rgbd import read_tum_file_list as read_tum_file_list
from floorjax.io.tum_trajectory import TumTrajectory as TumTrajectory
from floorjax.io.tum_trajectory import read_tum_trajectory as read_tum_trajectory
from floorjax.io.tum_trajectory import write_tum_trajectory as write_tum_trajectory
from floorjax.io.tum_trajectory import yaw_quaternions as yaw_quaternions

__all__ = [
    "atomic_write_bytes", "atomic_write_text", "DATASETS", "NamedFrame",
    "load_home_frame", "load_nyu_raw_frame", "load_tum_pair", "nyu_disparity_to_metres", "read_home_poses",
    "read_nyu_raw_depth", "real_rgbd_frames", "register_nyu_depth",
    "CarmenLog", "PcdData", "PclFramePaths", "TumSequence", "TumTrajectory",
    "associate", "carmen_beam_angles", "estimate_intrinsics", "list_pcl_frames", "load_pcd", "load_pcd_cloud",
    "load_pcd_frame", "load_pcl_frame", "load_rgbd", "load_tum_sequence", "parse_map_yaml", "read_carmen",
    "read_depth_factor_xml", "read_intrinsics_xml", "read_map", "read_tum_file_list", "read_tum_trajectory",
    "unpack_pcl_rgb", "write_map", "write_tum_trajectory", "yaw_quaternions",
]
