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
