"""Fallbacks a stage takes are visible in its result (a status flag) and in the CLI's JSON (issue 16): each test
triggers one fallback and checks the flag or key. Small inputs, few compilations."""

from __future__ import annotations

import gzip
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.cli import main


def _json(argv, capsys, rc=0) -> dict:
    capsys.readouterr()
    got = main(argv)
    out, err = capsys.readouterr()
    assert got == rc, err
    return json.loads(out)


# ------------------------------------------------------------------------- 1. localize: what the log reader left out
def test_localize_json_counts_skipped_odom_lines_and_dropped_scans(shared_data, tmp_path, capsys, monkeypatch):
    # the first 40 scans of a real log with one malformed ODOM line after the first scan
    lines, scans = [], 0
    with gzip.open(shared_data / "carmen" / "intel-corrected.log.gz", "rt") as f:
        for line in f:
            if line.startswith("FLASER"):
                scans += 1
                if scans > 40:
                    break
            lines.append(line)
            if line.startswith("FLASER") and scans == 1:
                lines.append("ODOM 1.0 2.0\n")  # too few fields: skipped by the reader, counted
    log = tmp_path / "short.log"
    log.write_text("".join(lines))
    from floorjax.io import read_carmen

    assert read_carmen(log).odom_skipped == 1
    # a bag reader's dropped scans (outside the odometry's time span) reach the JSON the same way
    import floorjax.cli._common as common

    real = common.load_scans_args
    monkeypatch.setattr(common, "load_scans_args", lambda p, a: real(p, a)._replace(scans_dropped=3))
    out = _json(["localize", str(log), "--particles", "20", "--updates", "2", "--json"], capsys)
    assert out["odom_skipped"] == 1 and out["scans_dropped"] == 3


# ---------------------------------------------------------------------- 2. calibrate: few structure points, solver
def test_calibrate_json_says_few_structure_points(tmp_path, capsys):
    # a camera looking steeply down sees no walls: the map stage has no structure points to align
    seq = tmp_path / "seq"
    _json(["synth", str(seq), "--scene", "room", "--frames", "2", "--seed", "0", "--size", "80x60",
           "--camera-height", "0.6", "--pitch", "65", "--json"], capsys)
    capsys.readouterr()
    rc = main(["calibrate", str(seq), "--cost", "map", "--json", "--stride", "1"])
    out, err = capsys.readouterr()
    m = json.loads(out)
    assert rc == (0 if m["converged"] else 1) and m["solver"].startswith("successful" if rc == 0 else "")
    from floorjax.cli.cmd_calibrate import MIN_STRUCTURE_POINTS

    assert m["structure_points"] < MIN_STRUCTURE_POINTS
    assert m["few_structure_points"] is True and "structure points" in err  # stderr keeps its warning


# -------------------------------------------------------------------------- 3. pcam: images skipped inside a folder
def test_pcam_json_lists_skipped_images(tmp_path, capsys):
    import cv2

    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(folder / "a_rgb.png"), rng.integers(0, 255, (30, 40, 3), dtype=np.uint8))
    cv2.imwrite(str(folder / "b_depth.png"), rng.integers(0, 65535, (30, 40), dtype=np.uint16))  # not colour
    out = _json(["pcam", str(folder), "--size", "30x40", "--grid", "6x4", "--json"], capsys)
    assert [f["path"] for f in out["frames"]] == [str(folder / "a_rgb.png")]
    assert len(out["skipped"]) == 1
    s = out["skipped"][0]
    assert s["path"] == str(folder / "b_depth.png") and "not a colour image" in s["reason"] and s["error"] is False
    (folder / "c_broken.png").write_bytes(b"not an image")  # unreadable: an error (exit 1), listed too
    out = _json(["pcam", str(folder), "--size", "30x40", "--grid", "6x4", "--json"], capsys, rc=1)
    assert [(s["path"].rsplit("/", 1)[-1], s["error"]) for s in out["skipped"]] == [("b_depth.png", False),
                                                                                    ("c_broken.png", True)]


# ------------------------------------------------------------------ 4. sweep: over the memory budget, memory source
class _Cfg(eqx.Module):
    threshold: jax.Array = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=0.5)


def _evaluate(frame, cfg):
    return {"frac": jnp.mean(frame["img"] > cfg.threshold)}


def _sweep(**kw):
    from floorjax import sweep

    frames = {"img": np.random.default_rng(0).random((4, 6, 6), dtype=np.float32)}
    return sweep.run_sweep(sweep.Stage("frac", _Cfg(), evaluate=_evaluate), frames, {"threshold": [0.2, 0.6]},
                           vmap_block=(2, 2), frames_per_chunk=4, progress=False, **kw)


