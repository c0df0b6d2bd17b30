"""PCAM region growing: the doubling flood fill (``detector._grow_region``) gives exactly the masks of the former
step-by-step fill (kept here verbatim as ``_connect_reference``) and of a plain breadth-first search, on random
grids of several shapes, the all-false / all-true extremes and real frames, under jit and vmap."""

from __future__ import annotations

import collections

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax.pcam import detector as pcam

_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _reference_fill(floor, seed, links):
    """The former fill (floorjax before the doubling fill): one 4-neighbour step per ``while_loop`` iteration."""

    def grow(m):
        nbr = jnp.zeros_like(m)
        for (dr, dc), ok in zip(_NEIGHBOURS, links):
            nbr = nbr | (pcam._shift(m, dr, dc, False) & ok)
        return m | (floor & nbr)

    def cond(c):
        m, prev, i = c
        return jnp.any(m != prev) & (i < floor.size)

    def body(c):
        m, _, i = c
        return grow(m), m, i + 1

    m, _, _ = jax.lax.while_loop(cond, body, (grow(seed), seed, jnp.int32(0)))
    return m


def _connect_reference(floor, cfg, gray=None, chroma=None, core=None, seed_cells=None, tex=None):
    """The former ``connect_to_sample`` verbatim (links, seed, then :func:`_reference_fill`), with the texture
    link guard written out from its docstring."""
    r0, r1, c0, c1 = cfg.sample_block()
    block = jnp.zeros(floor.shape, bool).at[r0:r1, c0:c1].set(True)
    seed = (block if seed_cells is None else seed_cells) & floor
    if gray is not None:
        links = [
            pcam._local_change(gray, chroma, dr, dc, cfg) < cfg.local_threshold
            for dr, dc in _NEIGHBOURS
        ]
        if tex is not None:  # |g - g_n| / max(g, g_n, texture_min) in percent, times texture_link
            g = tex[..., 0]
            for i, (dr, dc) in enumerate(_NEIGHBOURS):
                gn = jnp.roll(g, (-dr, -dc), axis=(0, 1))
                jump = jnp.abs(g - gn) / jnp.maximum(jnp.maximum(g, gn), cfg.texture_min) * 100.0
                links[i] = links[i] & (cfg.texture_link * jump < cfg.local_threshold)
        if core is not None:
            links = [ok | core for ok in links]
    else:
        links = [jnp.ones(floor.shape, bool)] * 4
    return _reference_fill(floor, seed, links)


def _bfs(floor, seed, links):
    """Independent numpy reference: breadth-first search over the directed moves."""
    rows, cols = floor.shape
    out = seed & floor
    queue = collections.deque(zip(*np.nonzero(out)))
    while queue:
        i, j = queue.popleft()
        for (dr, dc), ok in zip(_NEIGHBOURS, links):
            a, b = i - dr, j - dc  # the cell that (i, j) is the (+dr, +dc) neighbour of
            if (
                0 <= a < rows
                and 0 <= b < cols
                and not out[a, b]
                and floor[a, b]
                and ok[a, b]
            ):
                out[a, b] = True
                queue.append((a, b))
    return out


@jax.jit
def _new_batch(floor, seed, links):
    return jax.vmap(lambda f, s, lk: pcam._grow_region(s, [f & x for x in lk]))(
        floor, seed, list(links)
    )


@jax.jit
def _ref_batch(floor, seed, links):
    return jax.vmap(_reference_fill)(floor, seed, list(links))


def _random_grids(rng, shape, n):
    """``n`` random (floor, seed, 4 links) of one shape at several densities, plus the all-false and all-true
    extremes (first two) and a serpentine corridor (third: one path turning at every other row, seeded at its
    top-left end; the whole corridor is reached)."""
    dens = rng.uniform(0.2, 1.0, (n, 1, 1))
    floor = rng.uniform(size=(n, *shape)) < dens
    seed = rng.uniform(size=(n, *shape)) < 0.05
    links = rng.uniform(size=(4, n, *shape)) < rng.uniform(0.3, 1.0, (4, n, 1, 1))
    floor[0], seed[0], links[:, 0] = False, False, False
    floor[1], seed[1], links[:, 1] = True, True, True
    floor[2], seed[2], links[:, 2] = False, False, True
    floor[2, ::2] = (
        True  # every other row open, joined alternately at the right and the left end
    )
    floor[2, 1::4, -1] = True
    floor[2, 3::4, 0] = True
    seed[2, 0, 0] = True
    return floor, seed & floor, links  # connect_to_sample seeds only floor cells


@pytest.mark.parametrize(
    "shape", [(37, 5), (6, 4), (5, 37), (1, 1), (1, 9), (70, 3), (13, 13)]
)
def test_doubling_fill_matches_reference_and_bfs(rng, shape):
    floor, seed, links = _random_grids(rng, shape, 48)
    new = np.asarray(_new_batch(floor, seed, links))
    ref = np.asarray(_ref_batch(floor, seed, links))
    np.testing.assert_array_equal(new, ref)
    for k in range(
        6
    ):  # the extremes, the corridor and a few random grids against the independent BFS
        np.testing.assert_array_equal(new[k], _bfs(floor[k], seed[k], links[:, k]))
    assert not new[0].any() and new[1].all() and new[2].sum() == floor[2].sum()
    assert (
        0 < new[3:].sum() < floor[3:].sum()
    )  # the random grids are neither empty nor all filled


def test_connect_to_sample_matches_reference_unbatched(rng):
    cfg = pcam.PcamConfig(grid=(9, 4), size=(36, 16), subcols=1)  # the sample block inside the 9 x 4 grid
    gray = jnp.asarray(rng.uniform(60, 90, (9, 4)).astype(np.float32))
    chroma = jnp.asarray(rng.uniform(0.3, 0.36, (9, 4, 2)).astype(np.float32))
    floor = jnp.asarray(rng.uniform(size=(9, 4)) < 0.8)
    core = jnp.asarray(rng.uniform(size=(9, 4)) < 0.2)
    for args in [
        (floor, cfg),
        (floor, cfg, gray, chroma),
        (floor, cfg, gray, chroma, core),
    ]:
        np.testing.assert_array_equal(
            np.asarray(pcam.connect_to_sample(*args)),
            np.asarray(_connect_reference(*args)),
        )


def test_detect_on_real_frames_matches_reference(shared_data, monkeypatch):
    files = sorted((shared_data / "mono" / "corridor").glob("*"))[:24:3]
    frames = np.stack([cv2.imread(str(f), cv2.IMREAD_COLOR)[..., ::-1] for f in files])
    assert len(frames) == 8
    cfg = pcam.PcamConfig()
    for variant in (cfg, pcam.PcamConfig.fixed_sample()):
        for t in (40.0, 80.0, 150.0):
            new = jax.jit(pcam.detect_stack)(frames, t, variant)
            with (
                monkeypatch.context() as mp
            ):  # a fresh function: traced (and compiled) with the reference fill
                mp.setattr(pcam, "connect_to_sample", _connect_reference)
                ref = jax.jit(lambda f, tt, c: pcam.detect_stack(f, tt, c))(
                    frames, t, variant
                )
            np.testing.assert_array_equal(
                np.asarray(new.filtered), np.asarray(ref.filtered)
            )
            np.testing.assert_array_equal(
                np.asarray(new.status), np.asarray(ref.status)
            )
