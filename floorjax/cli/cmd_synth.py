"""``floorjax synth OUT_DIR``: render a deterministic synthetic RGB-D sequence with ground truth into a folder.

The layout (``meta.json``, ``rgb/ depth/ floor/ labels/`` pngs, TUM trajectories and index files, ``map.yaml``
+ ``map.pgm``, ``chessboard.json``) is described in :mod:`floorjax.synth.folder`; ``floorjax info OUT_DIR`` and
``floorjax.synth.read_sequence`` read it back.
"""

from __future__ import annotations

import time

NAME = "synth"
HELP = "Render a synthetic corridor/room RGB-D sequence with exact ground truth (floor masks, planes, poses, map)."


def add_arguments(parser) -> None:
    parser.add_argument("out_dir", metavar="OUT_DIR", help="output folder (created; files of the layout are replaced)")
    parser.add_argument("--scene", choices=("corridor", "room"), default="room", help="scene kind (default room)")
    parser.add_argument("--frames", type=int, default=20, help="number of frames (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="scene and noise seed (default 0)")
    parser.add_argument("--size", default="640x480", help="image size WIDTHxHEIGHT (default 640x480, Kinect intrinsics scaled)")
    parser.add_argument("--camera-height", type=float, default=0.5, help="camera height above the floor, m (default 0.5)")
    parser.add_argument("--pitch", type=float, default=20.0, help="camera pitch, degrees, positive = looking down (default 20)")
    parser.add_argument("--roll", type=float, default=0.0, help="camera roll, degrees (default 0)")
    parser.add_argument("--yaw", type=float, default=0.0, help="camera yaw offset on the robot, degrees, positive = left")
    parser.add_argument("--step", type=float, default=0.1, help="distance between frames along the path, m (default 0.1)")
    parser.add_argument("--chessboard", action="store_true", help="put a chessboard on the floor ahead of the start pose")
    parser.add_argument("--jitter", default="0,0,0",
                        help="per-frame mount vibration std HEIGHT_M,PITCH_DEG,ROLL_DEG (default 0,0,0)")
    parser.add_argument("--no-noise", action="store_true", help="noise-free depth and colour")
    parser.add_argument("--supersample", type=int, default=1, help="colour rays per pixel side (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (what was written) on stdout")


def _parse_wh(text: str) -> tuple[int, int]:
    try:
        a, b = text.lower().split("x")
        w, h = int(a), int(b)
    except ValueError:
        raise ValueError(f"--size: expected WIDTHxHEIGHT like 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"--size: expected positive sizes, got {text!r}")
    return w, h


def run(args) -> int:
    from floorjax.cli._common import emit_json, parse_floats

    w, h = _parse_wh(args.size)
    if args.frames < 1:
        raise ValueError(f"--frames: expected >= 1, got {args.frames}")
    if args.seed < 0:
        raise ValueError(f"--seed: expected >= 0, got {args.seed}")
    if not 0.05 <= args.camera_height <= 2.3:
        raise ValueError(f"--camera-height: expected 0.05..2.3 m (inside the room), got {args.camera_height}")
    if not -89.0 < args.pitch < 89.0:
        raise ValueError(f"--pitch: expected -89..89 degrees, got {args.pitch}")
    if args.supersample < 1 or args.supersample > 4:
        raise ValueError(f"--supersample: expected 1..4, got {args.supersample}")
    jh, jp, jr = parse_floats(args.jitter, 3, "--jitter")

    import jax

    from floorjax.synth import (
        CameraExtrinsics,
        ExtrinsicsJitter,
        RenderConfig,
        kinect_intrinsics,
        make_scene,
        make_sequence,
        write_sequence,
    )

    t0 = time.perf_counter()
    scene = make_scene(args.scene, args.seed, chessboard=args.chessboard)
    cfg = RenderConfig.noise_free(supersample=args.supersample) if args.no_noise else RenderConfig(supersample=args.supersample)
    seq = make_sequence(
        jax.random.key(args.seed), scene, args.frames, intrinsics=kinect_intrinsics(w, h),
        extrinsics=CameraExtrinsics(args.camera_height, args.pitch, args.roll, args.yaw),
        cfg=cfg, step_m=args.step, jitter=ExtrinsicsJitter(jh, jp, jr), scene_kind=args.scene, seed=args.seed,
    )
    summary = write_sequence(args.out_dir, seq)
    summary.update({"scene": args.scene, "seed": args.seed, "seconds": round(time.perf_counter() - t0, 3),
                    "camera_extrinsics": seq.nominal_extrinsics.to_dict()})
    if args.json:
        emit_json(summary)
    else:
        m = summary["map"]
        print(f"wrote {summary['num_frames']} frames ({w}x{h}, {args.scene}, seed {args.seed}) to {summary['out_dir']} "
              f"in {summary['seconds']} s; map {m['shape'][1]}x{m['shape'][0]} cells at {m['resolution_m']} m"
              + ("; chessboard" if summary["chessboard"] else ""))
    return 0
