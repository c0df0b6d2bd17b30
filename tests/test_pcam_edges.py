"""PCAM's edge-orientation cue (issue 13, the dark home frames): the stride-``s`` edge channels of ``cell_features``
against numpy block means of the same differences, the orientation term on a dark striped front of the floor's grey
(and its fade in bright cells), the edge barrier and the seed modes on a front cut off by an edge band, and the
argument checks. Small frames (48 x 64, the resize the identity), one jitted detector."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, np_block_means

from floorjax.pcam import detector as pcam

IDENT = {"size": (48, 64), "grid": (6, 4)}  # the resize is the identity: cells are exact pixel blocks
_DETECT = jax.jit(pcam.detect)


def _np_stride_diff(y, s, axis):
    """|y(i + s) - y(i)| along ``axis``, the last ``s`` positions backward (|y(i) - y(i - s)|), written per index."""
    y = np.moveaxis(y, axis, 0)
    n = y.shape[0]
    out = np.stack([np.abs(y[i + s] - y[i]) if i + s < n else np.abs(y[i] - y[i - s]) for i in range(n)])
    return np.moveaxis(out, 0, axis)


def test_edge_channels_match_numpy_blocks(rng):
    cfg = pcam.PcamConfig(**IDENT, subcols=2, texture=True, edge_stride=3)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    feats = np.asarray(jax.jit(pcam.cell_features)(img, cfg))
    assert feats.shape == (6, 8, pcam.N_EDGE_FEATURES) == (6, 8, pcam.n_features(cfg))
    plain = np.asarray(pcam.cell_features(img, dataclasses.replace(cfg, edge_stride=0)))
    assert_close(feats[..., :5], plain, atol=1e-3)  # the first five channels are the 5-channel features
    y = img.astype(np.float64) @ np.array(pcam.GRAY_WEIGHTS)
    ev = np_block_means(_np_stride_diff(y, 3, 1), 6, 8)  # differences along a row: vertical edges
    eh = np_block_means(_np_stride_diff(y, 3, 0), 6, 8)  # the band reaches the last row: backward there
    assert_close(feats[..., 5], ev, atol=1e-3)
    assert_close(feats[..., 6], eh, atol=1e-3)
    a = np.asarray(pcam.cell_orientation(jnp.asarray(feats)))
    assert_close(a, (ev - eh) / np.maximum(ev + eh, 1.0), atol=1e-5)
    tex = np.asarray(pcam.cell_texture(jnp.asarray(feats)))
    assert tex.shape == (6, 8, 3) and np.allclose(tex[..., 2], a)
    assert_close(np.asarray(pcam.cell_features(img[..., ::-1], cfg, order="bgr")), feats, atol=1e-3)


def _dark_floor_with_front(rng, level, stripes=(slice(24, 36), slice(32, 64))):
    """A grey floor at ``level`` with isotropic pixel noise (std 3); the ``stripes`` region (default the top half
    of the band, right half) holds alternating columns ``level -+ 8``: the floor's mean grey and colour, vertical
    edges."""
    img = level + rng.normal(0.0, 3.0, (48, 64, 1))
    ys, xs = stripes
    img[ys, xs] = level - 8.0
    img[ys, xs.start:xs.stop:2] = level + 8.0
    return np.repeat(np.clip(np.round(img), 0, 255), 3, axis=-1).astype(np.uint8)


_BASE = {**IDENT, "subcols": 1, "sample_rows": 2, "min_support": 2.0, "edge_stride": 1, "edge_smooth": 0.0}


def test_edge_term_rejects_a_dark_striped_front_of_the_floors_grey(rng):
    img = _dark_floor_with_front(rng, 20)
    off = pcam.PcamConfig(**_BASE)  # edge channels computed, weights 0: the front is floor
    fm = np.asarray(_DETECT(img, 60.0, off).filtered)
    assert fm.max() == 0
    on = dataclasses.replace(off, edge_weight=3.0, edge_dark=60.0)
    fm = np.asarray(_DETECT(img, 60.0, on).filtered)
    assert fm[:3, 2:].min() == 1 and fm[3:].max() == 0 and fm[:, :2].max() == 0
    # the same scene bright (grey 150): above edge_dark the term has faded out and the front is floor again,
    # while edge_dark 0 keeps it at full weight
    bright = _dark_floor_with_front(rng, 150)
    assert np.asarray(_DETECT(bright, 60.0, on).filtered).max() == 0
    full = dataclasses.replace(on, edge_dark=0.0)
    fm = np.asarray(_DETECT(bright, 60.0, full).filtered)
    assert fm[:3, 2:].min() == 1 and fm[3:].max() == 0


def test_edge_weight_zero_is_the_plain_detector(rng):
    img = _dark_floor_with_front(rng, 40)
    ref = pcam.PcamConfig(**{**_BASE, "edge_stride": 0})
    got = pcam.PcamConfig(**_BASE)  # the edge channels on, every edge knob 0
    a, b = _DETECT(img, 30.0, ref), _DETECT(img, 30.0, got)
    np.testing.assert_array_equal(np.asarray(a.filtered), np.asarray(b.filtered))
    np.testing.assert_array_equal(np.asarray(a.pcam), np.asarray(b.pcam))


def test_edge_barrier_and_seed_modes_on_a_front_cut_off_by_an_edge_band(rng):
    # 6 x 8 cells of 8 pixels: floor grey 20 everywhere but a striped band (cell column 2, the whole band height)
    # between the floor-grey "front" (columns 0-1) and the floor (columns 3-7); the consensus group covers all of it
    img = _dark_floor_with_front(rng, 20, (slice(24, 48), slice(16, 24)))
    base = pcam.PcamConfig(**{**_BASE, "grid": (6, 8), "sample_rows": 6, "min_support": 1.0, "centre_penalty": 2.0,
                              "local_threshold": 1e9})
    assert np.asarray(_DETECT(img, 60.0, base).filtered).max() == 0  # no edge knob: everything is floor
    # the cell test: the band is not floor, the group's cells on both sides of it seed, the front is floor
    cell = dataclasses.replace(base, edge_weight=3.0)
    fm = np.asarray(_DETECT(img, 60.0, cell).filtered)
    assert fm[:, 2].min() == 1 and fm[:, [0, 1, 3, 4, 5, 6, 7]].max() == 0
    # seeded from the chosen candidate (column 3: the centre penalty, ties to the first) alone, or from the group
    # cells connected to it through floor cells, the cut-off front is not floor
    for mode in ("best", "component"):
        fm = np.asarray(_DETECT(img, 60.0, dataclasses.replace(cell, seed_mode=mode)).filtered)
        assert fm[:, :3].min() == 1 and fm[:, 3:].max() == 0, (mode, fm)
    # the barrier alone (the band passes the cell test): no entry into the band from the floor, not even as a core
    # cell; seeded from the chosen candidate the band and the front stay out
    bar = dataclasses.replace(base, edge_link=0.5, seed_mode="best", local_threshold=10.0)  # the jump's limit
    fm = np.asarray(_DETECT(img, 60.0, bar).filtered)
    assert fm[:, :3].min() == 1 and fm[:, 3:].max() == 0
    assert np.asarray(_DETECT(img, 60.0, dataclasses.replace(bar, edge_link=0.0)).filtered).max() == 0


def test_edge_arguments_are_checked():
    cfg = pcam.PcamConfig(**_BASE)
    with pytest.raises(ValueError, match="cfg.edge_stride"):
        pcam.validate(dataclasses.replace(cfg, texture=False))
    with pytest.raises(ValueError, match="cfg.edge_stride"):
        pcam.validate(dataclasses.replace(cfg, edge_stride=-1))
    with pytest.raises(ValueError, match="cfg.seed_mode"):
        pcam.validate(dataclasses.replace(cfg, seed_mode="nearest"))
    for name in ("edge_weight", "edge_dark", "edge_link"):
        with pytest.raises(ValueError, match=f"cfg.{name}"):
            pcam.validate(dataclasses.replace(cfg, **{name: -1.0}))
    with pytest.raises(ValueError, match="cfg.edge_smooth"):
        pcam.validate(dataclasses.replace(cfg, edge_smooth=1.5))
    with pytest.raises(ValueError, match="cfg.edge_stride"):  # a stride as wide as the image
        pcam.cell_features(np.zeros((48, 64, 3), np.uint8), dataclasses.replace(cfg, edge_stride=64))
    with pytest.raises(ValueError, match="7-channel"):  # 5-channel features given to an edge config
        pcam.detect_means(jnp.zeros((6, 4, 5)), 40.0, cfg)
