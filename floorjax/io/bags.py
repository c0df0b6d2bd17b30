"""ROS 1 and ROS 2 bags as floorjax's loader types (host-side numpy; ``rosbags``, pure Python: no ROS install).

A bag is a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` with sqlite3 or MCAP storage) or a single
ROS 2 ``.db3`` / ``.mcap`` file (:func:`is_bag`). Messages read:

* ``sensor_msgs/Image``: colour ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8`` (to uint8 RGB ``(h, w, 3)``);
  depth ``16UC1`` / ``mono16`` (millimetres, 0 = no reading) and ``32FC1`` (metres, 0 or NaN = no reading), to
  float32 metres with NaN for no reading. ``step`` (row stride) and ``is_bigendian`` are honoured.
* ``sensor_msgs/CompressedImage``: anything OpenCV decodes (``jpeg``, ``png``; colour is decoded as BGR and
  converted), and ``compressedDepth`` (``16UC1; compressedDepth png``, and the inverse-depth quantised
  ``32FC1; compressedDepth png``).
* ``sensor_msgs/CameraInfo``: the intrinsics, ``K = [fx 0 cx; 0 fy cy; 0 0 1]``, width, height (first message).
  Depth must be registered to the colour image (same size, the colour camera's intrinsics).
* ``sensor_msgs/LaserScan`` with ``nav_msgs/Odometry`` or ``tf`` (``tf2_msgs/TFMessage`` ``odom -> base_link``):
  a :class:`floorjax.io.CarmenLog` (:func:`read_bag_scans`).

Times are the messages' ``header.stamp`` (the bag's receive time where a stamp is zero). Colour and depth images
are associated as TUM's ``associate.py`` does (:func:`floorjax.io.tum_rgbd.associate`, ``max_dt`` seconds).

Streaming: :func:`load_bag_rgbd` / :func:`load_bag_images` index the bag (stamps only; a header is parsed from
the first bytes of each raw message, no image is decoded) and return sequences whose images are decoded lazily:
``frame(i)`` reads one, ``frames(start, stop)`` walks a range once in bag order holding only the few images
waiting for their partner, so a bag larger than memory is processed in chunks.

Topic defaults (any argument left ``None``) are found by message type when unambiguous: the one colour image
topic, the one depth image topic (classified by the first message's encoding), the ``camera_info`` beside the
colour topic (else the one ``CameraInfo`` topic), the one ``LaserScan`` topic, the one ``Odometry`` topic (else
``tf``). An ambiguous or missing topic raises ``ValueError`` naming the argument (``rgb_topic``, ...) and the
candidates. Every bad bag -- truncated or corrupt, an unknown encoding, a missing ``CameraInfo``, image sizes that
disagree -- raises ``ValueError`` naming the bag, the topic and the problem; a missing path ``FileNotFoundError``.
"""

from __future__ import annotations

import struct
import warnings
from bisect import bisect_left
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from floorjax.core.camera import Intrinsics, RGBDFrame, frame_from_numpy
from floorjax.io._images import raw_depth_to_metres
from floorjax.io.carmen import CarmenLog
from floorjax.io.tum_rgbd import associate

BAG_SUFFIXES = (".bag", ".db3", ".mcap")

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
IMAGE_TYPES = (IMAGE, COMPRESSED)

#: ``Image`` encodings: name -> (numpy dtype, channels, kind)
ENCODINGS = {
    "rgb8": (np.uint8, 3, "colour"), "bgr8": (np.uint8, 3, "colour"), "rgba8": (np.uint8, 4, "colour"),
    "bgra8": (np.uint8, 4, "colour"), "mono8": (np.uint8, 1, "colour"),
    "16uc1": (np.uint16, 1, "depth"), "mono16": (np.uint16, 1, "depth"), "32fc1": (np.float32, 1, "depth"),
}
DEPTH_MM = 0.001  #: metres per ``16UC1`` unit (the ROS convention: millimetres)


def is_bag(path) -> bool:
    """True for a ROS 1 ``.bag``, a ROS 2 ``.db3`` / ``.mcap`` file, or a folder holding ``metadata.yaml``."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_SUFFIXES


def _bad(path, problem: str, topic: str | None = None) -> ValueError:
    return ValueError(f"{path}: " + (f"topic {topic}: " if topic else "") + problem)


def _reader_errors():
    """The exception types a corrupt or truncated bag raises inside ``rosbags`` (and its storage back ends)."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as R1Error
    from rosbags.rosbag2 import ReaderError as R2Error
    from rosbags.serde import SerdeError

    errs = [AnyReaderError, R1Error, R2Error, SerdeError, EOFError, OSError, struct.error, KeyError, IndexError,
            AssertionError]
    try:
        import apsw

        errs.append(apsw.Error)
    except ImportError:  # pragma: no cover - rosbags depends on apsw
        pass
    try:
        from rosbags.typesys import TypesysError

        errs.append(TypesysError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errs)


