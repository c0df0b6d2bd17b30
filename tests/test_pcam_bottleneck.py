"""PCAM's bottleneck map (``floorjax.pcam.bottleneck``): ``map <= t`` is exactly the region fill at every threshold
``t`` -- against ``detector._grow_region`` and an independent numpy BFS on random grids, and against
``detector.detect_means`` (filtered matrix and status) on random and real cell means, at thresholds on both sides
of every critical value; the entry thresholds against a brute-force search over neighbouring floats."""

from __future__ import annotations

import collections

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.pcam import bottleneck as bn
from floorjax.pcam import detector as pcam

_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _bfs(seed, enter):
    """Numpy breadth-first search: cells reachable from ``seed`` where ``enter[d][a, b]`` allows entering ``(a, b)``
    from its ``_NEIGHBOURS[d]`` neighbour."""
    rows, cols = seed.shape
    out = seed.copy()
    queue = collections.deque(zip(*np.nonzero(out)))
    while queue:
        i, j = queue.popleft()
        for (dr, dc), ok in zip(_NEIGHBOURS, enter):
            a, b = i - dr, j - dc
            if 0 <= a < rows and 0 <= b < cols and not out[a, b] and ok[a, b]:
                out[a, b] = True
                queue.append((a, b))
    return out


@jax.jit
def _maps(seed, enter):
    return jax.vmap(bn.bottleneck_map)(seed, list(enter))


@jax.jit
def _fills(seed, enter, t):  # (n, R, C) fills at thresholds t (K,): (K, n, R, C)
    return jax.vmap(lambda tt: jax.vmap(lambda s, *e: pcam._grow_region(s <= tt, [x <= tt for x in e]))(
        seed, *enter))(t)


def _random_scores(rng, shape, n):
    """Entry thresholds on a coarse value set (ties between paths are common) with ``inf`` holes, sparse seeds;
    the first grid has no seed at all, the second a serpentine corridor whose only way turns at every row."""
    vals = rng.integers(0, 12, (5, n, *shape)).astype(np.float32)
    vals[rng.uniform(size=vals.shape) < 0.15] = np.inf
    seed, enter = vals[0], vals[1:]
    seed[rng.uniform(size=seed.shape) < 0.9] = np.inf
    seed[0] = np.inf
    seed[1], enter[:, 1] = np.inf, np.inf
    seed[1, 0, 0] = 3.0
    enter[:, 1, ::2] = 2.0  # every other row open along the row ...
    enter[:, 1, 1::4, -1] = 5.0  # ... joined at the right end
    enter[:, 1, 3::4, 0] = 7.0  # ... and at the left end
    return seed, enter


@pytest.mark.parametrize("shape", [(37, 5), (6, 4), (1, 1), (13, 13)])
def test_map_is_the_fill_at_every_threshold(rng, shape):
    seed, enter = _random_scores(rng, shape, 24)
    m = np.asarray(_maps(seed, enter))
    ts = np.arange(-1, 13, dtype=np.float32)  # every critical value and between them
    fills = np.asarray(_fills(seed, enter, ts))
    for k, t in enumerate(ts):
        np.testing.assert_array_equal(m <= t, fills[k], err_msg=f"t={t}")
    for i in range(4):  # the independent BFS, a few grids and thresholds
        for t in (2.0, 5.0, 9.0):
            np.testing.assert_array_equal(m[i] <= t, _bfs(seed[i] <= t, [e[i] <= t for e in enter]))
    assert np.isinf(m[0]).all()
    if shape[0] > 3 and shape[1] > 1:  # the corridor: all of it from t = 7 (its dearest turn), a part below
        assert (m[1][::2] <= 7).all() and not (m[1][::2] <= 6).all()
    finite = m[np.isfinite(m)]
    assert finite.size and len(np.unique(finite)) > 2  # neither empty nor trivial


@jax.jit
def _entry_checks(q, scale):
    """The entry thresholds and the detector's own tests (XLA arithmetic) at them and one float below."""
    e = bn.product_entry(q, scale)
    below = jnp.nextafter(e, -jnp.inf)
    up = bn.strictly_above(q)
    return e, e * scale > q, below * scale > q, up, up > q, jnp.nextafter(up, -jnp.inf) > q


def test_entry_thresholds_against_neighbouring_floats(rng):
    q = np.concatenate([rng.uniform(0, 300, 4000), rng.uniform(0, 1e-3, 500), [0.0, 0.0, 1.0, 100.0, 33.3]])
    q = q.astype(np.float32)
    scale = np.concatenate([rng.uniform(0.01, 2.0, q.size - 5), [0.3, 1.0, 0.3, 0.7, 1.0]]).astype(np.float32)
    e, at, below, up, up_at, up_below = (np.asarray(x) for x in _entry_checks(q, scale))
    assert np.isfinite(e).all() and np.isfinite(up).all()
    assert at.all() and not below.any()  # e is the first float that passes, as the device computes it
    assert up_at.all() and not up_below.any()
    normal = q > 1e-30  # away from subnormals numpy's float32 products round as XLA's do
    assert ((e * scale > q) & (np.nextafter(e, np.float32(-np.inf)) * scale <= q))[normal].all()
    e0, *_ = _entry_checks(np.float32([2.0, 0.0]), np.float32([0.0, 0.0]))
    assert np.isinf(np.asarray(e0)).all()  # t * 0 never exceeds q >= 0
    assert np.isinf(np.asarray(bn.strictly_above(jnp.float32(jnp.nan))))


