"""Real-dataset loaders (floorjax.io.datasets) and the frozen floor truth (tests/data/truth)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

from floorjax.io import datasets as D  # noqa: E402

# frames per dataset in ../shared/data, and plausible floor fractions of all pixels (truth 255)
EXPECTED = {"pcl_seq": 3, "five_people": 1, "office1": 1, "home": 5, "tum_fr2_desk": 2, "nyu_basement": 1}


def _pgm(path: Path, arr: np.ndarray, byteorder: str):
    h, w = arr.shape
    path.write_bytes(f"P5 {w} {h} 65535\n".encode() + arr.astype(byteorder + "u2").tobytes())


def test_nyu_raw_depth_is_little_endian(tmp_path):
    raw = np.array([[839, 2047, 1000], [1, 2, 3]], np.uint16)
    _pgm(tmp_path / "d.pgm", raw, "<")
    np.testing.assert_array_equal(D.read_nyu_raw_depth(tmp_path / "d.pgm"), raw)
    (tmp_path / "bad.pgm").write_bytes(b"P5 3 2 65535\n" + b"\0" * 5)
    with pytest.raises(ValueError, match="truncated"):
        D.read_nyu_raw_depth(tmp_path / "bad.pgm")
    (tmp_path / "p2.pgm").write_bytes(b"P2 1 1 65535\n0\n")
    with pytest.raises(ValueError, match="P5"):
        D.read_nyu_raw_depth(tmp_path / "p2.pgm")
    with pytest.raises(FileNotFoundError):
        D.read_nyu_raw_depth(tmp_path / "missing.pgm")


def test_nyu_disparity_to_metres():
    z = D.nyu_disparity_to_metres(np.array([[0, 839, 1000, 2047, 1092]], np.uint16))
    # 351.3 / (1092.5 - d); 0 -> 0.32 m (inside 0.3..10), 2047 none, 1092 -> 702 m (beyond 10 m) none
    np.testing.assert_allclose(z[0, :3], 351.3 / (1092.5 - np.array([0.0, 839.0, 1000.0])), rtol=1e-6)
    assert np.isnan(z[0, 3]) and np.isnan(z[0, 4])


def test_register_identity_calibration_keeps_depth():
    """With identical cameras, no distortion and no offset, registration is the identity (independent check)."""
    calib = dict(D.NYU_CALIB, rgb_intrinsics=(500.0, 500.0, 31.5, 23.5), depth_intrinsics=(500.0, 500.0, 31.5, 23.5),
                 rgb_distortion=(0.0,) * 5, depth_distortion=(0.0,) * 5, rotation_rows=(1, 0, 0, 0, 1, 0, 0, 0, 1),
                 t_x=0.0, t_y=0.0, t_z=0.0)
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 3.0, (48, 64)).astype(np.float32)
    depth[5, 7] = np.nan
    out = D.register_nyu_depth(depth, calib)
    np.testing.assert_allclose(out, depth, rtol=1e-5)
    # a pure x offset of b metres shifts a fronto-parallel plane at z by -f b / z pixels (p_rgb = p_d - t)
    flat = np.full((48, 64), 2.0, np.float32)
    shifted = D.register_nyu_depth(flat, dict(calib, t_x=0.04))  # 500 * 0.04 / 2 = 10 px to the left
    assert np.isfinite(shifted[:, :54]).all() and np.isnan(shifted[:, 54:]).all()


def test_nyu_transform_is_a_rotation():
    R, T = D.nyu_depth_to_rgb_transform()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    assert np.linalg.det(R) > 0.999 and abs(T[0] + 0.025) < 1e-3


def test_home_and_tum_loaders(tmp_path):
    import cv2

    (tmp_path / "color").mkdir()
    (tmp_path / "depth").mkdir()
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 2] = 200  # BGR on disk: red
    cv2.imwrite(str(tmp_path / "color" / "1.png"), rgb)
    depth = np.array([[0, 1500, 3000, 0, 1, 2]] * 4, np.uint16)
    cv2.imwrite(str(tmp_path / "depth" / "1.pgm"), depth)  # OpenCV writes standard (big-endian) PGM
    fr = D.load_home_frame(tmp_path, 1)
    assert np.asarray(fr.rgb)[0, 0].tolist() == [200, 0, 0]
    np.testing.assert_allclose(np.asarray(fr.depth)[0, 1:3], [1.5, 3.0])
    assert np.isnan(np.asarray(fr.depth)[0, 0]) and float(fr.intrinsics.fx) == 518.0
    cv2.imwrite(str(tmp_path / "1_depth.png"), depth * 5)
    fr = D.load_tum_pair(tmp_path / "color" / "1.png", tmp_path / "1_depth.png")
    np.testing.assert_allclose(np.asarray(fr.depth)[0, 1:3], [1.5, 3.0], rtol=1e-6)
    cv2.imwrite(str(tmp_path / "small.png"), depth[:2])
    with pytest.raises(ValueError, match="differs"):
        D.load_tum_pair(tmp_path / "color" / "1.png", tmp_path / "small.png")
    (tmp_path / "pose.txt").write_text("1 2 3 0 0 0 1\n1 2 3 0 0 1\n")
    with pytest.raises(ValueError, match="pose.txt:2"):
        D.read_home_poses(tmp_path / "pose.txt")
    with pytest.raises(ValueError, match="datasets"):
        D.real_rgbd_frames(tmp_path, ("nope",))


@pytest.fixture(scope="module")
def frames(shared_data):
    from _floor_truth import real_frames

    return real_frames(shared_data)


def test_every_real_dataset_loads(frames, shared_data):
    counts = {ds: sum(f.dataset == ds for f in frames) for ds in EXPECTED}
    assert counts == EXPECTED
    for f in frames:
        assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8 and f.depth.shape == (480, 640)
        ok = np.isfinite(f.depth)
        assert 0.5 < ok.mean() < 0.95, (f.dataset, f.name, ok.mean())
        assert 0.3 < np.median(f.depth[ok]) < 8.0
    poses = D.read_home_poses(shared_data / "rgbd" / "home" / "pose.txt")
    assert poses.shape == (5, 7)
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-5)


def test_nyu_registration_aligns_depth_edges_with_colour(frames):
    """Depth discontinuities of the registered NYU frame sit on colour edges, better than with the toolbox's
    depth-to-colour offset removed (an independent check of the calibration's sign and the registration)."""
    import cv2

    f = next(f for f in frames if f.dataset == "nyu_basement")
    g = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))

    def edge_score(depth):
        jump = np.abs(np.diff(depth, axis=1)) > 0.1
        return float(grad[:, 1:][jump].mean())

    assert edge_score(f.depth) > 1.05 * edge_score(np.roll(f.depth, 13, axis=1))


