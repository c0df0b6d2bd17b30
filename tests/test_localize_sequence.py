"""``floorjax localize FOLDER``: the RGB-D ground-edge pipeline on a folder written by ``synth.write_sequence``.

One tiny sequence (160x120, 8 frames, the shared test room with its 12 cm chessboard ahead of the start, camera
vibrating a little), written once per module; every CLI run has the same shapes, so the pipeline compiles once.
"""

from __future__ import annotations

import json
import shutil

import _rgbd_synth as S
import jax
import numpy as np
import pytest
from helpers import assert_close

from floorjax import synth
from floorjax.cli import main
from floorjax.core.odometry import increments
from floorjax.core.pose import Pose2
from floorjax.io import read_tum_trajectory
from floorjax.localize.sequence import floor_calibration

T = 8
# the CARMEN path's JSON keys (floorjax/cli/cmd_localize.py docstring)
KEYS = {"ate_rmse_m", "max_error_m", "final_error_m", "final_heading_error_deg", "final_spread_m", "converged",
        "updates", "particles", "within_0_5m", "lost", "localized_fraction", "false_confidence", "odometry", "split",
        "calibration", "ground_frame_status"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    seq = synth.make_sequence(jax.random.key(3), S.scene(), T, intrinsics=S.intrinsics(), extrinsics=S.extrinsics(),
                              step_m=0.12, jitter=synth.ExtrinsicsJitter(pitch_deg=1.0, roll_deg=0.5))
    out = tmp_path_factory.mktemp("seq")
    synth.write_sequence(out, seq, labels=False)
    return out, seq


def _localize(capsys, *argv):
    rc = main(["localize", *map(str, argv), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return json.loads(captured.out), captured.err


def test_folder_tracks_with_the_chessboard_calibration(folder, tmp_path, capsys):
    out, seq = folder
    back = synth.read_sequence(out)
    # odometry increments recomputed from the folder's dead-reckoned poses equal the generator's increments
    assert_close(increments(Pose2(back.odometry)).xyt, seq.odometry.increments.xyt, atol=2e-5)
    # the floor comes from the chessboard of frame 0 and agrees with the recorded plane
    calib, source, kind = floor_calibration(back)
    assert source.startswith("chessboard") and kind == "chessboard", source
    n_true = back.floor_planes[0, :3]
    angle = np.degrees(np.arccos(min(1.0, abs(float(np.dot(np.asarray(calib.plane.normal), n_true))))))
    assert angle < 1.5 and abs(float(calib.plane.offset) - back.floor_planes[0, 3]) < 0.03, (angle, calib.plane)

    traj = tmp_path / "est.txt"
    res, err = _localize(capsys, out, "--particles", 2000, "--init", "track", "--seed", 1, "--trajectory", traj)
    assert set(res) == KEYS
    assert res["updates"] == T and res["particles"] == 2000 and res["calibration"] == "chessboard"
    assert res["ate_rmse_m"] < 0.3 and res["final_error_m"] < 0.3, res
    assert res["max_error_m"] >= res["ate_rmse_m"] and res["final_spread_m"] < 0.5
    assert "warning" not in err
    # the trajectory: one TUM row per frame, at the folder's timestamps, ending where the JSON says
    tr = read_tum_trajectory(traj)
    xyt = np.asarray(tr.xyt(), np.float64)
    assert xyt.shape == (T, 3)
    assert_close(np.asarray(tr.timestamps, np.float64), back.timestamps, atol=1e-6)
    assert abs(np.hypot(*(xyt[-1, :2] - back.poses[-1, :2])) - res["final_error_m"]) < 1e-4


def test_folder_without_chessboard_uses_the_recorded_plane(folder, tmp_path, capsys):
    out, _ = folder
    plain = tmp_path / "plain"
    shutil.copytree(out, plain)
    meta = json.loads((plain / "meta.json").read_text())
    del meta["files"]["chessboard"]
    (plain / "meta.json").write_text(json.dumps(meta))
    (plain / "chessboard.json").unlink()
    back = synth.read_sequence(plain)
    assert back.chessboard is None
    calib, source, kind = floor_calibration(back)
    assert source.startswith("recorded") and kind == "recorded"
    with pytest.raises(ValueError, match="require_calibration"):  # the fallback is refused when asked
        floor_calibration(back, require_calibration=True)
    assert_close(calib.plane.coefficients(), back.floor_planes[0], atol=1e-6)
    # same shapes as the first test's run: no new compilation
    res, _ = _localize(capsys, plain, "--particles", 2000, "--init", "track", "--start", 0, "--updates", T)
    assert set(res) == KEYS and res["ate_rmse_m"] < 0.3 and res["calibration"] == "recorded", res
    # the fallback is refused when the user asks for a calibration
    assert main(["localize", str(plain), "--require-calibration", "--json"]) == 2


def test_folder_bad_options(folder):
    out, _ = folder
    assert main(["localize", str(out), "--updates", "0"]) == 2
    assert main(["localize", str(out), "--start", str(T)]) == 2
    assert main(["localize", str(out), "--map", str(out / "map.yaml")]) == 2
    assert main(["localize", str(out), "--particles", "0"]) == 2
