"""Real-data loaders (floorjax.io): ROS maps, CARMEN logs, TUM trajectories/sequences, PCL tiff pairs, PCD."""

from __future__ import annotations

import gzip

import cv2
import numpy as np
import pytest

from floorjax.core.occupancy import OccupancyMap
from floorjax.io import read_map, write_map

# ---------------------------------------------------------------- ROS map_server maps


def _random_map(rng, h=37, w=53):
    grid = rng.choice(np.array([-1, 0, 1], np.int8), size=(h, w), p=[0.3, 0.5, 0.2])
    return OccupancyMap(grid, 0.05, np.array([-3.25, 1.5, 0.0]))


def test_map_round_trip(tmp_path, rng):
    m = _random_map(rng)
    img = write_map(tmp_path / "room.yaml", m)
    assert img == tmp_path / "room.pgm"
    back = read_map(tmp_path / "room.yaml")
    np.testing.assert_array_equal(np.asarray(back.grid), np.asarray(m.grid))
    assert float(back.resolution) == float(m.resolution)
    np.testing.assert_array_equal(np.asarray(back.origin), np.asarray(m.origin))
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_map_image_rows_are_flipped_and_thresholds_follow_map_server(tmp_path):
    # a hand-written map_server map: image row 0 is the top (largest y)
    img = np.array([[0, 254, 205], [100, 200, 255]], np.uint8)  # top row, bottom row
    cv2.imwrite(str(tmp_path / "m.png"), img)
    (tmp_path / "m.yaml").write_text(
        "image: m.png  # comment\nresolution: 0.1\norigin: [1.0, -2.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = read_map(tmp_path / "m.yaml")
    # map_server: p = (255 - v) / 255; p > 0.65 occupied, p < 0.196 free, else unknown
    p = (255.0 - img[::-1].astype(float)) / 255.0
    expect = np.where(p > 0.65, 1, np.where(p < 0.196, 0, -1))
    np.testing.assert_array_equal(np.asarray(m.grid), expect)
    np.testing.assert_allclose(np.asarray(m.origin), [1.0, -2.0, 0.0])
    # negate swaps black and white
    (tmp_path / "n.yaml").write_text((tmp_path / "m.yaml").read_text().replace("negate: 0", "negate: 1"))
    n = read_map(tmp_path / "n.yaml")
    pn = img[::-1].astype(float) / 255.0
    np.testing.assert_array_equal(np.asarray(n.grid), np.where(pn > 0.65, 1, np.where(pn < 0.196, 0, -1)))


def test_map_bad_files(tmp_path, rng):
    write_map(tmp_path / "ok.yaml", _random_map(rng))
    text = (tmp_path / "ok.yaml").read_text()
    (tmp_path / "nores.yaml").write_text("\n".join(l for l in text.splitlines() if not l.startswith("resolution")))
    with pytest.raises(ValueError, match=r"nores\.yaml.*missing key.*resolution"):
        read_map(tmp_path / "nores.yaml")
    (tmp_path / "rot.yaml").write_text(text.replace("0.0]", "0.3]"))
    with pytest.raises(ValueError, match=r"rot\.yaml.*yaw must be 0"):
        read_map(tmp_path / "rot.yaml")
    (tmp_path / "noimg.yaml").write_text(text.replace("image: ok.pgm", "image: nothere.pgm"))
    with pytest.raises(ValueError, match=r"noimg\.yaml.*nothere\.pgm"):
        read_map(tmp_path / "noimg.yaml")
    (tmp_path / "junk.pgm").write_bytes(b"P5\n10 10\n255\n\x00")  # truncated pixel data
    (tmp_path / "junk.yaml").write_text(text.replace("image: ok.pgm", "image: junk.pgm"))
    with pytest.raises(ValueError, match=r"junk\.pgm"):
        read_map(tmp_path / "junk.yaml")
    rotated = OccupancyMap(np.zeros((2, 2), np.int8), 0.1, np.array([0.0, 0.0, 0.5]))
    with pytest.raises(ValueError, match="yaw"):
        write_map(tmp_path / "r.yaml", rotated)
    with pytest.raises(FileNotFoundError):
        read_map(tmp_path / "absent.yaml")


# ---------------------------------------------------------------- CARMEN logs

from floorjax.io import CarmenLog, read_carmen  # noqa: E402

# per the data README: beams per scan and the no-return value (metres, rounded there to 0.1)
CARMEN_FACTS = {
    "intel": (180, 81.8), "aces": (180, 50.0), "csail": (361, 81.9), "fhw": (180, 51.1), "orebro": (181, 32.8),
}


@pytest.fixture(scope="module")
def carmen_logs(shared_data):
    return {n: read_carmen(shared_data / "carmen" / f"{n}-corrected.log.gz") for n in CARMEN_FACTS}


def _flaser_lines(path):
    with gzip.open(path, "rt") as f:
        return [l.split() for l in f if l.startswith("FLASER ")]


@pytest.mark.parametrize("name", sorted(CARMEN_FACTS))
def test_carmen_real_logs(name, carmen_logs, shared_data):
    log = carmen_logs[name]
    beams, no_return = CARMEN_FACTS[name]
    assert isinstance(log, CarmenLog)
    lines = _flaser_lines(shared_data / "carmen" / f"{name}-corrected.log.gz")  # independent plain-Python parse
    assert log.ranges.shape == (len(lines), beams) and log.ranges.dtype == np.float32
    assert log.poses.shape == log.odom.shape == (len(lines), 3) and log.timestamps.shape == (len(lines),)
    for t in (0, len(lines) // 2, len(lines) - 1):
        tok = lines[t]
        np.testing.assert_array_equal(log.ranges[t], np.array(tok[2 : 2 + beams], np.float32))
        np.testing.assert_array_equal(log.poses[t], np.array(tok[2 + beams : 5 + beams], float))
        np.testing.assert_array_equal(log.odom[t], np.array(tok[5 + beams : 8 + beams], float))
        assert log.timestamps[t] == float(tok[8 + beams])
    assert abs(log.max_range - no_return) < 0.06
    assert 0.9 < log.hits.mean() < 1.0  # most beams hit something, some see nothing
    step = np.deg2rad(0.5 if beams > 300 else 1.0)
    np.testing.assert_allclose(log.angles, -np.pi / 2 + step * np.arange(beams), atol=1e-6)


def _median_scan_mismatch(log, angles, stride=4):
    from scipy.spatial import cKDTree

    log = log._replace(angles=np.asarray(angles, np.float32))
    ends, ok = log.endpoints(), log.hits & (log.ranges < 20)
    meds = []
    for t in range(0, log.num_scans - 1, stride):
        a, b = ends[t][ok[t]], ends[t + 1][ok[t + 1]]
        if len(a) > 10 and len(b) > 10:
            meds.append(np.median(cKDTree(a).query(b)[0]))
    return float(np.median(meds))


@pytest.mark.parametrize("name", ["intel", "csail"])
def test_carmen_beam_angles_make_consecutive_scans_agree(name, carmen_logs):
    # With the right beam convention and corrected poses, consecutive scans' end points land on the same walls
    # (a few cm); the mirrored convention smears them by tens of cm.
    log = carmen_logs[name]
    good = _median_scan_mismatch(log, log.angles)
    assert good < 0.06
    assert _median_scan_mismatch(log, -log.angles) > 5 * good


def test_carmen_bad_files(tmp_path, shared_data):
    raw = (shared_data / "carmen" / "orebro-corrected.log.gz").read_bytes()
    (tmp_path / "cut.log.gz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=r"cut\.log\.gz.*truncated gzip"):
        read_carmen(tmp_path / "cut.log.gz")
    good = "FLASER 3 1.0 2.0 3.0 0.5 0.25 0.1 0.5 0.25 0.1 12.5 host 12.5\n"
    (tmp_path / "ok.log").write_text("# comment\nODOM 0 0 0 0 0 0 1 h 1\n" + good + good)
    log = read_carmen(tmp_path / "ok.log")  # plain text works too
    assert log.ranges.shape == (2, 3) and log.max_range == 3.0
    (tmp_path / "short.log").write_text(good + "FLASER 3 1.0 2.0 3.0 0.5 0.25\n")
    with pytest.raises(ValueError, match=r"short\.log:2: FLASER: expected 3 ranges"):
        read_carmen(tmp_path / "short.log")
    (tmp_path / "nan.log").write_text(good + good + good.replace("2.0", "abc"))
    with pytest.raises(ValueError, match=r"nan\.log:3: .*non-numeric value 'abc'"):
        read_carmen(tmp_path / "nan.log")
    (tmp_path / "mixed.log").write_text(good + good.replace("FLASER 3 1.0", "FLASER 2"))
    with pytest.raises(ValueError, match=r"mixed\.log:2: .*beam count 2"):
        read_carmen(tmp_path / "mixed.log")
    (tmp_path / "none.log").write_text("ODOM 0 0 0 0 0 0 1 h 1\n")
    with pytest.raises(ValueError, match=r"none\.log: no FLASER"):
        read_carmen(tmp_path / "none.log")


# ---------------------------------------------------------------- TUM trajectories

from floorjax.io import read_tum_trajectory, write_tum_trajectory  # noqa: E402


def test_tum_trajectory_round_trip_and_quaternions(tmp_path, rng):
    from scipy.spatial.transform import Rotation

    n = 25
    ts = 1.3e9 + np.cumsum(rng.uniform(0.01, 0.5, n))
    xyt = np.column_stack([rng.normal(size=n) * 5, rng.normal(size=n) * 5, rng.uniform(-np.pi, np.pi, n)])
    write_tum_trajectory(tmp_path / "traj.txt", ts, xyt)
    lines = [l.split() for l in (tmp_path / "traj.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == n and all(len(l) == 8 for l in lines)
    back = read_tum_trajectory(tmp_path / "traj.txt")
    np.testing.assert_allclose(back.timestamps, ts, atol=1e-6, rtol=0)
    np.testing.assert_allclose(back.positions[:, 2], 0.0)
    np.testing.assert_allclose(back.quaternions, Rotation.from_euler("z", xyt[:, 2:]).as_quat(), atol=1e-8)  # |theta| < pi: w > 0
    d = back.xyt() - xyt
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(d, 0.0, atol=1e-7)


def test_tum_trajectory_yaw_of_3d_rotations(tmp_path, rng):
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(10, random_state=1)
    q = rot.as_quat()
    rows = np.column_stack([np.arange(10.0), rng.normal(size=(10, 3)), q])
    (tmp_path / "gt.txt").write_text("# ground truth\n" + "\n".join(" ".join(f"{v:.12g}" for v in r) for r in rows) + "\n")
    traj = read_tum_trajectory(tmp_path / "gt.txt")
    np.testing.assert_allclose(traj.yaw(), rot.as_euler("ZYX")[:, 0], atol=1e-9)


def test_tum_trajectory_bad_files(tmp_path):
    (tmp_path / "short.txt").write_text("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n")
    with pytest.raises(ValueError, match=r"short\.txt:2: expected 8 values"):
        read_tum_trajectory(tmp_path / "short.txt")
    (tmp_path / "q.txt").write_text("0 1 2 3 0 0 0 2\n")
    with pytest.raises(ValueError, match=r"q\.txt:1: quaternion norm"):
        read_tum_trajectory(tmp_path / "q.txt")
    with pytest.raises(ValueError, match="poses_xyt"):
        write_tum_trajectory(tmp_path / "x.txt", np.arange(3.0), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="increasing"):
        write_tum_trajectory(tmp_path / "x.txt", np.array([0.0, 0.0]), np.zeros((2, 3)))


# ---------------------------------------------------------------- PCL tiff pairs

from floorjax.core.camera import Intrinsics  # noqa: E402
from floorjax.io import (  # noqa: E402
    list_pcl_frames,
    load_pcl_frame,
    read_depth_factor_xml,
    read_intrinsics_xml,
)


def test_pcl_intrinsics_xml(shared_data):
    xml = shared_data / "pcl" / "grabber_intrinsics.xml"
    intr = read_intrinsics_xml(xml)
    assert (float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)) == (525.0, 525.0, 320.0, 240.0)
    assert (intr.width, intr.height) == (640, 480)
    assert read_depth_factor_xml(xml) == 0.001


def test_pcl_tiff_frames(shared_data):
    pairs = list_pcl_frames(shared_data / "pcl")
    assert len(pairs) == 3 and [p.stem for p in pairs] == sorted(p.stem for p in pairs)
    for p in pairs:
        frame = load_pcl_frame(p.rgb, p.depth)  # intrinsics from the XML beside the files
        bgr = cv2.imread(str(p.rgb), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(p.depth), cv2.IMREAD_ANYDEPTH)
        np.testing.assert_array_equal(np.asarray(frame.rgb), bgr[..., ::-1])
        depth = np.asarray(frame.depth)
        np.testing.assert_array_equal(np.isnan(depth), raw == 0)
        np.testing.assert_allclose(depth[raw > 0], raw[raw > 0] * 0.001, rtol=1e-6)
        assert int(frame.num_valid()) == int(np.count_nonzero(raw))
        assert float(frame.intrinsics.fx) == 525.0
    # the carpet floor is at about 0.7-1.8 m (README: max depth about 1.7 m)
    assert 0.3 < np.nanmin(depth) and np.nanmax(depth) < 2.0


def test_pcl_tiff_bad_files(tmp_path, shared_data):
    p = list_pcl_frames(shared_data / "pcl")[0]
    small = cv2.imread(str(p.depth), cv2.IMREAD_ANYDEPTH)[:240, :320]
    cv2.imwrite(str(tmp_path / "small_depth.tiff"), small)
    with pytest.raises(ValueError, match=r"small_depth\.tiff: depth size 320x240 differs"):
        load_pcl_frame(p.rgb, tmp_path / "small_depth.tiff")
    cv2.imwrite(str(tmp_path / "eight_depth.tiff"), (small // 8).astype(np.uint8))
    with pytest.raises(ValueError, match=r"eight_depth\.tiff: depth image: expected uint16"):
        load_pcl_frame(p.rgb, tmp_path / "eight_depth.tiff")
    (tmp_path / "cut_rgb.tiff").write_bytes(p.rgb.read_bytes()[:1000])
    with pytest.raises(ValueError, match=r"cut_rgb\.tiff"):
        load_pcl_frame(tmp_path / "cut_rgb.tiff", p.depth)
    with pytest.raises(ValueError, match="intrinsics"):
        load_pcl_frame(p.rgb, p.depth, Intrinsics(525.0, 525.0, 160.0, 120.0, 320, 240))
    (tmp_path / "bad.xml").write_text("<rgb><focal_length_x>525</focal_length_x></rgb>")
    with pytest.raises(ValueError, match=r"bad\.xml: <rgb>: missing field\(s\) focal_length_y"):
        read_intrinsics_xml(tmp_path / "bad.xml")


# ---------------------------------------------------------------- PCD clouds

import pypcd4  # noqa: E402

from floorjax.io import (  # noqa: E402
    estimate_intrinsics,
    load_pcd,
    load_pcd_cloud,
    load_pcd_frame,
    unpack_pcl_rgb,
)

ORGANIZED = ["five_people", "office1", "table_scene_mug_stereo_textured"]


@pytest.fixture(scope="module")
def pcds(shared_data):
    return {n: load_pcd(shared_data / "pcl" / f"{n}.pcd") for n in ORGANIZED + ["sac_plane_test"]}


@pytest.fixture(scope="module")
def pypcd_arrays(shared_data):
    return {n: pypcd4.PointCloud.from_path(shared_data / "pcl" / f"{n}.pcd").pc_data for n in ORGANIZED}


@pytest.mark.parametrize("name", ORGANIZED)
def test_pcd_organized_real(name, pcds, pypcd_arrays):
    d, ref = pcds[name], pypcd_arrays[name]
    assert d.organized and d.xyz.shape == (480, 640, 3) and d.xyz.dtype == np.float32
    finite = np.isfinite(ref["x"]) & np.isfinite(ref["y"]) & np.isfinite(ref["z"])
    assert int(d.valid.sum()) == int(finite.sum()) > 100_000
    np.testing.assert_array_equal(d.xyz.reshape(-1, 3)[finite], np.column_stack([ref["x"], ref["y"], ref["z"]])[finite])
    colour = "rgba" if "rgba" in ref.dtype.names else "rgb"
    np.testing.assert_array_equal(d.rgb.reshape(-1, 3), pypcd4.PointCloud.decode_rgb(ref[colour]))


def test_pcd_rgb_unpacking_synthetic():
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [12, 200, 77]], np.uint8)
    bits = (0xFF << 24) | (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
    np.testing.assert_array_equal(unpack_pcl_rgb(bits.astype(np.uint32)), rgb)  # rgba (U)
    np.testing.assert_array_equal(unpack_pcl_rgb((bits & 0xFFFFFF).astype(np.uint32).view(np.float32)), rgb)  # rgb (F)


@pytest.mark.parametrize("name,expect", [("five_people", (525.0, 525.0, 319.5, 239.5)), ("office1", (525.0, 525.0, 320.0, 240.0))])
def test_pcd_intrinsics_estimate(name, expect, pcds):
    intr, rms = estimate_intrinsics(pcds[name].xyz)
    got = (float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy))
    np.testing.assert_allclose(got, expect, atol=0.05)
    assert rms < 0.01


def test_pcd_frame_back_projects_to_the_cloud(shared_data, pcds):
    frame = load_pcd_frame(shared_data / "pcl" / "five_people.pcd")
    d = pcds["five_people"]
    assert frame.shape == (480, 640) and int(frame.num_valid()) == int(d.valid.sum())
    np.testing.assert_array_equal(np.asarray(frame.rgb), d.rgb)
    cloud = frame.to_cloud()
    v = np.asarray(cloud.valid)
    np.testing.assert_allclose(np.asarray(cloud.xyz)[v], d.xyz.reshape(-1, 3)[v], atol=2e-4)


def test_pcd_clouds(shared_data, pcds):
    cloud = load_pcd_cloud(shared_data / "pcl" / "sac_plane_test.pcd")
    assert cloud.capacity == 3283 and int(cloud.num_valid()) == 3283 and cloud.rgb is None
    assert pcds["sac_plane_test"].rgb is None and not pcds["sac_plane_test"].organized
    with pytest.raises(ValueError, match=r"sac_plane_test\.pcd: unorganized"):
        load_pcd_frame(shared_data / "pcl" / "sac_plane_test.pcd")
    n = int(pcds["office1"].valid.sum())
    packed = load_pcd_cloud(shared_data / "pcl" / "office1.pcd", capacity=n + 10)
    assert packed.capacity == n + 10 and int(packed.num_valid()) == n and bool(np.asarray(packed.valid)[:n].all())
    np.testing.assert_allclose(np.asarray(packed.rgb)[:n] * 255, pcds["office1"].rgb[pcds["office1"].valid], atol=1e-3)
    with pytest.raises(ValueError, match="capacity"):
        load_pcd_cloud(shared_data / "pcl" / "office1.pcd", capacity=n - 1)


def test_pcd_written_by_pypcd4_binary_compressed(tmp_path, rng):
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    pts[3] = np.nan
    rgb = rng.integers(0, 256, size=(50, 3)).astype(np.uint8)
    packed = pypcd4.PointCloud.encode_rgb(rgb)
    pc = pypcd4.PointCloud.from_xyzrgb_points(np.column_stack([pts, packed.astype(np.float64)]))
    pc.save(tmp_path / "c.pcd", encoding=pypcd4.Encoding.BINARY_COMPRESSED)
    d = load_pcd(tmp_path / "c.pcd")
    assert d.xyz.shape == (1, 50, 3) and not d.organized
    np.testing.assert_array_equal(d.xyz[0], pts)
    np.testing.assert_array_equal(d.rgb[0], rgb)


def test_pcd_bad_files(tmp_path, shared_data):
    raw = (shared_data / "pcl" / "office1.pcd").read_bytes()
    (tmp_path / "cut.pcd").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=r"cut\.pcd: not a readable PCD file: truncated"):
        load_pcd(tmp_path / "cut.pcd")
    (tmp_path / "nox.pcd").write_text(
        "VERSION 0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n"
    )
    with pytest.raises(ValueError, match=r"nox\.pcd: missing field\(s\) x, y, z"):
        load_pcd(tmp_path / "nox.pcd")


# ---------------------------------------------------------------- TUM RGB-D sequences

import json  # noqa: E402

from floorjax.io import associate, load_tum_sequence  # noqa: E402


def _brute_associate(ta, tb, max_dt):
    """The benchmark's associate.py rule over all pairs."""
    cand = sorted((abs(a - b), i, j) for i, a in enumerate(ta) for j, b in enumerate(tb) if abs(a - b) < max_dt)
    ua, ub, out = set(), set(), []
    for _, i, j in cand:
        if i not in ua and j not in ub:
            ua.add(i), ub.add(j), out.append((i, j))
    return sorted(out)


def test_tum_association_matches_associate_py(rng):
    for _ in range(5):
        ta = np.sort(rng.uniform(0, 3, 80))
        keep = ta[rng.random(80) < 0.7]
        tb = np.sort(np.concatenate([keep + rng.uniform(-0.025, 0.025, keep.size), rng.uniform(0, 3, 20)]))
        assert associate(ta, tb, 0.02).tolist() == [list(p) for p in _brute_associate(ta, tb, 0.02)]


def _write_tum_folder(folder, rng, *, h=6, w=8, with_intrinsics=True):
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    t_rgb = np.array([10.0, 10.033, 10.066, 10.1])
    t_dep = np.array([10.004, 10.030, 10.071, 10.3])  # the last colour frame has no depth within 0.02 s
    truth = []
    for t in t_rgb:
        rgb = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        cv2.imwrite(str(folder / "rgb" / f"{t:.6f}.png"), rgb[..., ::-1])
        truth.append(rgb)
    raws = []
    for t in t_dep:
        raw = rng.integers(0, 20000, (h, w)).astype(np.uint16)
        raw[0, 0] = 0
        cv2.imwrite(str(folder / "depth" / f"{t:.6f}.png"), raw)
        raws.append(raw)
    (folder / "rgb.txt").write_text("# color images\n# file: 'x'\n# timestamp filename\n" + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in t_rgb))
    (folder / "depth.txt").write_text("# depth maps\n" + "".join(f"{t:.6f} depth/{t:.6f}.png\n" for t in t_dep))
    t_gt = np.arange(9.995, 10.2, 0.01)
    gt = np.column_stack([t_gt, t_gt, 2 * t_gt, np.ones_like(t_gt), np.zeros((len(t_gt), 3)), np.ones_like(t_gt)])
    (folder / "groundtruth.txt").write_text("# ground truth trajectory\n" + "".join(" ".join(f"{v:.4f}" for v in r) + "\n" for r in gt))
    if with_intrinsics:
        (folder / "intrinsics.json").write_text(json.dumps({"fx": 10.0, "fy": 11.0, "cx": 3.5, "cy": 2.5, "width": w, "height": h}))
    return truth, raws


def test_tum_sequence(tmp_path, rng):
    truth, raws = _write_tum_folder(tmp_path / "seq", rng)
    seq = load_tum_sequence(tmp_path / "seq")
    assert len(seq) == 3
    np.testing.assert_allclose(seq.timestamps, [10.0, 10.033, 10.066])
    np.testing.assert_allclose(seq.depth_timestamps, [10.004, 10.030, 10.071])
    assert seq.has_pose.all()
    np.testing.assert_allclose(seq.positions[:, 0], [9.995, 10.035, 10.065], atol=1e-9)  # nearest 100 Hz pose
    assert float(seq.intrinsics.fy) == 11.0 and seq.intrinsics.width == 8
    f = seq.frame(1)
    np.testing.assert_array_equal(np.asarray(f.rgb), truth[1])
    d = np.asarray(f.depth)
    assert np.isnan(d[0, 0]) and int(f.num_valid()) == int(np.count_nonzero(raws[1]))
    np.testing.assert_allclose(d[raws[1] > 0], raws[1][raws[1] > 0] / 5000.0, rtol=1e-6)


def test_tum_sequence_defaults_and_errors(tmp_path, rng):
    _write_tum_folder(tmp_path / "seq", rng, with_intrinsics=False)
    seq = load_tum_sequence(tmp_path / "seq")
    assert (float(seq.intrinsics.fx), float(seq.intrinsics.cx), float(seq.intrinsics.cy)) == (525.0, 319.5, 239.5)
    assert seq.depth_scale == 1 / 5000
    with pytest.raises(ValueError, match=r"differs from the intrinsics' 640x480"):
        seq.frame(0)  # 8x6 images with the default 640x480 camera
    (tmp_path / "seq" / "depth.txt").write_text("10.0\n")
    with pytest.raises(ValueError, match=r"depth\.txt:1: expected 'timestamp filename'"):
        load_tum_sequence(tmp_path / "seq")
    (tmp_path / "seq" / "depth.txt").unlink()
    with pytest.raises(ValueError, match=r"depth\.txt is missing"):
        load_tum_sequence(tmp_path / "seq")
    with pytest.raises(FileNotFoundError):
        load_tum_sequence(tmp_path / "nothere")
