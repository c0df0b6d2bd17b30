"""Real-data loaders (floorjax.io): ROS maps, CARMEN logs, TUM trajectories/sequences, PCL tiff pairs, PCD."""

from __future__ import annotations

import gzip

import cv2
import numpy as np
import pytest

from floorjax.io import read_map, write_map
from floorjax.occupancy import OccupancyMap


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
