"""Multi-plane segmentation and classification: analytic synthetic rooms, the real floors, the CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.core.geometry import Plane, PointCloud
from floorjax.depth import planes as P
from floorjax.depth import ransac as R

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

PCL_FIVE_PEOPLE = (-0.0103586, 0.997011, 0.0765573, -1.26614)
CAP = 4096


def room_cloud(rng, pitch_deg, roll_deg=0.0, height=1.1, noise=0.003, n=CAP):
    """Analytic room seen by a camera ``height`` m above the floor pitched down ``pitch_deg``.

    World: z up, floor z = 0, walls x = 2.5 and y = -1.5, ceiling z = 2.6, a table top z = 0.7 (small), camera at
    (0, 0, height) looking along +x. Returns camera-frame xyz (n, 3) float32, the camera-frame floor plane
    (normal up, d = height), and the camera-frame up vector.
    """
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    # camera axes in the world (x right, y down, z forward) for a camera looking along +x, pitched down, rolled
    fwd = np.array([np.cos(p), 0, -np.sin(p)])
    right0 = np.array([0, -1.0, 0])
    down0 = np.cross(fwd, right0)
    right = np.cos(r) * right0 + np.sin(r) * down0
    down = np.cross(fwd, right)
    rot = np.stack([right, down, fwd])  # world -> camera rows
    cam = np.array([0, 0, height])
    parts = []
    k = n // 5
    parts.append(np.c_[rng.uniform(0.3, 2.5, 2 * k), rng.uniform(-1.5, 1.5, 2 * k), np.zeros(2 * k)])  # floor
    parts.append(np.c_[np.full(k, 2.5), rng.uniform(-1.5, 1.5, k), rng.uniform(0, 2.6, k)])  # front wall
    parts.append(np.c_[rng.uniform(0.3, 2.5, k), np.full(k, -1.5), rng.uniform(0, 2.6, k)])  # side wall
    m = n - 4 * k - 150
    parts.append(np.c_[rng.uniform(0.5, 2.5, m), rng.uniform(-1.5, 1.5, m), np.full(m, 2.6)])  # ceiling
    parts.append(np.c_[rng.uniform(1.0, 1.3, 150), rng.uniform(0.2, 0.5, 150), np.full(150, 0.7)])  # table
    w = np.concatenate(parts)
    w += rng.normal(0, noise, w.shape)
    xyz = (w - cam) @ rot.T
    up_c = rot @ np.array([0, 0, 1.0])
    return xyz.astype(np.float32), np.r_[up_c, height], up_c


SEG = P.SegmentConfig(R.RansacConfig(distance=0.02, num_hypotheses=300), max_planes=5, min_inliers=50)
CLS = P.ClassifyConfig()
find_floor_jit = jax.jit(P.find_floor)


def _err(plane, truth):
    ang = np.degrees(np.arccos(min(1.0, abs(float(np.dot(np.asarray(plane.normal), truth[:3]))))))
    return ang, abs(abs(float(plane.offset)) - abs(truth[3]))


@pytest.mark.parametrize("pitch,roll", [(0.0, 0.0), (45.0, 0.0), (25.0, 8.0)])
def test_synthetic_room_floor_and_labels(rng, pitch, roll):
    xyz, truth, up = room_cloud(rng, pitch, roll)
    cloud = PointCloud.from_numpy(xyz)
    res = find_floor_jit(jax.random.key(1), cloud, SEG, CLS)
    cl, ps = res.classes, res.planes
    assert int(cl.up_source) == P.UP_FROM_FLOOR and int(cl.floor_index) >= 0 and int(cl.status) == P.OK
    ang, off = _err(cl.floor, truth)
    assert ang < 0.5 and off < 0.01
    labels = [P.LABEL_NAMES[int(v)] for v, ok in zip(cl.labels, ps.valid) if ok]
    assert labels.count("floor") == 1 and labels.count("wall") == 2 and labels.count("ceiling") == 1
    # largest first, labels point at planes whose inliers they are
    counts = np.asarray(ps.num_inliers)[np.asarray(ps.valid)]
    assert (np.diff(counts) <= 0).all()
    lab = np.asarray(ps.labels)
    for i in range(len(counts)):
        d = np.abs(xyz[lab == i] @ np.asarray(ps.planes.normal[i]) + float(ps.planes.offset[i]))
        assert d.max() <= 0.02 + 1e-6 and (lab == i).sum() == counts[i]
    # with the matching prior the same floor is found
    res2 = find_floor_jit(jax.random.key(1), cloud, SEG, CLS, up=jnp.asarray(up, jnp.float32))
    assert int(res2.classes.up_source) == P.UP_FROM_PRIOR
    ang2, off2 = _err(res2.classes.floor, truth)
    assert ang2 < 0.5 and off2 < 0.01
    # a zero prior (zero gravity) is flagged, not silently replaced by the image's up
    res3 = find_floor_jit(jax.random.key(1), cloud, SEG, CLS, up=P.up_from_gravity([0.0, 0.0, 0.0]))
    assert int(res3.classes.floor_index) == -1
    assert P.STATUS.names(res3.classes.status) == ("NO_FLOOR", "PRIOR_INVALID")


def test_priors_and_stopping():
    np.testing.assert_allclose(np.asarray(P.up_from_pitch(45.0)), [0, -np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-6)
    np.testing.assert_allclose(np.asarray(P.up_from_gravity([0, 9.8, 0])), [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(P.up_from_gravity([0, 0, 0])), [0, 0, 0])  # no NaN; flagged below
    # an all-invalid cloud: no plane, no floor, everything finite
    empty = PointCloud(jnp.zeros((CAP, 3)), jnp.zeros((CAP,), bool))
    res = find_floor_jit(jax.random.key(0), empty, SEG, CLS)
    assert not np.asarray(res.planes.valid).any() and int(res.classes.floor_index) == -1
    assert int(res.classes.up_source) == P.UP_FROM_IMAGE
    assert P.STATUS.names(res.classes.status) == ("NO_FLOOR", "UP_ASSUMED")
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(res))
    assert (np.asarray(res.planes.labels) == -1).all()
    with pytest.raises(ValueError, match="max_planes"):
        P.validate(P.SegmentConfig(max_planes=0))
    with pytest.raises(ValueError, match="min_inliers"):
        P.validate(P.SegmentConfig(min_inliers=1))
    with pytest.raises(ValueError, match="horizontal_tol_deg"):
        P.validate(cls=P.ClassifyConfig(horizontal_tol_deg=120.0))
    with pytest.raises(ValueError, match="voxel"):
        P.detect_cloud_planes(jax.random.key(0), empty, voxel=-1.0)
    with pytest.raises(ValueError, match="cloud"):
        P.detect_cloud_planes(jax.random.key(0), np.zeros((10, 3)))


# ------------------------------------------------------------------------------------------------ real frames
@pytest.fixture(scope="module")
def real(shared_data):
    from _floor_truth import PCL_DATASETS, floor_truth, real_frames

    from floorjax.core.camera import frame_from_numpy

    out = {}
    for _, name, rgb, depth, intr in real_frames(shared_data, PCL_DATASETS):
        coeffs, mask = floor_truth(name, rgb, depth, intr)
        cloud = frame_from_numpy(rgb, depth, intr).to_cloud()
        # the CLI's defaults; one capacity: one compilation for all frames
        res = P.detect_cloud_planes(jax.random.key(0), cloud, capacity=40960)
        out[name] = dict(rgb=rgb, depth=depth, intr=intr, truth=coeffs, mask=mask, res=res)
    return out


NAMES = ["frame_20121214T142255.814212", "frame_20121214T142256.068683", "frame_20121214T142256.332395",
         "five_people", "office1"]


@pytest.mark.parametrize("name", NAMES)
def test_real_floor_matches_careful_fit(real, name):
    from _floor_truth import plane_error

    r = real[name]
    res = r["res"]
    assert int(res.result.classes.floor_index) >= 0 and res.up_source == P.UP_FROM_FLOOR  # found without a prior
    assert res.status == P.OK and res.num_voxels < res.num_points
    floor = res.result.classes.floor
    c = np.asarray(floor.coefficients())
    xyz = np.asarray(P.depth_to_points(jnp.asarray(r["depth"]), r["intr"])[0])[r["mask"]]
    ang, off_origin = plane_error(c, r["truth"])
    _, off_centroid = plane_error(c, r["truth"], point=xyz.mean(0))
    assert ang < 1.0 and off_centroid < 0.015
    # at the camera: office1's floor is only seen 3-5 m away, where the truth itself moves 2-4 cm (see
    # experiments/_floor_truth.py); everywhere else the 1.5 cm target holds at the origin too
    assert off_origin < (0.03 if name == "office1" else 0.015)
    labels = [p["label"] for p in P.describe(*res.result)]
    assert labels.count("floor") == 1


def test_five_people_floor_vs_pcl_ground_plane(real):
    from _floor_truth import plane_error

    c = np.asarray(real["five_people"]["res"].result.classes.floor.coefficients())
    ang, off = plane_error(c, PCL_FIVE_PEOPLE)
    assert ang < 2.0 and off < 0.03


def test_floor_mask_agrees_with_truth(real):
    from _floor_truth import score_mask

    for name in ("five_people", "frame_20121214T142255.814212"):
        r = real[name]
        floor = r["res"].result.classes.floor
        mask = jax.jit(P.floor_mask)(jnp.asarray(r["depth"]), r["intr"], floor)
        s = score_mask(np.asarray(mask), r["mask"], r["depth"])
        assert s["iou"] > 0.85, (name, s)
    bad = P.floor_mask(jnp.asarray(real["office1"]["depth"]), real["office1"]["intr"],
                       Plane(jnp.zeros(3), jnp.zeros(())))
    assert not np.asarray(bad).any()


def test_cli_json_on_sac_plane_test(shared_data, capsys):
    from floorjax.cli import main

    rc = main(["planes", str(shared_data / "pcl" / "sac_plane_test.pcd"), "--voxel", "0", "--max-planes", "1",
               "--distance", "0.03", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"points", "voxels", "planes", "floor_found", "status", "up", "up_source"}
    assert out["points"] == 3283
    (pl,) = out["planes"]
    # the fallbacks are in the JSON: no floor <-> NO_FLOOR, and then up is the image's (UP_ASSUMED)
    assert out["floor_found"] == (pl["label"] == "floor") == ("NO_FLOOR" not in out["status"])
    assert (out["up_source"] == "image") == ("UP_ASSUMED" in out["status"]) == (not out["floor_found"])
    assert set(pl) == {"label", "coefficients", "inliers"} and pl["inliers"] > 2000
    a, b, c, d = pl["coefficients"]
    assert abs(np.linalg.norm([a, b, c]) - 1) < 1e-5
    np.testing.assert_allclose([a / d, b / d, c / d], [-0.8964, -0.5868, -1.208], atol=0.1)


def test_cli_bad_input(tmp_path, capsys):
    from floorjax.cli import main

    assert main(["planes", str(tmp_path / "missing.pcd")]) == 2
    assert main(["planes"]) == 2
    (tmp_path / "x.txt").write_text("nothing")
    assert main(["planes", str(tmp_path / "x.txt")]) == 2
    err = capsys.readouterr().err
    assert "missing.pcd" in err and "--rgb" in err
