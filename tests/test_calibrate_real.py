"""Issue 18: calibrating a real camera from RGB-D frames (:mod:`floorjax.calibrate.rgbd`, ``floorjax calibrate``).

Real frames (``../shared/data``, all 13 with a visible floor) against two independent references, both at the
issue's target (height 1 cm, pitch / roll 0.3 deg):

* ``label_free`` (the headline): the full pipeline (floor found without labels on the whole image, default
  ``FloorConfig``) against the **frozen truth planes** of ``tests/data/truth`` (``experiments/_floor_truth.py``
  ``load_truth``: a numpy TLS fit of the truth's floor pixels, made once; no floorjax RANSAC). Frames that miss
  are strict xfails with their measured error, so a change either way shows. The default's one tuned setting
  (the Cauchy scale) is chosen leave-one-dataset-out in ``experiments/calibrate_real.py``; the figures here are
  the in-sample (shipped) default.
* ``region``: the same solve on hand-picked floor boxes' pixels only, against a plain numpy SVD of the boxes
  (``tests/_calibrate_floor_regions.py``): the cost, weighting and solver against plain least squares.

The uncertainty (tile-clustered sandwich) is checked for calibration: most errors within 2 std, and the old
independent-residual Jacobian std is shown to be far too small. Synthetic frames (exact truth), the status flags
and the chessboard routes, and the CLI on a real frame.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import _calibrate_floor_regions as R
import _rgbd_synth as S
from floorjax.calibrate import rgbd as CR
from floorjax.core.camera import RGBDFrame
from floorjax.synth import CameraExtrinsics  # noqa: F401  (truth of the synthetic frames, via _rgbd_synth)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

H_TOL, ANG_TOL = 0.01, 0.3

#: truth frames (dataset/frame) the label-free default misses, with the measured error (this checkout)
LABEL_FREE_MISSES: dict[str, str] = {}
#: region-solve misses against the hand-box SVD
REGION_MISSES: dict[str, str] = {}
#: reference boxes that lose more than 5 % of their pixels to the trim are not clean enough for the region check
CLEAN_TRIM = 0.05
TRUTH_FRAMES = ("pcl_seq/frame_20121214T142255.814212", "pcl_seq/frame_20121214T142256.068683",
                "pcl_seq/frame_20121214T142256.332395", "five_people/five_people", "office1/office1", "home/1",
                "home/2", "home/3", "home/4", "home/5", "tum_fr2_desk/1", "tum_fr2_desk/2",
                "nyu_basement/basement")


def _hpr3(cal):
    return np.array([cal.result.params.to_dict()[k] for k in ("height_m", "pitch_deg", "roll_deg")])


@pytest.fixture(scope="module")
def truth_real(shared_data):
    from _floor_truth import load_truth

    from floorjax.io import real_rgbd_frames

    out = {}
    for f in real_rgbd_frames(shared_data):
        name = f"{f.dataset}/{f.name}"
        t = load_truth(f.dataset, f.name)
        cal, fp = CR.calibrate_frames(jax.random.key(0), [f.frame])
        out[name] = dict(ref=np.array(R.hpr(t.plane[:3], t.plane[3])), free=_hpr3(cal), cal=cal, fp=fp,
                         depth=np.asarray(f.frame.depth), intr=f.frame.intrinsics)
    return out


def _truth_name(name: str) -> str:
    """The truth frame of a region-reference frame (the same files, the same loader conventions)."""
    if name.startswith("pcl_"):
        return next(n for n in TRUTH_FRAMES if n.endswith(name[4:]))
    if name.startswith("home"):
        return f"home/{name[4:]}"
    if name.startswith("desk"):
        return f"tum_fr2_desk/{name[4:]}"
    return f"{name}/{name}"


@pytest.fixture(scope="module")
def real(shared_data, truth_real):
    out = {}
    cfg = CR.FloorConfig()
    for name in R.FRAMES:
        t = truth_real[_truth_name(name)]  # the frame's candidates, computed once
        fp = t["fp"]
        mask = R.region_mask(name, t["depth"].shape)
        n, d, k, trim = R.svd_floor(t["depth"], t["intr"], mask)
        ref = np.array(R.hpr(n, d))
        s = cfg.stride
        sub = jnp.asarray(mask[::s, ::s].reshape(1, -1)) & fp.valid
        reg = CR._solve_jit(fp._replace(valid=sub), cfg=cfg)
        out[name] = dict(ref=ref, trim=trim, region=_hpr3(reg))
    return out


def _within(err):
    return abs(err[0]) < H_TOL and abs(err[1]) < ANG_TOL and abs(err[2]) < ANG_TOL


def _cases(misses, names):
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=f"measured miss: {misses[n]}"))
            if n in misses else n for n in names]


def test_truth_frames_are_all_there(truth_real, shared_data):
    assert tuple(truth_real) == TRUTH_FRAMES
    # the region frames are the truth frames, read by the region module's own loader
    for name in ("home4", "desk1", "pcl_332395"):
        fr, _ = R.load(name, shared_data)
        t = truth_real[_truth_name(name)]
        np.testing.assert_array_equal(np.asarray(fr.depth), t["depth"])
        assert float(fr.intrinsics.fx) == float(t["intr"].fx)


@pytest.mark.parametrize("name", _cases(LABEL_FREE_MISSES, TRUTH_FRAMES))
def test_label_free_matches_truth_plane(truth_real, name):
    r = truth_real[name]
    err = r["free"] - r["ref"]
    assert _within(err), err
    assert set(CR.STATUS.names(r["cal"].status)) <= {"POORLY_CONSTRAINED"}, CR.STATUS.names(r["cal"].status)


def test_uncertainty_is_calibrated(truth_real):
    # the sandwich std covers the error vs the truth about as a 2-sigma interval should (95 %; 39 checks, so
    # anything from ~85 % is consistent), where the independent-residual Jacobian std covers only a few
    inside, inside_iid = [], []
    for r in truth_real.values():
        err = np.abs(r["free"] - r["ref"])
        std = np.asarray(r["cal"].std, np.float64)
        iid = np.asarray(r["cal"].std_iid, np.float64)
        std[1:], iid[1:] = np.degrees(std[1:]), np.degrees(iid[1:])
        assert np.all(np.isfinite(std)) and std[0] < 0.02 and std[1:].max() < 0.5, std
        inside += list(err < 2 * std)
        inside_iid += list(err < 2 * iid)
    assert np.mean(inside) >= 0.85, np.mean(inside)
    assert np.mean(inside_iid) < 0.6, np.mean(inside_iid)


def test_references_are_clean_enough(real):
    # the reference itself: most boxes lose almost nothing to the trim (a box on an object would lose a lot)
    trims = {n: r["trim"] for n, r in real.items()}
    assert sum(t < CLEAN_TRIM for t in trims.values()) >= 8, trims
    assert all(r["ref"][0] > 0.5 for r in real.values())  # heights of a hand-held / robot Kinect


@pytest.mark.parametrize("name", _cases(REGION_MISSES, tuple(R.FRAMES)))
def test_region_solve_matches_svd_reference(real, name):
    r = real[name]
    if r["trim"] >= CLEAN_TRIM:
        pytest.skip(f"reference boxes trimmed {r['trim']:.0%}")
    err = r["region"] - r["ref"]
    assert _within(err), err


# --------------------------------------------------------------------------------------------- synthetic truth
def _synth_frames(pitch=S.PITCH_DEG, roll=0.0, n=2):
    poses = S.path_poses(n, 3)
    fs = [S.frame(tuple(float(v) for v in p), pitch, roll, seed=i) for i, p in enumerate(poses)]
    return [RGBDFrame(f.rgb, f.depth, S.intrinsics()) for f in fs]


def test_synthetic_frames_recover_truth():
    frames = _synth_frames(roll=3.0)
    cal, fp = CR.calibrate_frames(jax.random.key(1), frames)
    d = cal.result.params.to_dict()
    assert bool(cal.result.converged)
    assert abs(d["height_m"] - S.HEIGHT_M) < H_TOL
    assert abs(d["pitch_deg"] - S.PITCH_DEG) < ANG_TOL and abs(d["roll_deg"] - 3.0) < ANG_TOL, d
    # the Jacobian sigma is consistent with the error (not orders of magnitude too small or large)
    assert 1e-5 < float(cal.std[0]) < 0.01


def test_status_no_floor_and_too_few_points():
    f = _synth_frames(n=1)[0]
    empty = RGBDFrame(f.rgb, jnp.full_like(f.depth, jnp.nan), f.intrinsics)
    cal, _ = CR.calibrate_frames(jax.random.key(0), [empty])
    assert CR.STATUS.names(cal.status) == ("NO_FLOOR",) and not bool(cal.result.converged)
    assert np.all(np.isfinite(np.asarray(cal.std)))
    # too small / too far: the same compiled solve, thresholds applied to the rendered frame's floor
    cal, fp = CR.calibrate_frames(jax.random.key(0), [f])
    assert CR.STATUS.names(cal.status) == ()
    few = fp._replace(valid=fp.valid & (jnp.cumsum(fp.valid, axis=1) <= 100))  # 100 floor points
    assert "FLOOR_TOO_SMALL" in CR.STATUS.names(CR._solve_jit(few, cfg=CR.FloorConfig()).status)


def test_frames_disagree_is_flagged():
    a = _synth_frames(pitch=20.0, n=1)[0]
    b = _synth_frames(pitch=26.0, n=1)[0]
    cal, _ = CR.calibrate_frames(jax.random.key(0), [a, b])
    assert "FRAMES_DISAGREE" in CR.STATUS.names(cal.status)
    per = np.degrees(np.asarray(cal.per_frame.params.pitch))
    assert abs(per[0] - 20.0) < ANG_TOL and abs(per[1] - 26.0) < ANG_TOL, per


def test_bad_frames_raise():
    f = _synth_frames(n=1)[0]
    with pytest.raises(ValueError, match="frames"):
        CR.calibrate_frames(jax.random.key(0), [])
    other = RGBDFrame(f.rgb, f.depth, f.intrinsics._replace(fx=f.intrinsics.fx + 10)) if hasattr(
        f.intrinsics, "_replace") else None
    if other is not None:
        with pytest.raises(ValueError, match="intrinsics"):
            CR.calibrate_frames(jax.random.key(0), [f, other])


def test_board_routes_report_both():
    from floorjax.cli.cmd_calibrate import _board_routes

    f = S.frame(S.start_pose())
    fr = RGBDFrame(f.rgb, f.depth, S.intrinsics())
    cols, rows = (v + 1 for v in S.scene().chessboard.pattern_size)
    out = _board_routes([("synth", fr, "synthetic")], f"{cols}x{rows}", S.SQUARE_M)
    assert out["found"] and out["depth"]["ok"] and out["pnp"]["ok"]
    for route, tol_h, tol_a in (("depth", 0.01, 1.0), ("pnp", 0.015, 1.5)):  # test_floorcal's measured bounds
        r = out[route]
        assert abs(r["height_m"] - S.HEIGHT_M) < tol_h and abs(r["pitch_deg"] - S.PITCH_DEG) < tol_a, (route, r)


def test_cli_on_a_real_frame(shared_data, capsys):
    from floorjax.cli import main

    rgb = shared_data / "rgbd" / "home" / "color" / "4.png"
    dep = shared_data / "rgbd" / "home" / "depth" / "4.pgm"
    rc = main(["calibrate", "--rgb", str(rgb), "--depth", str(dep), "--intrinsics", "518,519,325.5,253.5", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["converged"] and out["status"] == []
    for k in ("height_m", "pitch_deg", "roll_deg", "cost", "iterations", "converged", "height_std_m",
              "pitch_std_deg", "roll_std_deg", "frames"):
        assert k in out
    n, d, _, _ = R.svd_floor(*(lambda fr: (np.asarray(fr.depth), fr.intrinsics))(R.load("home4", shared_data)[0]),
                             R.region_mask("home4"))
    assert abs(out["height_m"] - R.hpr(n, d)[0]) < H_TOL
    assert main(["calibrate", "--frames", "0", "--rgb", str(rgb), "--depth", str(dep), "--intrinsics",
                 "518,519,325.5,253.5"]) == 2
