"""Deterministic synthetic RGB-D scenes: scene pytrees, a JAX ray caster, sequences with odometry, folder I/O.

World frame: x, y on the floor, z up (floor z = 0). Robot frame: x forward, y left, z up. Camera frame: x right,
y down, z forward. See :mod:`floorjax.core.mount` for the camera mount and the closed-form floor plane.

Typical use::

    scene = synth.make_scene("corridor", seed=3, chessboard=True)          # host side, numpy RNG
    intr = synth.kinect_intrinsics(160, 120)
    frame = jax.jit(synth.render_frame)(key, scene, pose, synth.CameraExtrinsics(0.5, 20.0), intr,
                                        synth.RenderConfig())               # one frame + ground truth
    seq = synth.make_sequence(key, scene, 30, intrinsics=intr)              # lax.map over path poses
    synth.write_sequence("out", seq); back = synth.read_sequence("out")     # folder layout (folder.py)

Modules: the mount and frames are :mod:`floorjax.core.mount` (re-exported here), ``scene`` (pytrees, generators, occupancy map), ``render`` (ray
caster, sensor model, ground truth), ``sequence`` (path poses, odometry, sequences), ``folder`` (files).
"""

from floorjax.core.mount import CameraExtrinsics as CameraExtrinsics
from floorjax.core.mount import (
    camera_extrinsics_to_floor_plane as camera_extrinsics_to_floor_plane,
)
from floorjax.core.mount import camera_to_robot as camera_to_robot
from floorjax.core.mount import camera_to_world as camera_to_world
from floorjax.core.mount import (
    floor_plane_to_camera_extrinsics as floor_plane_to_camera_extrinsics,
)
from floorjax.core.mount import invert_transform as invert_transform
from floorjax.core.mount import robot_to_world as robot_to_world
from floorjax.core.mount import transform_points as transform_points
from floorjax.io.synth_folder import (  # the folder reader is a loader; re-exported for synth users
    DEPTH_SCALE as DEPTH_SCALE,
)
from floorjax.io.synth_folder import FORMAT_KIND as FORMAT_KIND
from floorjax.io.synth_folder import FORMAT_VERSION as FORMAT_VERSION
from floorjax.io.synth_folder import SequenceFolder as SequenceFolder
from floorjax.io.synth_folder import read_sequence as read_sequence
from floorjax.synth.folder import rotation_to_quaternion as rotation_to_quaternion
from floorjax.synth.folder import write_sequence as write_sequence
from floorjax.synth.render import LABEL_CEILING as LABEL_CEILING
from floorjax.synth.render import LABEL_FLOOR as LABEL_FLOOR
from floorjax.synth.render import LABEL_NONE as LABEL_NONE
from floorjax.synth.render import LABEL_OBSTACLE as LABEL_OBSTACLE
from floorjax.synth.render import LABEL_WALL as LABEL_WALL
from floorjax.synth.render import BoardTruth as BoardTruth
from floorjax.synth.render import RenderConfig as RenderConfig
from floorjax.synth.render import SynthFrame as SynthFrame
from floorjax.synth.render import board_truth as board_truth
from floorjax.synth.render import chessboard_corners_world as chessboard_corners_world
from floorjax.synth.render import depth_sigma as depth_sigma
from floorjax.synth.render import kinect_intrinsics as kinect_intrinsics
from floorjax.synth.render import render_frame as render_frame
from floorjax.synth.scene import Boxes as Boxes
from floorjax.synth.scene import Chessboard as Chessboard
from floorjax.synth.scene import Cylinders as Cylinders
from floorjax.synth.scene import Doors as Doors
from floorjax.synth.scene import FloorTexture as FloorTexture
from floorjax.synth.scene import Lights as Lights
from floorjax.synth.scene import Scene as Scene
from floorjax.synth.scene import build_scene as build_scene
from floorjax.synth.scene import chessboard_for_pose as chessboard_for_pose
from floorjax.synth.scene import make_chessboard as make_chessboard
from floorjax.synth.scene import make_scene as make_scene
from floorjax.synth.scene import no_chessboard as no_chessboard
from floorjax.synth.scene import occupancy_map as occupancy_map
from floorjax.synth.sequence import ODOMETRY_ALPHAS as ODOMETRY_ALPHAS
from floorjax.synth.sequence import ExtrinsicsJitter as ExtrinsicsJitter
from floorjax.synth.sequence import SynthSequence as SynthSequence
from floorjax.synth.sequence import jitter_extrinsics as jitter_extrinsics
from floorjax.synth.sequence import make_sequence as make_sequence
from floorjax.synth.sequence import path_poses as path_poses
from floorjax.synth.sequence import render_frames as render_frames