class _Bag:
    """An open ``rosbags`` ``AnyReader`` whose failures become ``ValueError`` naming the bag (and the topic)."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such file or folder")
        if not is_bag(self.path):
            raise _bad(self.path, f"not a bag (expected a {'/'.join(BAG_SUFFIXES)} file or a folder with metadata.yaml)")
        self.errors = _reader_errors()

    def __enter__(self) -> _Bag:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            self.reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self.reader.open()
        except FileNotFoundError as e:
            raise _bad(self.path, f"incomplete bag ({e})") from None
        except self.errors as e:
            raise _bad(self.path, f"truncated or corrupt bag, rosbags cannot open it ({type(e).__name__}: {e})") from None
        return self

    def __exit__(self, *exc) -> bool:
        try:
            self.reader.close()
        except Exception:  # noqa: BLE001 - closing a half-read corrupt bag must not mask the real error
            pass
        return False

    @property
    def ros2(self) -> bool:
        return bool(self.reader.is2)

    def topics(self) -> dict:
        """``{topic: (msgtype, count, connections)}``."""
        return {name: (info.msgtype, int(info.msgcount), info.connections)
                for name, info in self.reader.topics.items()}

    def connections(self, topic: str):
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            raise _bad(self.path, "no such topic in the bag (topics: " + ", ".join(sorted(self.topics())) + ")", topic)
        return conns

    def raw(self, topics, start=None, stop=None) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, bag time ns, raw bytes)`` in bag-time order over ``[start, stop)`` ns."""
        conns = [c for t in topics for c in self.connections(t)]
        it = self.reader.messages(connections=conns, start=start, stop=stop)
        topic = topics[0] if len(topics) == 1 else None
        while True:
            try:
                conn, t, data = next(it)
            except StopIteration:
                return
            except self.errors as e:
                raise _bad(self.path, f"truncated or corrupt message data ({type(e).__name__}: {e})", topic) from None
            yield conn.topic, int(t), data

    def messages(self, topic: str, start=None, stop=None):
        """``(bag time ns, deserialized message)`` of one topic."""
        msgtype = self.connections(topic)[0].msgtype
        for _, t, data in self.raw([topic], start, stop):
            yield t, self.deserialize(data, msgtype, topic)

    def deserialize(self, data, msgtype: str, topic: str):
        try:
            return self.reader.deserialize(data, msgtype)
        except self.errors as e:
            raise _bad(self.path, f"truncated or corrupt {msgtype} message ({type(e).__name__}: {e})", topic) from None

    def first(self, topic: str):
        for _, msg in self.messages(topic):
            return msg
        return None

    def header_stamp(self, data: bytes, topic: str) -> int:
        """``header.stamp`` in ns from a raw message that starts with a ``std_msgs/Header`` (0 when unset)."""
        try:
            if self.ros2:  # CDR: 4-byte encapsulation header (byte 1: 1 little, 0 big endian), int32 sec, uint32 ns
                sec, nsec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
            else:  # ROS 1: uint32 seq, uint32 sec, uint32 nsec, little endian
                sec, nsec = struct.unpack_from("<II", data, 4)
        except (struct.error, IndexError):
            raise _bad(self.path, f"truncated message ({len(data)} bytes, no header)", topic) from None
        return int(sec) * 1_000_000_000 + int(nsec)


# ----------------------------------------------------------------------------------------------------- topics


class TopicInfo(NamedTuple):
    """One topic of a bag: ``topic``, ``msgtype`` (``pkg/msg/Name``), ``count`` messages, bag receive times of the
    first and last message (seconds), ``rate_hz = (count - 1) / (last - first)`` (None below 2 messages)."""

    topic: str
    msgtype: str
    count: int
    first_s: float | None
    last_s: float | None
    rate_hz: float | None


def _topic_times(bag: _Bag) -> dict:
    """``{topic: (first ns, last ns)}`` from the ROS 1 index when there is one, else by walking the raw messages."""
    out: dict = {}
    idx = getattr(bag.reader.readers[0], "indexes", None) if not bag.ros2 else None
    if isinstance(idx, dict):
        for c in bag.reader.connections:
            entries = idx.get(c.id, [])
            if entries:
                lo, hi = out.get(c.topic, (None, None))
                a, b = int(entries[0].time), int(entries[-1].time)
                out[c.topic] = (a if lo is None else min(lo, a), b if hi is None else max(hi, b))
        return out
    for topic, t, _ in bag.raw(sorted(bag.topics())):
        lo, hi = out.get(topic, (t, t))
        out[topic] = (min(lo, t), max(hi, t))
    return out


def bag_topics(path) -> list[TopicInfo]:
    """Every topic of the bag at ``path``, sorted by name (see :class:`TopicInfo`)."""
    with _Bag(path) as bag:
        times = _topic_times(bag)
        out = []
        for name, (msgtype, count, _) in sorted(bag.topics().items()):
            lo, hi = times.get(name, (None, None))
            rate = (count - 1) / ((hi - lo) * 1e-9) if count > 1 and hi is not None and hi > lo else None
            out.append(TopicInfo(name, msgtype, count, None if lo is None else lo * 1e-9,
                                 None if hi is None else hi * 1e-9, rate))
        return out


