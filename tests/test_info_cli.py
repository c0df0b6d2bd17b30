"""``floorjax info``: kinds and counts on the real data and on files the tests write."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys

import numpy as np
import pypcd4

from floorjax.cli import main
from floorjax.core.occupancy import OccupancyMap
from floorjax.io import write_map, write_tum_trajectory


def _info(capsys, path, *extra):
    rc = main(["info", str(path), "--json", *extra])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else None), err


def test_info_five_people_in_a_subprocess(shared_data):
    # the check, run as a separate process like the console script
    path = shared_data / "pcl" / "five_people.pcd"
    res = subprocess.run([sys.executable, "-m", "floorjax.cli", "info", str(path), "--json"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1  # one JSON object on stdout
    info = json.loads(lines[0])
    pc = pypcd4.PointCloud.from_path(path).pc_data  # independent count
    n_valid = int((np.isfinite(pc["x"]) & np.isfinite(pc["y"]) & np.isfinite(pc["z"])).sum())
    assert info["kind"] == "pcd-organized" and (info["width"], info["height"]) == (640, 480)
    assert info["num_valid"] == n_valid and info["num_points"] == 640 * 480


def test_info_real_files(capsys, shared_data):
    _, info, _ = _info(capsys, shared_data / "pcl" / "sac_plane_test.pcd")
    assert info["kind"] == "pcd" and info["num_valid"] == 3283 and not info["has_colour"]
    _, info, _ = _info(capsys, shared_data / "carmen" / "orebro-corrected.log.gz")
    with gzip.open(shared_data / "carmen" / "orebro-corrected.log.gz", "rt") as f:
        n_scans = sum(l.startswith("FLASER ") for l in f)
    assert info["kind"] == "carmen-log" and info["num_scans"] == n_scans and info["num_beams"] == 181
    rgb = sorted((shared_data / "pcl").glob("*_rgb.tiff"))[0]
    _, info, _ = _info(capsys, rgb)
    import cv2

    raw = cv2.imread(str(rgb).replace("_rgb", "_depth"), cv2.IMREAD_ANYDEPTH)
    assert info["kind"] == "pcl-tiff-pair" and info["num_valid"] == int(np.count_nonzero(raw))
    _, info, _ = _info(capsys, shared_data / "pcl")
    assert info["kind"] == "pcl-tiff-folder" and info["num_frames"] == 3


def test_info_written_files(capsys, tmp_path, rng):
    grid = rng.choice(np.array([-1, 0, 1], np.int8), size=(20, 30))
    write_map(tmp_path / "m.yaml", OccupancyMap(grid, 0.05, np.array([1.0, 2.0, 0.0])))
    _, info, _ = _info(capsys, tmp_path / "m.yaml")
    assert info["kind"] == "ros-map" and (info["width"], info["height"]) == (30, 20)
    assert (info["num_occupied"], info["num_free"], info["num_unknown"]) == tuple(int((grid == v).sum()) for v in (1, 0, -1))
    xyt = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    write_tum_trajectory(tmp_path / "traj.txt", np.arange(5.0) * 0.1, xyt)
    _, info, _ = _info(capsys, tmp_path / "traj.txt")
    assert info["kind"] == "tum-trajectory" and info["num_poses"] == 5 and abs(info["path_length_m"] - 4.0) < 1e-6
    import cv2

    depth = np.zeros((4, 5), np.uint16)
    depth[1:, 2:] = 5000
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    _, info, _ = _info(capsys, tmp_path / "d.png")
    assert info["kind"] == "image" and info["num_valid"] == 9 and (info["width"], info["height"]) == (5, 4)
    # a tiny TUM sequence folder
    seq = tmp_path / "seq"
    seq.mkdir()
    cv2.imwrite(str(seq / "c.png"), np.zeros((4, 5, 3), np.uint8))
    cv2.imwrite(str(seq / "d.png"), depth)
    (seq / "rgb.txt").write_text("1.0 c.png\n")
    (seq / "depth.txt").write_text("1.01 d.png\n")
    (seq / "intrinsics.json").write_text(json.dumps({"fx": 5, "fy": 5, "cx": 2, "cy": 1.5, "width": 5, "height": 4}))
    _, info, _ = _info(capsys, seq)
    assert info["kind"] == "tum-sequence" and info["num_frames"] == 1 and info["first_frame"]["num_valid"] == 9
    assert info["first_frame"]["depth_max_m"] == 1.0 and info["intrinsics_source"] == "intrinsics.json"
    # without intrinsics.json the Freiburg camera is assumed, and the JSON says so
    bare = tmp_path / "bare"
    bare.mkdir()
    cv2.imwrite(str(bare / "c.png"), np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(bare / "d.png"), np.full((480, 640), 5000, np.uint16))
    (bare / "rgb.txt").write_text("1.0 c.png\n")
    (bare / "depth.txt").write_text("1.01 d.png\n")
    _, info, _ = _info(capsys, bare)
    assert info["intrinsics_source"] == "freiburg-default" and info["intrinsics"]["fx"] == 525.0
    assert info["first_frame"]["depth_max_m"] == 1.0  # the TUM depth scale (1/5000) was assumed too


def test_info_carmen_counts_skipped_odometry(capsys, tmp_path):
    # two scans of 3 beams; between them one good and two malformed ODOM lines (skipped, and counted)
    scan = "FLASER 3 1.0 2.0 3.0 {x} 0 0 {x} 0 0 {t} host {t}\n"
    log = tmp_path / "tiny.log"
    log.write_text("ODOM 9 9 9 0 0 0 0.5 host 0.5\n" + scan.format(x=0.0, t=1.0) + "ODOM 0.1 0 0 0 0 0 1.1 host 1.1\n"
                   "ODOM nan-ish x y\nODOM 0.2\n" + scan.format(x=0.3, t=2.0))
    _, info, _ = _info(capsys, log)
    assert info["kind"] == "carmen-log" and info["num_scans"] == 2 and info["num_beams"] == 3
    assert info["odom_lines_skipped"] == 2  # the one before the first scan is not a skip: it carries no increment


def _write_tiny_synth_folder(folder, n=3, h=4, w=5):
    """A valid floorjax-synth folder written by hand (not by the writer under test): n frames of h x w."""
    import cv2

    from floorjax.core.occupancy import OccupancyMap
    from floorjax.io import write_map

    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for k in range(n):
        names = {kind: f"{kind}/{k:06d}.png" for kind in ("rgb", "depth", "floor")}
        for kind, img in (("rgb", np.full((h, w, 3), 40 * k, np.uint8)), ("depth", np.full((h, w), 1000 + k, np.uint16)),
                          ("floor", np.full((h, w), 255, np.uint8))):
            (folder / kind).mkdir(exist_ok=True)
            cv2.imwrite(str(folder / names[kind]), img)
        frames.append({**names, "timestamp": 0.1 * k, "pose_xyt": [0.1 * k, 0.0, 0.0], "odometry_xyt": [0.1 * k, 0, 0],
                       "extrinsics": {"height_m": 0.5, "pitch_deg": 20, "roll_deg": 0, "yaw_deg": 0, "x_m": 0, "y_m": 0},
                       "floor_plane": [0, -0.94, -0.34, 0.5], "camera_to_world": np.eye(4).tolist()})
    write_map(folder / "map.yaml", OccupancyMap(np.zeros((6, 7), np.int8), 0.05, np.zeros(3)))
    meta = {"kind": "floorjax-synth", "version": 1, "scene": "corridor", "depth_scale": 0.001,
            "intrinsics": {"fx": 5.0, "fy": 5.0, "cx": 2.0, "cy": 1.5, "width": w, "height": h},
            "camera_extrinsics": frames[0]["extrinsics"], "frames": frames, "files": {"map": "map.yaml"}}
    (folder / "meta.json").write_text(json.dumps(meta))


def test_info_synth_folder(capsys, tmp_path):
    _write_tiny_synth_folder(tmp_path / "seq", n=3)
    _, info, _ = _info(capsys, tmp_path / "seq")
    assert info["kind"] == "floorjax-synth" and info["meta"]["scene"] == "corridor"
    assert info["num_frames"] == 3 and (info["width"], info["height"]) == (5, 4)
    assert info["first_frame"]["num_valid"] == 20 and info["first_frame"]["depth_max_m"] == 1.0
    # a meta.json that claims a frame whose files are missing is an error naming the file, not a partial answer
    (tmp_path / "seq" / "rgb" / "000002.png").unlink()
    rc, _, err = _info(capsys, tmp_path / "seq")
    assert rc == 2 and "000002.png" in err


def test_info_errors(capsys, tmp_path, shared_data):
    raw = (shared_data / "pcl" / "five_people.pcd").read_bytes()
    (tmp_path / "cut.pcd").write_bytes(raw[: len(raw) // 3])
    rc, _, err = _info(capsys, tmp_path / "cut.pcd")
    assert rc != 0 and "cut.pcd" in err and "truncated" in err
    (tmp_path / "empty").mkdir()
    rc, _, err = _info(capsys, tmp_path / "empty")
    assert rc != 0 and "not a recognised data folder" in err
    rc, _, err = _info(capsys, tmp_path / "absent.pcd")
    assert rc != 0 and "absent.pcd" in err
    (tmp_path / "bad.yaml").write_text("image: x.pgm\n")
    rc, _, err = _info(capsys, tmp_path / "bad.yaml")
    assert rc != 0 and "bad.yaml" in err and "missing key" in err


def test_info_text_mode(capsys, shared_data):
    assert main(["info", str(shared_data / "pcl" / "office1.pcd")]) == 0
    out = capsys.readouterr().out
    assert "kind: pcd-organized" in out and "width: 640" in out
