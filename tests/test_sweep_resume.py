"""Resume cannot mix two sweeps: between a kill and ``resume=True``, change a base-config leaf (traced or static),
a params leaf, or one frame's bytes -> refused with a message naming the change, and nothing on disk changes
(the table, its parts and its fingerprint keep their bytes). Tiny stages (test_sweep's), a few seconds."""

from __future__ import annotations

import sys
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax import sweep
from floorjax.sweep.fingerprint import differences, frame_hash, make_fingerprint

sys.path.insert(0, str(Path(__file__).parent))
import test_sweep as T  # noqa: E402

KW = dict(configs_per_chunk=4, frames_per_chunk=4, vmap_block=(2, 2), progress=False)
GRID = {"threshold": [0.2, 0.45, 0.7], "gain": [1.0, 1.5]}


def _snapshot(out: Path) -> dict:
    """Every file of the sweep's output (table, fingerprint, parts) by name -> bytes."""
    files = [out, out.parent / f".{out.name}.sweep.json", *sorted((out.parent / f".{out.name}.parts").glob("*"))]
    return {p.name: p.read_bytes() for p in files if p.is_file()}


def _killed(tmp_path, stage, frames, grid=GRID):
    out = tmp_path / "t.csv"
    with pytest.raises(T._Kill):
        sweep.run_sweep(stage, T._killing(frames, after=9), grid, out=out, **KW)
    snap = _snapshot(out)
    assert any(n.startswith("part-") for n in snap), "the killed run journalled chunks"
    assert any(n.startswith("hashes-") for n in snap), "and the content hashes of their frames"
    return out, snap


def _thr(**kw):
    return sweep.Stage("threshold", T.ThresholdConfig(**kw), evaluate=T.threshold_evaluate,
                       choices={"mode": ("gt", "lt")})


@pytest.mark.parametrize("change, expect", [
    (dict(gain=2.0), r"config\.gain: float32\[\] 1\.0 -> float32\[\] 2\.0"),  # a traced leaf, not swept
    (dict(mode="lt"), r"config\.mode \(static\): 'gt' -> 'lt'"),
    (dict(pool=2), r"config\.pool \(static\): 1 -> 2"),
], ids=["traced-leaf", "static-leaf", "static-int-leaf"])
def test_changed_base_config_leaf_is_refused_and_nothing_is_lost(tmp_path, change, expect):
    frames = T.tiny_frames(n=12)
    grid = {"threshold": [0.2, 0.45, 0.7]}  # gain, mode and pool come from the base config
    out, snap = _killed(tmp_path, _thr(), frames, grid)
    with pytest.raises(ValueError, match=r"another sweep.*" + expect):
        sweep.run_sweep(_thr(**change), frames, grid, out=out, resume=True, **KW)
    assert _snapshot(out) == snap
    # the unchanged sweep still resumes to the uninterrupted table
    sweep.run_sweep(_thr(), frames, grid, out=out, resume=True, **KW)
    ref = sweep.run_sweep(_thr(), frames, grid, out=tmp_path / "ref.csv", **KW)
    assert out.read_bytes() == (tmp_path / "ref.csv").read_bytes()
    assert len(ref.table) == 3 * 12 * 4


def test_changed_frame_bytes_are_refused_and_nothing_is_lost(tmp_path):
    frames = T.tiny_frames(n=12)
    out, snap = _killed(tmp_path, T.threshold_stage(), frames)
    edited = {k: v.copy() for k, v in frames.items()}
    edited["img"][1, 3, 3] += 0.25  # one pixel of frame 1 (journalled before the kill)
    with pytest.raises(ValueError, match=r"another sweep.*frame '000001' content: sha256 [0-9a-f]{12} -> "
                                         r"[0-9a-f]{12}"):
        sweep.run_sweep(T.threshold_stage(), edited, GRID, out=out, resume=True, **KW)
    assert _snapshot(out) == snap
    # a frame the killed run never reached may change: its rows were never written
    late = {k: v.copy() for k, v in frames.items()}
    late["img"][11] += 0.01
    sweep.run_sweep(T.threshold_stage(), late, GRID, out=out, resume=True, **KW)
    ref = sweep.run_sweep(T.threshold_stage(), late, GRID, out=tmp_path / "ref.csv", **KW)
    assert out.read_bytes() == (tmp_path / "ref.csv").read_bytes()
    assert len(ref.table) == 6 * 12 * 4


def test_completed_table_is_guarded_too(tmp_path):
    """After a finished sweep (parts removed), the fingerprint beside the table still guards it."""
    frames = T.tiny_frames(n=5)
    out = tmp_path / "t.csv"
    sweep.run_sweep(T.threshold_stage(), frames, GRID, out=out, **KW)
    snap = _snapshot(out)
    edited = {k: v.copy() for k, v in frames.items()}
    edited["truth"][4] = ~edited["truth"][4]
    with pytest.raises(ValueError, match="frame '000004' content"):
        sweep.run_sweep(T.threshold_stage(), edited, GRID, out=out, resume=True, **KW)
    ids = [f"f{i}" for i in range(5)]
    with pytest.raises(ValueError, match="frames: the frame ids differ"):
        sweep.run_sweep(T.threshold_stage(), sweep.Dataset.from_arrays(frames, ids), GRID, out=out, resume=True,
                        **KW)
    other = sweep.Stage("threshold", T.ThresholdConfig(), evaluate=lambda f, c: T.threshold_evaluate(f, c))
    with pytest.raises(ValueError, match="stage evaluate: .*threshold_evaluate.* -> .*<lambda>"):
        sweep.run_sweep(other, frames, GRID, out=out, resume=True, **KW)
    assert _snapshot(out) == snap
    again = sweep.run_sweep(T.threshold_stage(), frames, GRID, out=out, resume=True, **KW)
    assert again.stats["chunks_computed"] == 0 and _snapshot(out) == snap


class _P(eqx.Module):
    scale: jnp.ndarray = eqx.field(converter=jnp.asarray, default=1.0)
    table: jnp.ndarray = eqx.field(converter=jnp.asarray, default=(0.0,) * 40)


def _p_eval(frame, cfg, params):
    return {"m": jnp.mean(frame["img"] * params.scale + params.table[0]) > cfg.threshold}


def test_params_leaves_and_large_arrays_are_fingerprinted():
    frames_ids = ["a", "b"]
    grid = sweep.make_grid(T.ThresholdConfig(), {"threshold": [0.1]})
    cfg_text = [("0.1",)]
    st = lambda p: sweep.Stage("p", T.ThresholdConfig(), evaluate=_p_eval, params=p)  # noqa: E731
    a = make_fingerprint(st(_P()), grid, cfg_text, frames_ids, key_meta={}, settings={})
    b = make_fingerprint(st(_P(scale=2.0)), grid, cfg_text, frames_ids, key_meta={}, settings={})
    big = np.zeros(40, np.float32)
    big[17] = 1e-6
    c = make_fingerprint(st(_P(table=big)), grid, cfg_text, frames_ids, key_meta={}, settings={})
    assert differences(a, a) == []
    assert differences(a, b) == ["params.scale: float32[] 1.0 -> float32[] 2.0"]
    (d,) = differences(a, c)
    assert d.startswith("params.table: float32[40] sha256:")
    # content hashes see dtype and shape, not just bytes
    x = np.zeros((2, 2), np.float32)
    assert frame_hash({"x": x}) != frame_hash({"x": x.reshape(4)}) != frame_hash({"x": x.view(np.int32)})