def _image_kind(bag: _Bag, topic: str, msgtype: str) -> str:
    """``"colour"``, ``"depth"`` or ``"other"`` from the topic's first message (``"empty"`` without messages)."""
    msg = bag.first(topic)
    if msg is None:
        return "empty"
    if msgtype == IMAGE:
        return ENCODINGS.get(str(msg.encoding).lower(), (None, None, "other"))[2]
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt or fmt.startswith(("16uc1", "32fc1", "mono16")):
        return "depth"
    if fmt.startswith(("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8uc3")) or fmt in ("jpeg", "jpg"):
        return "colour"
    img = _decode_compressed(bag.path, topic, msg)
    return "depth" if img.dtype == np.uint16 and img.ndim == 2 else "colour"


def _pick(path, arg: str, what: str, candidates: list[str], flag_hint: str | None = None) -> str:
    if len(candidates) == 1:
        return candidates[0]
    hint = f" give {arg}=" if flag_hint is None else f" give {flag_hint}"
    if not candidates:
        raise ValueError(f"{arg}: the bag {path} has no {what} topic")
    raise ValueError(f"{arg}: {len(candidates)} {what} topics in {path} ({', '.join(candidates)}); choose one:{hint}")


def _check_type(path, arg: str, topic: str, topics: dict, allowed) -> str:
    if topic not in topics:
        raise ValueError(f"{arg}: no topic {topic!r} in {path} (topics: {', '.join(sorted(topics))})")
    msgtype = topics[topic][0]
    if msgtype not in allowed:
        raise ValueError(f"{arg}: topic {topic} of {path} is {msgtype}, expected {' or '.join(allowed)}")
    return msgtype


def _default_image_topics(bag: _Bag, topics: dict) -> dict:
    kinds: dict = {"colour": [], "depth": []}
    for name, (msgtype, count, _) in sorted(topics.items()):
        if msgtype in IMAGE_TYPES and count > 0:
            kind = _image_kind(bag, name, msgtype)
            if kind in kinds:
                kinds[kind].append(name)
    return kinds


def _info_candidates(topics: dict, rgb_topic: str) -> list[str]:
    infos = sorted(n for n, (t, c, _) in topics.items() if t == CAMERA_INFO)
    sibling = rgb_topic.rsplit("/", 1)[0] + "/camera_info"
    return [sibling] if sibling in infos else infos


def default_topics(path) -> dict:
    """``{"rgb_topic", "depth_topic", "info_topic", "scan_topic", "odom_topic"}``: each default that the message
    types settle (None where a kind is missing or ambiguous; ``odom_topic`` may be a ``tf`` topic)."""
    with _Bag(path) as bag:
        topics = bag.topics()
        kinds = _default_image_topics(bag, topics)
    one = lambda c: c[0] if len(c) == 1 else None
    rgb = one(kinds["colour"])
    scans = sorted(n for n, (t, c, _) in topics.items() if t == LASER_SCAN)
    odom = sorted(n for n, (t, c, _) in topics.items() if t == ODOMETRY)
    tf = sorted(n for n, (t, c, _) in topics.items() if t in TF_TYPES and n in ("/tf", "tf"))
    return {"rgb_topic": rgb, "depth_topic": one(kinds["depth"]),
            "info_topic": one(_info_candidates(topics, rgb)) if rgb else None,
            "scan_topic": one(scans), "odom_topic": one(odom) or one(tf)}


# ----------------------------------------------------------------------------------------------------- images


def _decode_image(path, topic: str, msg) -> np.ndarray:
    """A ``sensor_msgs/Image`` as a numpy array ``(h, w)`` or ``(h, w, c)`` in its own dtype and channel order."""
    enc = str(msg.encoding)
    spec = ENCODINGS.get(enc.lower())
    if spec is None:
        raise _bad(path, f"unknown image encoding {enc!r} (expected one of {', '.join(k for k in ENCODINGS)}; "
                         "16UC1/mono16 millimetres or 32FC1 metres for depth)", topic)
    dtype, ch, _ = spec
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * np.dtype(dtype).itemsize
    data = np.asarray(msg.data, np.uint8).reshape(-1)
    if h <= 0 or w <= 0:
        raise _bad(path, f"empty image ({w}x{h})", topic)
    if step < row:
        raise _bad(path, f"step {step} bytes is shorter than a {w}-pixel {enc} row ({row} bytes)", topic)
    if data.size < step * (h - 1) + row:
        raise _bad(path, f"truncated image data: {data.size} bytes for {w}x{h} {enc} with step {step}", topic)
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, row), strides=(step, 1))
    order = ">" if int(msg.is_bigendian) else "<"
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).astype(dtype, copy=False)
    return arr.reshape(h, w) if ch == 1 else arr.reshape(h, w, ch)


