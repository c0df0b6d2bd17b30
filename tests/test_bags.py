"""ROS 1 / ROS 2 bags (:mod:`floorjax.io.bags`): bags written here with ``rosbags``' own writers (ROS 1, ROS 2
sqlite3 and MCAP) from the shared PCL frames (downscaled 4x) and a short CARMEN log, read back and compared with
the original files, loader by loader and command by command (same JSON)."""

from __future__ import annotations

import gzip
import json
import warnings

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from floorjax.cli import main
from floorjax.io import (
    bag_topics,
    default_topics,
    is_bag,
    load_bag_rgbd,
    load_pcl_frame,
    load_rgbd,
    read_bag_scans,
    read_carmen,
)

STEMS = ("frame_20121214T142255.814212", "frame_20121214T142256.068683", "frame_20121214T142256.332395")
T_RGB = (100.0, 100.254471, 100.518183)  # seconds; the depth images are stamped 5 ms later
RGB, DEPTH, RGB_INFO, DEPTH_INFO = "/camera/rgb/image_color", "/camera/depth/image", "/camera/rgb/camera_info", \
    "/camera/depth/camera_info"
NS = 1_000_000_000


# ------------------------------------------------------------------------------------------------ bag writing


class _BagWriter:
    """Messages into a ROS 1 bag (``kind="ros1"``) or a ROS 2 bag (``"sqlite3"``, ``"mcap"``)."""

    def __init__(self, path, kind):
        self.ros1 = kind == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.w = Writer1(path) if self.ros1 else Writer2(
            path, version=9, storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
        self.conns = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def msg(self, name, **kw):
        cls = self.ts.types[name]
        fields = cls.__dataclass_fields__
        kw = {next((f for f in fields if f.lower() == k.lower()), k): v for k, v in kw.items()}  # ROS 1 "K" vs "k"
        return cls(**kw)

    def header(self, t, frame="cam"):
        sec = int(np.floor(t))
        stamp = self.msg("builtin_interfaces/msg/Time", sec=sec, nanosec=int(round((t - sec) * NS)))
        return self.msg("std_msgs/msg/Header", stamp=stamp, frame_id=frame, **({"seq": 0} if self.ros1 else {}))

    def write(self, topic, msg, t):
        typ = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, typ, typestore=self.ts)
        data = self.ts.serialize_ros1(msg, typ) if self.ros1 else self.ts.serialize_cdr(msg, typ)
        self.w.write(self.conns[topic], int(round(t * NS)), data)

    def image(self, topic, t, img, encoding):
        h, w = img.shape[:2]
        data = np.ascontiguousarray(img).view(np.uint8).reshape(-1)
        self.write(topic, self.msg("sensor_msgs/msg/Image", header=self.header(t), height=h, width=w,
                                   encoding=encoding, is_bigendian=0, step=data.size // h, data=data), t)

    def compressed(self, topic, t, data, fmt):
        self.write(topic, self.msg("sensor_msgs/msg/CompressedImage", header=self.header(t), format=fmt,
                                   data=np.frombuffer(data, np.uint8).copy()), t)

    def camera_info(self, topic, t, intr, w, h):
        fx, fy, cx, cy = intr
        roi = self.msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        self.write(topic, self.msg(
            "sensor_msgs/msg/CameraInfo", header=self.header(t), height=h, width=w, distortion_model="plumb_bob",
            d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).reshape(-1),
            p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0, roi=roi), t)

    def _quat(self, theta):
        return self.msg("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=float(np.sin(theta / 2)),
                        w=float(np.cos(theta / 2)))

    def _vec(self, name, x=0.0, y=0.0, z=0.0):
        return self.msg(name, x=float(x), y=float(y), z=float(z))

    def scan(self, topic, t, ranges, angle_min, inc, range_max):
        self.write(topic, self.msg(
            "sensor_msgs/msg/LaserScan", header=self.header(t, "laser"), angle_min=float(angle_min),
            angle_max=float(angle_min + inc * (len(ranges) - 1)), angle_increment=float(inc), time_increment=0.0,
            scan_time=0.0, range_min=0.0, range_max=float(range_max), ranges=np.asarray(ranges, np.float32),
            intensities=np.zeros(0, np.float32)), t)

    def odometry(self, topic, t, pose):
        x, y, th = pose
        p = self.msg("geometry_msgs/msg/Pose", position=self._vec("geometry_msgs/msg/Point", x, y),
                     orientation=self._quat(th))
        tw = self.msg("geometry_msgs/msg/Twist", linear=self._vec("geometry_msgs/msg/Vector3"),
                      angular=self._vec("geometry_msgs/msg/Vector3"))
        self.write(topic, self.msg(
            "nav_msgs/msg/Odometry", header=self.header(t, "odom"), child_frame_id="base_link",
            pose=self.msg("geometry_msgs/msg/PoseWithCovariance", pose=p, covariance=np.zeros(36)),
            twist=self.msg("geometry_msgs/msg/TwistWithCovariance", twist=tw, covariance=np.zeros(36))), t)

    def tf(self, topic, t, pose, parent="odom", child="base_link"):
        x, y, th = pose
        tr = self.msg("geometry_msgs/msg/Transform", translation=self._vec("geometry_msgs/msg/Vector3", x, y),
                      rotation=self._quat(th))
        other = self.msg("geometry_msgs/msg/TransformStamped", header=self.header(t, "base_link"),
                         child_frame_id="laser", transform=tr)  # a transform the reader must skip
        mine = self.msg("geometry_msgs/msg/TransformStamped", header=self.header(t, parent), child_frame_id=child,
                        transform=tr)
        self.write(topic, self.msg("tf2_msgs/msg/TFMessage", transforms=[other, mine]), t)


def _bag_path(tmp, name, kind):
    return tmp / (f"{name}.bag" if kind == "ros1" else f"{name}_{kind}")


# ------------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def frames(shared_data, tmp_path_factory):
    """The three PCL frames downscaled 4x (colour by area, depth by picking the raw millimetres), written as
    png files (the originals the bags are compared with): ``(folder, [(rgb RGB, depth uint16)], intrinsics)``."""
    out = tmp_path_factory.mktemp("frames")
    items = []
    for k, stem in enumerate(STEMS):
        bgr = cv2.imread(str(shared_data / "pcl" / f"{stem}_rgb.tiff"), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(shared_data / "pcl" / f"{stem}_depth.tiff"), cv2.IMREAD_UNCHANGED)
        bgr = cv2.resize(bgr, (160, 120), interpolation=cv2.INTER_AREA)
        raw = np.ascontiguousarray(raw[2::4, 2::4])
        cv2.imwrite(str(out / f"{k}_rgb.png"), bgr)
        cv2.imwrite(str(out / f"{k}_depth.png"), raw)
        items.append((np.ascontiguousarray(bgr[..., ::-1]), raw))
    intr = (525.0 / 4, 525.0 / 4, 320.5 / 4 - 0.5, 240.5 / 4 - 0.5)  # the area resize's pixel centres
    return out, items, intr


@pytest.fixture(scope="module")
def carmen(shared_data, tmp_path_factory):
    """The first 25 scans of aces (its timestamps increase) as a CARMEN log file, and that log."""
    lines = gzip.decompress((shared_data / "carmen" / "aces-corrected.log.gz").read_bytes()).decode().splitlines()
    keep = [ln for ln in lines if ln.startswith("FLASER ")][:25]
    path = tmp_path_factory.mktemp("carmen") / "aces25.log"
    path.write_text("\n".join(keep) + "\n")
    return path, read_carmen(path)


def _write_bag(path, kind, frames, carmen, *, colour="rgb8", depth="16UC1", compressed=False, odom="odometry"):
    _, items, intr = frames
    log = carmen[1]
    with _BagWriter(path, kind) as w:
        for k, (rgb, raw) in enumerate(items):
            t = T_RGB[k]
            h, wd = raw.shape
            w.camera_info(RGB_INFO, t, intr, wd, h)
            w.camera_info(DEPTH_INFO, t, (1.0, 1.0, 0.0, 0.0), wd, h)  # a decoy: the depth camera's own
            if compressed:
                w.compressed(RGB, t, cv2.imencode(".png", rgb[..., ::-1])[1].tobytes(), "rgb8; png compressed bgr8")
                head = np.array([0], np.int32).tobytes() + np.array([0, 0], np.float32).tobytes()
                w.compressed(DEPTH, t + 0.005, head + cv2.imencode(".png", raw)[1].tobytes(), "16UC1; compressedDepth png")
            else:
                img = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., 0]}[colour]
                w.image(RGB, t, img, colour)
                dimg = raw if depth == "16UC1" else np.where(raw > 0, raw * np.float32(0.001), np.nan).astype(np.float32)
                w.image(DEPTH, t + 0.005, dimg, depth)
        step = np.pi / (log.num_beams - log.num_beams % 2)  # CARMEN's spacing, as a driver writes it (float32 in the message)
        for t, r, pose in zip(log.timestamps, log.ranges, log.odom):
            w.scan("/scan", t, r, log.angles[0], step, log.max_range)
            if odom == "odometry":
                w.odometry("/odom", t, pose)
            else:
                w.tf("/tf", t, pose)
    return path