_CONFIGS = {  # between them: consensus / fixed sample, core chroma on / off, connect off, texture, the vote, the
    # link knobs (the default's link gate and link denominator; a wider gate and the segment smoothing)
    "default": pcam.PcamConfig(size=(60, 80), grid=(12, 5)),
    "paper": pcam.PcamConfig.paper(size=(60, 80), grid=(12, 5)),
    "fixed_texture_vote": pcam.PcamConfig.fixed_sample(size=(60, 80), grid=(12, 5), subcols=3, vote=0.6, texture=True,
                                                       texture_weight=1.0, spread_weight=0.5, texture_link=0.5,
                                                       link_gate=3.0, link_min=50.0, link_smooth=0.5),
    # the edge cue: the orientation term, its fade, the smoothing, the barrier and the component seeds
    "edge_component": pcam.PcamConfig(size=(60, 80), grid=(12, 5), edge_stride=3, edge_weight=3.0, edge_dark=60.0,
                                      edge_smooth=1.0, edge_link=0.3, seed_mode="component"),
}


@jax.jit
def _compare(cm, ts, cfg):
    """``detect_means`` and ``detect_at(fill_scores)`` of every frame ``cm (n, R, C, K)`` at thresholds
    ``ts (n, K)``; frames one at a time in both (``lax.map``), so the sample and PCAM that both compute from the
    frame (sums over the consensus group) are rounded alike and the fills get the same inputs."""
    ref = jax.lax.map(lambda a: jax.vmap(lambda tt: pcam.detect_means(a[0], tt, cfg))(a[1]), (cm, ts))
    sc = _scores(cm, cfg)
    new = jax.vmap(lambda s, t: jax.vmap(lambda tt: bn.detect_at(s, tt, cfg))(t))(sc, ts)
    return ref, new


@jax.jit
def _scores(cm, cfg):
    return jax.lax.map(lambda m: bn.fill_scores(m, cfg), cm)


def _critical(rng, sc, extra, n=24):
    """Per frame: ``n`` of its finite critical thresholds (the output cells' entry thresholds and the first one
    outside the sample), each also one float below, plus ``extra``."""
    out = []
    for m, o in zip(np.asarray(sc.bottleneck), np.asarray(sc.outside)):
        v = np.unique(np.append(m[np.isfinite(m)], o[np.isfinite(o)])).astype(np.float32)
        v = rng.choice(v, n, replace=len(v) < n) if len(v) else np.full(n, 1.0, np.float32)
        out.append(np.concatenate([v, np.nextafter(v, np.float32(-np.inf)), extra]))
    return np.stack(out).astype(np.float32)  # (frames, 2 n + extra): one shape, one compile


def _check_against_detect_means(rng, cm, cfg):
    """Filtered matrix, status and PCAM equal at the critical thresholds and one float below each."""
    extra = np.asarray([5.0, 20.0, 40.0, 80.0, 150.0], np.float32)
    ts = _critical(rng, _scores(cm, cfg), extra)
    ref, new = _compare(cm, jnp.asarray(ts), cfg)
    np.testing.assert_array_equal(np.asarray(new.pcam), np.asarray(ref.pcam))  # the same inputs ...
    np.testing.assert_array_equal(np.asarray(new.filtered), np.asarray(ref.filtered))  # ... the same fill
    np.testing.assert_array_equal(np.asarray(new.status), np.asarray(ref.status))
    return np.asarray(ref.filtered)


@pytest.mark.parametrize("name", list(_CONFIGS))
def test_detect_at_is_detect_means_on_random_means(rng, name):
    cfg = _CONFIGS[name]
    n = 8
    rows, cols = cfg.cell_grid()
    base = rng.uniform(40, 200, (n, 1, 1, 3))
    cm = np.clip(base + rng.normal(0, rng.uniform(2, 40, (n, 1, 1, 1)), (n, rows, cols, 3)), 0, 255)
    cm[0] = 0.0  # a black frame (clamped sample)
    if cfg.texture:  # E[Y^2] >= E[Y]^2 and a gradient energy
        g = cm @ np.asarray(pcam.GRAY_WEIGHTS)
        cm = np.concatenate([cm, (g * g + rng.uniform(0, 300, g.shape))[..., None],
                             rng.uniform(0, 30, g.shape)[..., None]], axis=-1)
        if pcam.n_features(cfg) == pcam.N_EDGE_FEATURES:  # and the two edge energies
            cm = np.concatenate([cm, rng.uniform(0, 30, (*g.shape, 2))], axis=-1)
    fm = _check_against_detect_means(rng, jnp.asarray(cm.astype(np.float32)), cfg)
    assert 0.02 < (fm == 0).mean() < 0.98  # thresholds on both sides of the floor / obstacle split


def test_detect_at_is_detect_means_on_real_frames(shared_data, rng):
    files = sorted((shared_data / "mono" / "corridor").glob("*"))[:40:13]
    frames = np.stack([cv2.imread(str(f), cv2.IMREAD_COLOR)[..., ::-1] for f in files])
    cfg = pcam.PcamConfig()  # the default: consensus sample, chroma, core cells, sub-column vote
    fm = _check_against_detect_means(rng, jax.jit(lambda f: pcam.cell_inputs(f, cfg))(frames), cfg)
    assert 0.02 < (fm == 0).mean() < 0.98