def _decode_compressed(path, topic: str, msg) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage``: uint8 BGR(A)/grey as OpenCV decodes it, uint16 raw depth (mm) or
    float32 depth (m, ``32FC1; compressedDepth``)."""
    import cv2

    fmt = str(msg.format)
    data = np.asarray(msg.data, np.uint8).reshape(-1)
    if "compresseddepth" in fmt.lower():
        if data.size <= 12:
            raise _bad(path, f"truncated compressedDepth data ({data.size} bytes)", topic)
        _, quant_a, quant_b = struct.unpack_from("<iff", data.tobytes()[:12])
        img = cv2.imdecode(data[12:], cv2.IMREAD_UNCHANGED)
        if img is None:
            raise _bad(path, f"compressedDepth data that OpenCV cannot decode (format {fmt!r}; truncated?)", topic)
        if fmt.lower().startswith("32fc1"):
            q = img.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.float32(quant_a) / (q - np.float32(quant_b))
            return np.where(img > 0, d, np.nan).astype(np.float32)
        return img
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise _bad(path, f"CompressedImage data that OpenCV cannot decode (format {fmt!r}; truncated or unknown)", topic)
    return img


def _to_rgb(path, topic: str, msgtype: str, msg) -> np.ndarray:
    """uint8 RGB ``(h, w, 3)`` from a colour Image / CompressedImage."""
    import cv2

    if msgtype == IMAGE:
        img = _decode_image(path, topic, msg)
        enc = str(msg.encoding).lower()
        if ENCODINGS[enc][2] != "colour":
            raise _bad(path, f"a colour image was expected, got encoding {msg.encoding!r}", topic)
        if img.ndim == 2:
            return np.repeat(img[..., None], 3, axis=2)
        if enc.startswith("bgr"):
            return np.ascontiguousarray(img[..., 2::-1])
        return np.ascontiguousarray(img[..., :3])
    img = _decode_compressed(path, topic, msg)
    if img.dtype != np.uint8:
        raise _bad(path, f"a colour image was expected, got {img.dtype} data (format {msg.format!r})", topic)
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def _to_depth(path, topic: str, msgtype: str, msg) -> np.ndarray:
    """float32 metres ``(h, w)`` (NaN = no reading) from a depth Image / CompressedImage."""
    img = _decode_image(path, topic, msg) if msgtype == IMAGE else _decode_compressed(path, topic, msg)
    if img.ndim != 2:
        raise _bad(path, f"a one-channel depth image was expected, got shape {img.shape}", topic)
    if img.dtype == np.uint16:
        return raw_depth_to_metres(img, DEPTH_MM)
    if img.dtype == np.float32:
        return np.where(np.isfinite(img) & (img > 0), img, np.nan).astype(np.float32)
    enc = getattr(msg, "encoding", None) or getattr(msg, "format", "")
    raise _bad(path, f"depth must be 16UC1 (mm) or 32FC1 (m), got {enc!r} ({img.dtype})", topic)


def intrinsics_from_camera_info(msg, *, path=None, topic=None) -> Intrinsics:
    """:class:`Intrinsics` from a ``sensor_msgs/CameraInfo`` (ROS 1 ``K`` or ROS 2 ``k``)."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, np.float64).reshape(-1)
    w, h = int(msg.width), int(msg.height)
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise _bad(path, f"CameraInfo K: expected fx, fy > 0, got {k.tolist()}", topic)
    if w <= 0 or h <= 0:
        raise _bad(path, f"CameraInfo: expected a positive width and height, got {w}x{h}", topic)
    return Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), w, h)


@dataclass(frozen=True)
class BagImages:
    """The messages of one image topic, indexed (stamps only) and decoded lazily.

    Fields:
      path: the bag; topic: the topic; msgtype: ``sensor_msgs/msg/Image`` or ``.../CompressedImage``.
      kind: ``"colour"`` (decoded to uint8 RGB ``(h, w, 3)``) or ``"depth"`` (float32 metres ``(h, w)``, NaN =
        no reading).
      timestamps: ``(N,)`` float64 seconds, ``header.stamp`` (the receive time where the stamp is zero).
      bag_times: ``(N,)`` int64 ns, the bag's receive times, non-decreasing (the bag's order).
    """

    path: Path
    topic: str
    msgtype: str
    kind: str
    timestamps: np.ndarray
    bag_times: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamps)

    def decode(self, msg) -> np.ndarray:
        return (_to_rgb if self.kind == "colour" else _to_depth)(self.path, self.topic, self.msgtype, msg)

    def image(self, i: int) -> np.ndarray:
        """Image ``i`` (``0 <= i < len``) decoded."""
        for _, img in self.images([i]):
            return img
        raise AssertionError("unreachable")  # pragma: no cover

    def images(self, indices) -> Iterator[tuple[int, np.ndarray]]:
        """``(i, image)`` for ``indices`` in increasing order, walking the bag once (see :func:`_walk`)."""
        idx = np.asarray(indices, int).reshape(-1)
        if idx.size > 1 and np.any(np.diff(idx) < 0):
            raise ValueError(f"indices: expected increasing message indices of {self.topic}")
        for j, imgs in _walk(self.path, [self], [idx]):
            yield int(idx[j]), imgs[0]


