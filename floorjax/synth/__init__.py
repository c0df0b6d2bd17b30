"""Deterministic synthetic RGB-D scenes: scene pytrees, a JAX ray caster, sequences with odometry, folder I/O.

World frame: x, y on the floor, z up (floor z = 0). Robot frame: x forward, y left, z up. Camera frame: x right,
y down, z forward. See :mod:`floorjax.synth.rig` for the camera mount and the closed-form floor plane.

Typical use::

    scene = synth.make_scene("corridor", seed=3, chessboard=True)          # host side, numpy RNG
    intr = synth.kinect_intrinsics(160, 120)
    frame = jax.jit(synth.render_frame)(key, scene, pose, synth.CameraExtrinsics(0.5, 20.0), intr,
                                        synth.RenderConfig())               # one frame + ground truth
    seq = synth.make_sequence(key, scene, 30, intrinsics=intr)              # lax.map over path poses
    synth.write_sequence("out", seq); back = synth.read_sequence("out")     # folder layout (folder.py)

Modules: ``rig`` (frames, mount, floor plane), ``scene`` (pytrees, generators, occupancy map), ``render`` (ray
caster, sensor model, ground truth), ``sequence`` (path poses, odometry, sequences), ``folder`` (files).
"""

from .rig import (
    CameraExtrinsics as CameraExtrinsics,
    camera_extrinsics_to_floor_plane as camera_extrinsics_to_floor_plane,
    camera_to_robot as camera_to_robot,
    camera_to_world as camera_to_world,
    floor_plane_to_camera_extrinsics as floor_plane_to_camera_extrinsics,
    invert_transform as invert_transform,
    robot_to_world as robot_to_world,
    transform_points as transform_points,
)
from .scene import (
    Boxes as Boxes,
    Chessboard as Chessboard,
    Cylinders as Cylinders,
    Doors as Doors,
    FloorTexture as FloorTexture,
    Lights as Lights,
    Scene as Scene,
    build_scene as build_scene,
    chessboard_for_pose as chessboard_for_pose,
    make_chessboard as make_chessboard,
    make_scene as make_scene,
    no_chessboard as no_chessboard,
    occupancy_map as occupancy_map,
)
from .render import (
    LABEL_CEILING as LABEL_CEILING,
    LABEL_FLOOR as LABEL_FLOOR,
    LABEL_NONE as LABEL_NONE,
    LABEL_OBSTACLE as LABEL_OBSTACLE,
    LABEL_WALL as LABEL_WALL,
    BoardTruth as BoardTruth,
    RenderConfig as RenderConfig,
    SynthFrame as SynthFrame,
    board_truth as board_truth,
    chessboard_corners_world as chessboard_corners_world,
    depth_sigma as depth_sigma,
    kinect_intrinsics as kinect_intrinsics,
    render_frame as render_frame,
)
from .sequence import (
    ExtrinsicsJitter as ExtrinsicsJitter,
    Odometry as Odometry,
    OdometryNoise as OdometryNoise,
    SynthSequence as SynthSequence,
    jitter_extrinsics as jitter_extrinsics,
    make_sequence as make_sequence,
    noisy_odometry as noisy_odometry,
    path_poses as path_poses,
    render_frames as render_frames,
)
from .folder import (
    DEPTH_SCALE as DEPTH_SCALE,
    FORMAT_KIND as FORMAT_KIND,
    FORMAT_VERSION as FORMAT_VERSION,
    SequenceFolder as SequenceFolder,
    read_sequence as read_sequence,
    rotation_to_quaternion as rotation_to_quaternion,
    write_sequence as write_sequence,
)
