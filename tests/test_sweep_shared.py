"""The engine's shared path (``Stage.shared``: the region fill once per frame and subgroup of configs that differ
only in cheap keys, then one comparison per config): the same tables as the per-config path, uneven subgroups and
chunk padding, the stats, and a resume across the two paths refused with a clear reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from floorjax import sweep
from floorjax.pcam import detector as pcam
from floorjax.sweep import stages

BASE = pcam.PcamConfig(size=(20, 30), grid=(5, 3), subcols=3, agree_threshold=20.0)


def _frames(n=5, h=40, w=60, seed=3):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = np.full((h, w, 3), 120, np.uint8)
        rgb[h // 2:] = rng.integers(95, 145, (h - h // 2, w, 3))  # a floor-ish bottom half
        rgb[h // 2: h // 2 + 6, 10 * i: 10 * i + 15] = 250  # an obstacle moving right
        rgb[h - 8:, 40 - 5 * i:] = (90, 130, 90)  # a tinted patch
        floor = np.zeros((h, w), bool)
        floor[h // 2:] = True
        floor[h // 2: h // 2 + 6, 10 * i: 10 * i + 15] = False
        out.append(stages.pcam_frame(rgb, floor, np.ones((h, w), np.float32)))
    return sweep.Dataset([f"f{i}" for i in range(n)], lambda i, out=out: out[i])


# three chroma weights with 3, 1 and 2 thresholds: uneven subgroups (padded to 3)
POINTS = ([{"chroma_weight": 0.0, "threshold": t} for t in (15.0, 40.0, 90.0)] + [{"chroma_weight": 2.0, "threshold": 60.0}]
          + [{"chroma_weight": 6.0, "threshold": t} for t in (25.0, 70.0)])


def _per_config(stage):
    return dataclasses.replace(stage, shared=None, shared_step=None, shared_evaluate=None)


@pytest.mark.parametrize("sequential", [True, False])
def test_shared_path_gives_the_per_config_table(tmp_path, sequential):
    stage = stages.pcam_stage(BASE, sequential=sequential)
    ds = _frames()
    kw = {"vmap_block": (2, 2), "progress": False, "frames_per_chunk": 3}
    a = sweep.run_sweep(stage, ds, POINTS, out=tmp_path / "shared.csv", **kw)
    b = sweep.run_sweep(_per_config(stage), ds, POINTS, out=tmp_path / "plain.csv", **kw)
    assert a.stats["shared_block"] == [3] and b.stats["shared_block"] == [0]
    fa, fb = a.table.column("value"), b.table.column("value")
    assert a.table.columns == b.table.columns and len(fa) == len(fb) == 6 * 5 * len(stages.PCAM_METRICS)
    np.testing.assert_array_equal(np.asarray(fa, float), np.asarray(fb, float))
    assert (tmp_path / "shared.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
    ff = np.asarray(a.table.where(metric="floor_fraction").column("value"), float)
    assert ff.min() < 0.7 and len(np.unique(ff)) > 3  # the thresholds matter on these frames
    if not sequential:
        return
    # more chunks (one subgroup per chunk: the last one padded by a whole subgroup), the same table
    c = sweep.run_sweep(stage, ds, POINTS, out=tmp_path / "chunked.csv", configs_per_chunk=1, **kw)
    assert c.stats["chunks_computed"] > a.stats["chunks_computed"]
    assert (tmp_path / "chunked.csv").read_bytes() == (tmp_path / "shared.csv").read_bytes()


def test_shared_path_only_when_cheap_keys_are_swept():
    stage = stages.pcam_stage(BASE)
    ds = _frames(n=2)
    res = sweep.run_sweep(stage, ds, {"chroma_weight": [0.0, 2.0]}, vmap_block=(2, 2), progress=False)
    assert res.stats["shared_block"] == [0]  # no threshold axis: nothing to share


def test_resume_across_the_two_paths_is_refused(tmp_path):
    stage = stages.pcam_stage(BASE)
    ds = _frames(n=3)
    out = tmp_path / "t.csv"
    sweep.run_sweep(_per_config(stage), ds, POINTS, out=out, vmap_block=(2, 2), progress=False)
    before = out.read_bytes()
    with pytest.raises(ValueError, match=r"another sweep.*settings shared: null -> "):
        sweep.run_sweep(stage, ds, POINTS, out=out, resume=True, vmap_block=(2, 2), progress=False)
    assert out.read_bytes() == before