def _index_images(bag: _Bag, topic: str, kind: str) -> BagImages:
    msgtype = bag.connections(topic)[0].msgtype
    stamps, times = [], []
    for _, t, data in bag.raw([topic]):
        s = bag.header_stamp(data, topic)
        stamps.append(s if s > 0 else t)
        times.append(t)
    return BagImages(bag.path, topic, msgtype, kind, np.asarray(stamps, np.int64) * 1e-9, np.asarray(times, np.int64))


def _walk(path, sources: list, wanted: list) -> Iterator[tuple[int, list]]:
    """Decode ``sources[k]``'s messages ``wanted[k][j]`` for every ``j`` in one pass over the bag and yield
    ``(j, [image of each source])`` in increasing ``j`` as soon as all of ``j``'s images are in.

    ``wanted`` is a list of equal-length int arrays (message ordinals per source). Only the images of a ``j``
    still waiting for a partner are held, so memory is bounded by how far apart the partners lie in the bag.
    """
    wanted = [np.asarray(w, int).reshape(-1) for w in wanted]
    n = len(wanted[0])
    if n == 0:
        return
    for src, w in zip(sources, wanted):
        if w.min() < 0 or w.max() >= len(src):
            raise IndexError(f"index: expected message indices in [0, {len(src)}) of {src.topic}, got {w.min()}..{w.max()}")
    need: list[dict] = [{} for _ in sources]  # per source: ordinal -> [j, ...]
    for k, w in enumerate(wanted):
        for j, o in enumerate(w.tolist()):
            need[k].setdefault(o, []).append(j)
    lo = min(int(src.bag_times[w.min()]) for src, w in zip(sources, wanted))
    hi = max(int(src.bag_times[w.max()]) for src, w in zip(sources, wanted)) + 1
    by_topic = {src.topic: k for k, src in enumerate(sources)}
    ordinal = {src.topic: bisect_left(src.bag_times.tolist(), lo) for src in sources}
    got: dict = {}
    nxt = 0
    with _Bag(path) as bag:
        for topic, _, data in bag.raw(list(by_topic), lo, hi):
            k = by_topic[topic]
            o = ordinal[topic]
            ordinal[topic] = o + 1
            js = need[k].pop(o, None)
            if js is None:
                continue
            img = sources[k].decode(bag.deserialize(data, sources[k].msgtype, topic))
            for j in js:
                got.setdefault(j, [None] * len(sources))[k] = img
            while nxt < n and nxt in got and all(x is not None for x in got[nxt]):
                yield nxt, got.pop(nxt)
                nxt += 1
            if nxt == n:
                return
    missing = [s.topic for s, nd in zip(sources, need) if nd]
    raise _bad(path, "fewer messages than when the bag was indexed (modified or truncated?)", ", ".join(missing))


def load_bag_images(path, topic: str | None = None) -> BagImages:
    """The colour images of one topic of the bag at ``path`` (default: the bag's one colour image topic), indexed
    and decoded lazily (:class:`BagImages`)."""
    with _Bag(path) as bag:
        topics = bag.topics()
        if topic is None:
            topic = _pick(bag.path, "rgb_topic", "colour image", _default_image_topics(bag, topics)["colour"])
        _check_type(bag.path, "rgb_topic", topic, topics, IMAGE_TYPES)
        seq = _index_images(bag, topic, "colour")
    if len(seq) == 0:
        raise _bad(seq.path, "no messages", topic)
    return seq