def test_sweep_stats_record_over_budget_and_memory_source(monkeypatch):
    ok = _sweep()
    assert ok.stats["over_memory_budget"] is False and ok.stats["memory_source"] == "backend"
    with pytest.warns(UserWarning, match="over the memory budget"):
        over = _sweep(memory_budget=100)
    assert over.stats["over_memory_budget"] is True
    assert over.table.rows == ok.table.rows  # the fallback runs the same sweep
    # a backend that does not report memory: sizes estimated from the arrays, and the stats say so
    monkeypatch.setattr(jax.stages.Compiled, "memory_analysis", lambda self: None)
    est = _sweep(memory_budget=10**6)
    assert est.stats["memory_source"] == "estimate" and est.table.rows == ok.table.rows


# ------------------------------------------------------------------------- 5. k-means++ seeding falls back to weights
def test_kmeans_flags_seeding_by_weight():
    from floorjax.colour import kmeans as K

    cfg = K.KMeansConfig(k=3)
    fn = jax.jit(K.cluster)
    same = jnp.tile(jnp.array([[10.0, 20.0, 30.0]]), (16, 1))
    two = jnp.concatenate([same[:8], same[:8] + 5.0])  # two distinct colours for three seeds
    spread = jax.random.normal(jax.random.key(1), (16, 3))
    w = jnp.ones(16)
    assert int(fn(jax.random.key(0), same, w, cfg).status) == K.SEEDS_BY_WEIGHT
    assert int(fn(jax.random.key(0), two, w, cfg).status) == K.SEEDS_BY_WEIGHT
    assert int(fn(jax.random.key(0), spread, w, cfg).status) == K.OK
    # the seeds themselves are unchanged by the flag's bookkeeping
    c, _ = K.seed_plusplus(jax.random.key(2), spread, w, 3)
    np.testing.assert_array_equal(np.asarray(c), np.asarray(K.kmeans_plusplus(jax.random.key(2), spread, w, 3)))


def test_segment_status_names_the_kmeans_fallback():
    # the path segment_frame takes: fit_sampled's k-means status, then the segment status (the end-to-end frame
    # with one floor colour is tests/test_segment.py::test_degenerate_frames_flags_and_no_nan)
    from floorjax.colour import gaussians as G
    from floorjax.colour import kmeans as K
    from floorjax.colour import segment as S

    pts = jnp.tile(jnp.array([[50.0, 128.0, 128.0]]), (64, 1))
    fit = jax.jit(G.fit_sampled, static_argnames="samples")(jax.random.key(0), pts, jnp.ones(64), K.KMeansConfig(k=3),
                                                            samples=32)
    assert int(fit.kmeans.status) == K.SEEDS_BY_WEIGHT
    cfg = S.SegmentConfig()
    status = S._status(jnp.asarray(True), jnp.int32(10**6), jnp.asarray(True),
                       _ok_roi(), cfg, fit.kmeans.status)
    assert S.STATUS.names(status) == ("KMEANS_SEEDS_BY_WEIGHT",)


def _ok_roi():
    from floorjax.colour.roi import ROI_OK

    class _R:
        status = jnp.int32(ROI_OK)

    return _R()


# ------------------------------------------------------------------------------ 6. ground frame: x from image up
def test_ground_frame_status_names_its_fallbacks():
    from floorjax.core.geometry import Plane
    from floorjax.core.mount import (
        DEGENERATE_PLANE,
        GROUND_STATUS,
        X_FROM_IMAGE_UP,
        ground_frame,
    )

    fn = jax.jit(ground_frame)
    tilted = fn(Plane(jnp.array([0.0, -0.9, -0.4359]), jnp.array(0.5)))
    down = fn(Plane(jnp.array([0.0, 0.0, -1.0]), jnp.array(0.5)))  # camera looking straight down
    bad = fn(Plane(jnp.zeros(3), jnp.zeros(())))
    assert int(tilted.status) == 0 and bool(tilted.ok)
    assert int(down.status) == X_FROM_IMAGE_UP and bool(down.ok)
    # the fallback x axis is the image up (-y camera) projected on the floor
    np.testing.assert_allclose(np.asarray(down.rotation[0]), [0.0, -1.0, 0.0], atol=1e-6)
    assert int(bad.status) == DEGENERATE_PLANE and not bool(bad.ok)
    assert GROUND_STATUS.to_json(bad.status) == ["DEGENERATE_PLANE"]