@pytest.fixture(scope="module")
def bags(frames, carmen, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bags")
    return {kind: _write_bag(_bag_path(tmp, "seq", kind), kind, frames, carmen) for kind in ("ros1", "sqlite3", "mcap")}


# ------------------------------------------------------------------------------------------------ loaders


def _file_frame(frames, k):
    folder, _, intr = frames
    fr, _ = load_rgbd(None, rgb=folder / f"{k}_rgb.png", depth=folder / f"{k}_depth.png", intrinsics=intr)
    return fr


def _same_frame(a, b):
    assert np.array_equal(np.asarray(a.rgb), np.asarray(b.rgb))
    assert np.array_equal(np.asarray(a.depth), np.asarray(b.depth), equal_nan=True)
    for f in ("fx", "fy", "cx", "cy"):
        assert float(getattr(a.intrinsics, f)) == pytest.approx(float(getattr(b.intrinsics, f)), abs=1e-5)
    assert (a.intrinsics.width, a.intrinsics.height) == (b.intrinsics.width, b.intrinsics.height)


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_rgbd_frames_from_each_bag_format(bags, frames, kind):
    path = bags[kind]
    assert is_bag(path)
    seq = load_bag_rgbd(path)  # every topic by default: the rgb camera_info beside the colour topic wins
    assert (seq.rgb.topic, seq.depth.topic, seq.info_topic) == (RGB, DEPTH, RGB_INFO)
    assert len(seq) == 3 and np.array_equal(seq.pairs, [[0, 0], [1, 1], [2, 2]])
    np.testing.assert_allclose(seq.timestamps, T_RGB, atol=1e-9)
    np.testing.assert_allclose(seq.depth_timestamps - seq.timestamps, 0.005, atol=1e-8)
    walked = list(seq.frames(1, 3))  # one streaming pass
    assert [i for i, _ in walked] == [1, 2]
    for i, fr in walked:
        _same_frame(fr, _file_frame(frames, i))
    _same_frame(seq.frame(0), _file_frame(frames, 0))
    d = seq.depth_stack([0, 2])
    assert np.array_equal(d[1], np.asarray(_file_frame(frames, 2).depth), equal_nan=True)


@pytest.mark.parametrize("variant", [dict(colour="bgr8", depth="32FC1"), dict(colour="mono8"), dict(compressed=True)])
def test_encodings(frames, carmen, tmp_path, variant):
    path = _write_bag(tmp_path / "v.bag", "ros1", frames, carmen, **variant)
    fr = load_bag_rgbd(path).frame(1)
    ref = _file_frame(frames, 1)
    rgb = frames[1][1][0]
    want = np.repeat(rgb[..., :1], 3, axis=2) if variant.get("colour") == "mono8" else rgb
    assert np.array_equal(np.asarray(fr.rgb), want)
    if variant.get("depth") == "32FC1":  # metres as float32 written; the reference is raw * 0.001 in float32
        np.testing.assert_array_equal(np.asarray(fr.depth), np.asarray(ref.depth))
    else:
        assert np.array_equal(np.asarray(fr.depth), np.asarray(ref.depth), equal_nan=True)


@pytest.mark.parametrize("kind,odom", [("ros1", "odometry"), ("sqlite3", "tf"), ("mcap", "odometry")])
def test_scans_and_odometry_match_the_carmen_log(frames, carmen, tmp_path, kind, odom):
    _, log = carmen
    path = _write_bag(_bag_path(tmp_path, "scan", kind), kind, frames, carmen, odom=odom)
    got = read_bag_scans(path)
    assert got.ranges.shape == log.ranges.shape and got.ranges.dtype == np.float32
    assert np.array_equal(got.ranges, log.ranges) and got.max_range == log.max_range
    np.testing.assert_allclose(got.angles, log.angles, atol=1e-6)
    np.testing.assert_allclose(got.timestamps, log.timestamps, atol=1e-8)
    np.testing.assert_allclose(got.odom[:, :2], log.odom[:, :2], atol=1e-12)
    dth = (got.odom[:, 2] - log.odom[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dth).max() < 1e-9
    assert np.array_equal(got.poses, got.odom) and np.array_equal(got.hits, log.hits)


def test_scans_between_odometry_samples_are_interpolated(frames, carmen, tmp_path):
    # odometry at every other scan only: the missing ones are the linear midpoints (headings through the short way)
    _, log = carmen
    path = tmp_path / "half.bag"
    with _BagWriter(path, "ros1") as w:
        step = np.pi / (log.num_beams - log.num_beams % 2)
        for k, (t, r) in enumerate(zip(log.timestamps, log.ranges)):
            w.scan("/scan", t, r, log.angles[0], step, log.max_range)
        for k in range(0, len(log.timestamps), 2):
            w.odometry("/odom", log.timestamps[k], log.odom[k])
    got = read_bag_scans(path)
    k = np.arange(1, len(log.timestamps) - 1, 2)
    a = (log.timestamps[k] - log.timestamps[k - 1]) / (log.timestamps[k + 1] - log.timestamps[k - 1])
    dth = (log.odom[k + 1, 2] - log.odom[k - 1, 2] + np.pi) % (2 * np.pi) - np.pi
    want_xy = log.odom[k - 1, :2] + a[:, None] * (log.odom[k + 1, :2] - log.odom[k - 1, :2])
    np.testing.assert_allclose(got.odom[k, :2], want_xy, atol=1e-9)
    err = (got.odom[k, 2] - (log.odom[k - 1, 2] + a * dth) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() < 1e-9
    if len(log.timestamps) % 2 == 0:  # the last scan lies after the last odometry sample: dropped, with a warning
        assert got.num_scans == len(log.timestamps) - 1


def test_topic_listing_and_defaults(bags, frames, carmen, capsys):
    path = bags["ros1"]
    topics = {t.topic: t for t in bag_topics(path)}
    assert set(topics) == {RGB, DEPTH, RGB_INFO, DEPTH_INFO, "/scan", "/odom"}
    assert topics[RGB].msgtype == "sensor_msgs/msg/Image" and topics[RGB].count == 3
    n = carmen[1].num_scans
    assert topics["/scan"].count == n
    assert topics["/scan"].rate_hz == pytest.approx((n - 1) / (carmen[1].timestamps[-1] - carmen[1].timestamps[0]),
                                                    rel=1e-6)
    assert default_topics(bags["mcap"]) == {"rgb_topic": RGB, "depth_topic": DEPTH, "info_topic": RGB_INFO,
                                            "scan_topic": "/scan", "odom_topic": "/odom"}
    for kind in ("ros1", "sqlite3"):
        assert main(["info", str(bags[kind]), "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["kind"] == ("ros1-bag" if kind == "ros1" else "ros2-bag")
        rows = {r["topic"]: r for r in info["topics"]}
        assert rows[DEPTH]["count"] == 3 and rows["/odom"]["type"] == "nav_msgs/msg/Odometry"
        assert rows[RGB]["rate_hz"] == pytest.approx(2 / (T_RGB[2] - T_RGB[0]), abs=5e-5)  # printed to 4 decimals
        assert info["defaults"]["rgb_topic"] == RGB and info["num_frames"] == 3


# ------------------------------------------------------------------------------------------------ commands


def _json(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def full_bags(shared_data, tmp_path_factory):
    """The three PCL frames at full size (the shapes of the pinned CLI cases, so the suite compiles them once) in
    a ROS 1 and a ROS 2 sqlite3 bag, with the CameraInfo of their ``grabber_intrinsics.xml``."""
    tmp = tmp_path_factory.mktemp("full")
    frames = [load_pcl_frame(shared_data / "pcl" / f"{s}_rgb.tiff", shared_data / "pcl" / f"{s}_depth.tiff") for s in STEMS]
    out = {}
    for kind in ("ros1", "sqlite3"):
        path = _bag_path(tmp, "pcl", kind)
        with _BagWriter(path, kind) as w:
            for k, (stem, fr) in enumerate(zip(STEMS, frames)):
                i = fr.intrinsics
                raw = cv2.imread(str(shared_data / "pcl" / f"{stem}_depth.tiff"), cv2.IMREAD_UNCHANGED)
                w.camera_info(RGB_INFO, T_RGB[k], (float(i.fx), float(i.fy), float(i.cx), float(i.cy)), i.width, i.height)
                w.image(RGB, T_RGB[k], np.asarray(fr.rgb), "rgb8")
                w.image(DEPTH, T_RGB[k] + 0.005, raw, "16UC1")
        out[kind] = path
    return out


def test_commands_give_the_same_json_from_a_bag(full_bags, shared_data, capsys):
    tiffs = [str(shared_data / "pcl" / f"{s}_rgb.tiff") for s in STEMS]
    for cmd, kind in ((["planes"], "ros1"), (["segment"], "sqlite3")):  # frame 1: the bags' second pair
        want = _json(capsys, [*cmd, tiffs[1], "--json"])
        got = _json(capsys, [*cmd, str(full_bags[kind]), "--frame", "1", "--json"])
        if cmd[0] == "segment":
            assert (got.pop("source"), got.pop("input"), want.pop("source"), want.pop("input")) == \
                ("bag", str(full_bags[kind]), "pcl-tiff", tiffs[1])
        assert got == want, (cmd, kind)
    want = _json(capsys, ["pcam", *tiffs, "--chunk", "2", "--json"])["frames"]
    got = _json(capsys, ["pcam", str(full_bags["sqlite3"]), "--chunk", "2", "--json"])["frames"]
    bag = str(full_bags["sqlite3"])
    assert [(r.pop("frame"), r.pop("path"), r.pop("topic")) for r in got] == [(k, bag, RGB) for k in range(3)]
    np.testing.assert_allclose([r.pop("timestamp") for r in got], T_RGB, atol=1e-9)
    for r in want:
        r.pop("path")
    assert got == want
    tail = _json(capsys, ["pcam", str(full_bags["ros1"]), "--frames", "1:", "--chunk", "2", "--json"])["frames"]
    assert [(r["frame"], r["path"]) for r in tail] == [(1, str(full_bags["ros1"])), (2, str(full_bags["ros1"]))]
    # sweep: the bag's frame 0 gives the tiff's rows (frame ids aside)
    tables = []
    for src, extra in ((tiffs[0], []), (str(full_bags["ros1"]), ["--frame", "0"])):
        out = full_bags["ros1"].parent / f"sweep_{len(tables)}.csv"
        _json(capsys, ["sweep", "--stage", "pcam", src, *extra, "--grid", "threshold=30,40", "--out", str(out),
                       "--json", "--no-progress"])
        rows = [ln.split(",") for ln in out.read_text().splitlines()]
        tables.append([r[:1] + r[2:] for r in rows])  # drop the frame column
    assert tables[0] == tables[1] and len(tables[0]) > 2
    # calibrate: the bag's frame 1 gives the mount the tiff gives
    want = _json(capsys, ["calibrate", tiffs[1], "--json"])
    got = _json(capsys, ["calibrate", str(full_bags["ros1"]), "--frames", "1", "--json"])
    for k in ("height_m", "pitch_deg", "roll_deg", "converged", "height_std_m", "pitch_std_deg", "roll_std_deg"):
        assert got[k] == want[k], k


# ------------------------------------------------------------------------------------------------ bad bags


def _err(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    return err


def test_bad_bags_are_clear_errors(bags, frames, carmen, tmp_path, capsys):
    # truncated: ROS 1 keeps its index at the end of the file, sqlite3 its pages
    cut = tmp_path / "cut.bag"
    data = bags["ros1"].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut.bag: truncated or corrupt bag"):
        load_bag_rgbd(cut)
    # unknown encoding, named with its topic
    path = tmp_path / "yuv.bag"
    with _BagWriter(path, "ros1") as w:
        w.camera_info(RGB_INFO, 1.0, (100.0, 100.0, 4.0, 3.0), 8, 6)
        w.image(RGB, 1.0, np.zeros((6, 8, 2), np.uint8), "yuv422")
        w.image(DEPTH, 1.0, np.zeros((6, 8), np.uint16), "16UC1")
    with pytest.raises(ValueError, match=f"{RGB}: unknown image encoding 'yuv422'"):
        load_bag_rgbd(path, rgb_topic=RGB).frame(0)
    with pytest.raises(ValueError, match="rgb_topic: the bag .* has no colour image topic"):
        load_bag_rgbd(path)
    # no CameraInfo: an error naming the topic argument; --intrinsics replaces it
    path = tmp_path / "noinfo.bag"
    with _BagWriter(path, "ros1") as w:
        w.image(RGB, 1.0, frames[1][0][0], "rgb8")
        w.image(DEPTH, 1.0, frames[1][0][1], "16UC1")
    assert "--info-topic: the bag" in _err(capsys, ["planes", str(path), "--json"])
    fr, source = load_rgbd(path, intrinsics=frames[2])
    assert source == "bag"
    _same_frame(fr, _file_frame(frames, 0))
    # truncated image data inside a message
    path = tmp_path / "short.bag"
    with _BagWriter(path, "ros1") as w:
        w.camera_info(RGB_INFO, 1.0, (100.0, 100.0, 4.0, 3.0), 8, 6)
        msg = w.msg("sensor_msgs/msg/Image", header=w.header(1.0), height=6, width=8, encoding="rgb8", is_bigendian=0,
                    step=24, data=np.zeros(100, np.uint8))
        w.write(RGB, msg, 1.0)
        w.image(DEPTH, 1.0, np.zeros((6, 8), np.uint16), "16UC1")
    with pytest.raises(ValueError, match=f"{RGB}: truncated image data: 100 bytes for 8x6 rgb8"):
        load_bag_rgbd(path).frame(0)
    # two colour topics: ambiguous, the flag named on the command line
    path = tmp_path / "two.bag"
    with _BagWriter(path, "ros1") as w:
        for topic in (RGB, "/other/image"):
            w.image(topic, 1.0, frames[1][0][0], "rgb8")
    assert "--rgb-topic: 2 colour image topics" in _err(capsys, ["pcam", str(path), "--json"])
    assert "--frames:" in _err(capsys, ["pcam", str(bags["ros1"]), "--rgb-topic", RGB, "--frames", "2:9", "--json"])
    assert "--frame: expected 0 <= frame < 3" in _err(capsys, ["segment", str(bags["ros1"]), "--frame", "3", "--json"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="scan_topic: the bag .* has no sensor_msgs/LaserScan topic"):
            read_bag_scans(path)