@dataclass(frozen=True)
class BagRGBDSequence:
    """An associated RGB-D sequence in a bag; images are decoded lazily (the counterpart of
    :class:`floorjax.io.TumSequence`).

    Fields:
      path: the bag.
      rgb, depth: the :class:`BagImages` of the colour and depth topics.
      pairs: ``(N, 2)`` int message indices ``(colour, depth)`` associated within ``max_dt`` (sorted by colour).
      timestamps: ``(N,)`` float64 colour stamps (s); ``depth_timestamps`` likewise.
      intrinsics: the colour camera's (``CameraInfo`` of ``info_topic``, or given); ``info_topic`` None when given.
    """

    path: Path
    rgb: BagImages
    depth: BagImages
    pairs: np.ndarray
    timestamps: np.ndarray
    depth_timestamps: np.ndarray
    intrinsics: Intrinsics
    info_topic: str | None

    def __len__(self) -> int:
        return len(self.pairs)

    def _frame(self, rgb: np.ndarray, depth: np.ndarray) -> RGBDFrame:
        intr = self.intrinsics
        for src, shape in ((self.rgb, rgb.shape[:2]), (self.depth, depth.shape)):
            if shape != (intr.height, intr.width):
                where = f"the CameraInfo of {self.info_topic}" if self.info_topic else "the given intrinsics"
                raise _bad(self.path, f"image size {shape[1]}x{shape[0]} differs from {where}, "
                                      f"{intr.width}x{intr.height} (depth must be registered to colour)", src.topic)
        return frame_from_numpy(rgb, depth, intr)

    def _range(self, start: int, stop: int | None) -> range:
        n = len(self)
        stop = n if stop is None else stop
        if not (0 <= start < n and start < stop <= n):
            raise ValueError(f"frames: expected 0 <= start < stop <= {n} for {self.path}, got {start}:{stop}")
        return range(start, stop)

    def frame(self, i: int) -> RGBDFrame:
        """Frame ``i`` (``0 <= i < len``) as an :class:`RGBDFrame` (rgb uint8 RGB, depth float32 m, NaN = none)."""
        n = len(self)
        if not 0 <= i < n:
            raise ValueError(f"frame: expected 0 <= frame < {n} for {self.path}, got {i}")
        return next(self.frames(i, i + 1))[1]

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, RGBDFrame]]:
        """``(i, RGBDFrame)`` for ``start <= i < stop`` in one streaming pass over the bag."""
        r = self._range(start, stop)
        sel = self.pairs[r.start:r.stop]
        for j, (rgb, depth) in _walk(self.path, [self.rgb, self.depth], [sel[:, 0], sel[:, 1]]):
            yield r.start + j, self._frame(rgb, depth)

    def depth_stack(self, indices) -> np.ndarray:
        """``(len(indices), h, w)`` float32 metres of the frames ``indices`` (increasing), one pass; no colour."""
        idx = np.asarray(indices, int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise ValueError(f"indices: expected frame indices in [0, {len(self)}), got {idx.min()}..{idx.max()}")
        out = np.full((idx.size, self.intrinsics.height, self.intrinsics.width), np.nan, np.float32)
        for j, (d,) in _walk(self.path, [self.depth], [self.pairs[idx, 1]]):
            out[j] = d
        return out


def load_bag_rgbd(path, *, rgb_topic: str | None = None, depth_topic: str | None = None,
                  info_topic: str | None = None, intrinsics: Intrinsics | None = None,
                  max_dt: float = 0.02) -> BagRGBDSequence:
    """Index the RGB-D stream of the bag at ``path`` (module docstring: topics, encodings, association).

    Args:
      rgb_topic, depth_topic, info_topic: topics; None = the default found by message type.
      intrinsics: used instead of a ``CameraInfo`` (then ``info_topic`` is not read).
      max_dt: seconds, the colour/depth association window (TUM's ``associate.py`` default 0.02).

    Raises:
      ValueError naming the argument for an ambiguous / missing / mistyped topic, naming the bag and topic for a
      corrupt bag or a ``CameraInfo`` topic without messages, and when no colour/depth pair lies within ``max_dt``.
    """
    if not max_dt > 0:
        raise ValueError(f"max_dt: expected a positive number of seconds, got {max_dt}")
    with _Bag(path) as bag:
        topics = bag.topics()
        kinds = None
        if rgb_topic is None or depth_topic is None:
            kinds = _default_image_topics(bag, topics)
        if rgb_topic is None:
            rgb_topic = _pick(bag.path, "rgb_topic", "colour image", kinds["colour"])
        if depth_topic is None:
            depth_topic = _pick(bag.path, "depth_topic", "depth image", kinds["depth"])
        _check_type(bag.path, "rgb_topic", rgb_topic, topics, IMAGE_TYPES)
        _check_type(bag.path, "depth_topic", depth_topic, topics, IMAGE_TYPES)
        if intrinsics is None:
            if info_topic is None:
                cands = _info_candidates(topics, rgb_topic)
                if not cands:
                    raise ValueError(f"info_topic: the bag {bag.path} has no sensor_msgs/CameraInfo topic for "
                                     f"{rgb_topic}; give the intrinsics instead")
                info_topic = _pick(bag.path, "info_topic", "CameraInfo", cands)
            _check_type(bag.path, "info_topic", info_topic, topics, (CAMERA_INFO,))
            msg = bag.first(info_topic)
            if msg is None:
                raise _bad(bag.path, "no CameraInfo message (the camera's intrinsics are unknown; give them instead)",
                           info_topic)
            intrinsics = intrinsics_from_camera_info(msg, path=bag.path, topic=info_topic)
        else:
            info_topic = None
        rgb = _index_images(bag, rgb_topic, "colour")
        depth = _index_images(bag, depth_topic, "depth")
    for seq in (rgb, depth):
        if len(seq) == 0:
            raise _bad(seq.path, "no messages", seq.topic)
    pairs = associate(rgb.timestamps, depth.timestamps, max_dt)
    if len(pairs) == 0:
        raise _bad(rgb.path, f"no colour/depth pair within max_dt={max_dt} s ({len(rgb)} colour images on {rgb_topic}, "
                             f"{len(depth)} depth images on {depth_topic})")
    return BagRGBDSequence(Path(path), rgb, depth, pairs, rgb.timestamps[pairs[:, 0]], depth.timestamps[pairs[:, 1]],
                           intrinsics, info_topic)


# ----------------------------------------------------------------------------------------------- laser + odometry


def _yaw(q) -> float:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _stamp_ns(header, t: int) -> int:
    s = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return s if s > 0 else t


def _strip(frame: str) -> str:
    return str(frame).lstrip("/")


def read_bag_odometry(path, topic: str | None = None, *, odom_frame: str = "odom",
                      base_frame: str = "base_link") -> tuple[np.ndarray, np.ndarray, str]:
    """``(timestamps (K,) float64 s, poses (K, 3) float64 x y theta, topic)`` of the robot in the odometry frame.

    ``topic`` is a ``nav_msgs/Odometry`` topic or a ``tf`` topic (``tf2_msgs/TFMessage``: the transforms
    ``odom_frame -> base_frame``); None = the one ``Odometry`` topic, else ``/tf``. Poses are sorted by time.
    """
    with _Bag(path) as bag:
        topics = bag.topics()
        if topic is None:
            odom = sorted(n for n, (t, c, _) in topics.items() if t == ODOMETRY)
            tf = sorted(n for n, (t, c, _) in topics.items() if t in TF_TYPES and n.lstrip("/") == "tf")
            topic = _pick(bag.path, "odom_topic", "nav_msgs/Odometry (or tf)", odom if odom else tf)
        msgtype = _check_type(bag.path, "odom_topic", topic, topics, (ODOMETRY, *TF_TYPES))
        stamps, poses = [], []
        for t, msg in bag.messages(topic):
            if msgtype == ODOMETRY:
                p = msg.pose.pose
                stamps.append(_stamp_ns(msg.header, t))
                poses.append((float(p.position.x), float(p.position.y), _yaw(p.orientation)))
                continue
            for tr in msg.transforms:
                if _strip(tr.header.frame_id) == odom_frame and _strip(tr.child_frame_id) == base_frame:
                    stamps.append(_stamp_ns(tr.header, t))
                    poses.append((float(tr.transform.translation.x), float(tr.transform.translation.y),
                                  _yaw(tr.transform.rotation)))
    if not stamps:
        what = "no messages" if msgtype == ODOMETRY else f"no {odom_frame} -> {base_frame} transform"
        raise _bad(path, what, topic)
    ts = np.asarray(stamps, np.int64)
    order = np.argsort(ts, kind="stable")
    return ts[order] * 1e-9, np.asarray(poses, np.float64)[order], topic


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def interpolate_poses(t_query: np.ndarray, t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``(M, 3)`` poses at ``t_query`` (inside ``[t[0], t[-1]]``), linear in x, y and in the wrapped heading change;
    a query equal to a sample time returns that sample exactly."""
    t_query = np.asarray(t_query, np.float64)
    j = np.clip(np.searchsorted(t, t_query, side="right") - 1, 0, len(t) - 1)
    k = np.minimum(j + 1, len(t) - 1)
    span = t[k] - t[j]
    alpha = np.where(span > 0, (t_query - t[j]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    d = poses[k] - poses[j]
    d[:, 2] = _wrap(d[:, 2])
    out = poses[j] + alpha * d
    exact = (alpha[:, 0] == 0.0)
    out[exact] = poses[j[exact]]
    return out


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 (+) b`` of ``(N, 3)`` x y theta poses: ``b`` in ``a``'s frame."""
    c, s_ = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.stack([c * dx + s_ * dy, -s_ * dx + c * dy, _wrap(b[:, 2] - a[:, 2])], axis=1)


def _compose(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``a (+) u`` of ``(N, 3)`` poses."""
    c, s_ = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([a[:, 0] + c * u[:, 0] - s_ * u[:, 1], a[:, 1] + s_ * u[:, 0] + c * u[:, 1],
                     _wrap(a[:, 2] + u[:, 2])], axis=1)


def read_bag_scans(path, *, scan_topic: str | None = None, odom_topic: str | None = None,
                   truth_topic: str | None = None, odom_frame: str = "odom", base_frame: str = "base_link",
                   max_dt: float = 0.1) -> CarmenLog:
    """The laser scans of the bag at ``path`` with the robot's odometry pose at each, as a
    :class:`floorjax.io.CarmenLog` (what :func:`floorjax.io.read_carmen` returns).

    * ``ranges (T, B)`` float32: the ``LaserScan`` ranges; NaN, inf and readings outside
      ``[range_min, range_max]`` become ``range_max`` (CARMEN's "no return"); ``max_range = range_max``.
    * ``angles (B,)``: ``angle_min + i * angle_increment`` (float64 sums, then float32), the laser frame taken as
      the robot frame (a mounting offset is not applied).
    * ``odom (T, 3)``: the odometry pose (:func:`read_bag_odometry` of ``odom_topic``) at each scan's stamp,
      interpolated (:func:`interpolate_poses`). Scans more than ``max_dt`` seconds outside the odometry's time
      span are dropped with a warning (all dropped: ValueError).
    * ``poses (T, 3)``: the reference trajectory ``localize`` scores against: ``truth_topic``'s poses (an
      ``Odometry`` or ``tf`` topic, e.g. a SLAM-corrected or simulator pose) at the scans, or -- a bag carrying
      none, the default -- the odometry itself.
    * ``timestamps (T,)``: the scans' ``header.stamp`` in seconds.
    * where :class:`CarmenLog` has the re-anchored odometry summary (``odom_count``, ``odom_first``,
      ``odom_last``), it is filled so that its increments are the bag's odometry: segment ``k`` starts at
      ``poses[k]`` and ends at ``poses[k] (+) (odom[k]^-1 (+) odom[k+1])`` (the last scan's segment is empty).

    Raises:
      ValueError naming the argument (ambiguous / missing topic) or the bag and topic (no scans, beam count or
      geometry that changes between scans, corrupt data).
    """
    with _Bag(path) as bag:
        topics = bag.topics()
        if scan_topic is None:
            scan_topic = _pick(bag.path, "scan_topic", "sensor_msgs/LaserScan",
                               sorted(n for n, (t, c, _) in topics.items() if t == LASER_SCAN))
        _check_type(bag.path, "scan_topic", scan_topic, topics, (LASER_SCAN,))
        rows, stamps = [], []
        geom = None
        rmax = 0.0
        for t, msg in bag.messages(scan_topic):
            r = np.asarray(msg.ranges, np.float32).reshape(-1)
            g = (r.size, float(msg.angle_min), float(msg.angle_increment), float(msg.range_max))
            if geom is None:
                geom = g
            elif g != geom:
                raise _bad(bag.path, f"scan {len(rows)}: beams / angles / range_max {g} differ from the first scan's "
                                     f"{geom}", scan_topic)
            lo, hi = np.float32(msg.range_min), np.float32(msg.range_max)
            if not (np.isfinite(hi) and hi > 0):
                raise _bad(bag.path, f"scan {len(rows)}: range_max must be a positive number, got {float(hi)}", scan_topic)
            r = np.where(np.isfinite(r) & (r >= lo) & (r <= hi), r, hi).astype(np.float32)
            rmax = max(rmax, float(hi))
            rows.append(r)
            stamps.append(_stamp_ns(msg.header, t))
    if not rows:
        raise _bad(path, "no LaserScan messages", scan_topic)
    if geom[0] < 2:
        raise _bad(path, f"expected >= 2 beams, got {geom[0]}", scan_topic)
    t_odom, odom_samples, odom_topic = read_bag_odometry(path, odom_topic, odom_frame=odom_frame, base_frame=base_frame)
    spans = [(t_odom, odom_samples, odom_topic)]
    if truth_topic is not None:
        try:
            spans.append(read_bag_odometry(path, truth_topic, odom_frame=odom_frame, base_frame=base_frame))
        except ValueError as e:
            raise ValueError(str(e).replace("odom_topic:", "truth_topic:", 1)) from None
    ranges = np.stack(rows)
    ts = np.asarray(stamps, np.int64) * 1e-9
    keep = np.ones(len(ts), bool)
    for tt, _, _ in spans:
        keep &= (ts >= tt[0] - max_dt) & (ts <= tt[-1] + max_dt)
    names = " and ".join(x[2] for x in spans)
    if not keep.any():
        raise _bad(path, f"no scan within the time span of {names}", scan_topic)
    if not keep.all():
        warnings.warn(f"{path}: {int((~keep).sum())} of {len(ts)} scans on {scan_topic} lie outside the time span of "
                      f"{names} and are dropped", stacklevel=2)
    ranges, ts = ranges[keep], ts[keep]
    at = [interpolate_poses(np.clip(ts, tt[0], tt[-1]), tt, pp) for tt, pp, _ in spans]
    odom = at[0]
    poses = at[1] if truth_topic is not None else odom.copy()
    n, a0, da, _ = geom
    angles = (a0 + np.arange(n) * da).astype(np.float32)
    extra = {}
    if "odom_count" in CarmenLog._fields:  # the re-anchored odometry summary (see the docstring)
        T = len(ts)
        last = np.full((T, 3), np.nan)
        if T > 1:
            last[:-1] = _compose(poses[:-1], _between(odom[:-1], odom[1:]))
        count = np.full(T, 2, np.int32)
        count[-1] = 0
        first = poses.copy()
        first[-1] = np.nan
        extra = dict(odom_count=count, odom_first=first, odom_last=last)
    return CarmenLog(ranges=ranges, angles=angles, poses=poses, odom=odom, timestamps=ts, max_range=rmax,
                     scans_dropped=int((~keep).sum()), **extra)