# ------------------------------------------------------------------------------------------------ frozen truth
def test_every_real_frame_has_a_frozen_truth(frames):
    from _floor_truth import TRUTH_FLOOR, load_truth

    for f in frames:
        t = load_truth(f.dataset, f.name)
        assert t.labels.shape == f.depth.shape
        frac = float(np.mean(t.labels == TRUTH_FLOOR))
        assert 0.03 < frac < 0.7, (f.dataset, f.name, frac)
        known = t.known
        assert 0.5 < known.mean() < 0.9
        # nothing without depth is called floor/not floor except by a recorded manual correction
        invented = known & ~np.isfinite(f.depth)
        assert invented.sum() == 0 or t.meta["corrections"], (f.dataset, f.name)
        n = t.plane[:3]
        assert abs(np.linalg.norm(n) - 1.0) < 1e-4 and n[1] < -0.5 and 0.5 < t.plane[3] < 2.0
        # the truth plane holds the floor pixels' 3-D points (within a few cm)
        fx, fy, cx, cy = (float(getattr(f.intr, k)) for k in ("fx", "fy", "cx", "cy"))
        v, u = np.nonzero(t.floor & np.isfinite(f.depth))
        z = f.depth[v, u].astype(np.float64)
        pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1)
        assert np.median(np.abs(pts @ n + t.plane[3])) < 0.02


def test_load_truth_errors(tmp_path):
    import cv2
    from _floor_truth import load_truth

    with pytest.raises(FileNotFoundError, match="make_floor_truth"):
        load_truth("home", "1", truth_dir=tmp_path)
    (tmp_path / "x").mkdir()
    cv2.imwrite(str(tmp_path / "x" / "y.png"), np.full((2, 2), 7, np.uint8))
    (tmp_path / "x" / "y.json").write_text('{"plane": [0, -1, 0, 1]}')
    with pytest.raises(ValueError, match="0, 128, 255"):
        load_truth("x", "y", truth_dir=tmp_path)
