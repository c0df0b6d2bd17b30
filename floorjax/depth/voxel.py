"""Voxel-grid downsampling of a fixed-capacity cloud (seed 001, section 2.1).

Every occupied voxel's points are replaced by their centroid (colours averaged too). The output is again a
fixed-capacity :class:`~floorjax.core.geometry.PointCloud` (capacity static, default the input's) with a validity mask,
per-voxel point counts, the number of voxels and, for each input point, the output row of its voxel (so labels
computed on the voxels can be mapped back to the points / pixels).

Grid conventions (``VoxelConfig.convention``, static):
  ``"open3d"`` (default), Open3D's ``voxel_down_sample``: ``floor((p - (min_bound - leaf/2)) / leaf)`` with
    ``min_bound`` the minimum of the valid points, evaluated in float64 exactly like Open3D (a local
    ``jax.enable_x64`` block), so voxel memberships match Open3D's on real clouds where a float32 evaluation
    misassigns about 1 % of office1's points (Kinect depths are whole millimetres, so points sit exactly on voxel
    faces). ``VoxelConfig(0.03)`` keeps the double 0.03 as float32 parts.
  ``"pcl"``, PCL's ``VoxelGrid``: ``floor(p * (1 / leaf))`` in float32, a grid anchored at the origin.

Output rows are sorted by voxel index (lexicographic ix, iy, iz); Open3D's order is a hash map's, so compare as
sets. Points with a non-finite coordinate are treated as invalid. Nothing here raises on data: an empty cloud
or a leaf that is not a positive finite number gives ``num_voxels = 0``; more voxels than the output capacity sets ``overflow`` and drops the last voxels.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.geometry import PointCloud

CONVENTIONS = ("open3d", "pcl")


def _leaf_parts(leaf):
    """A float64 leaf as float32 ``hi`` and ``lo (2,)`` with ``hi + lo[0] + lo[1]`` = the double exactly."""
    if isinstance(leaf, jax.core.Tracer):
        return jnp.asarray(leaf, jnp.float32), jnp.zeros((2,), jnp.float32)
    l64 = np.float64(np.asarray(leaf))
    hi = np.float32(l64)
    r = l64 - np.float64(hi)
    lo1 = np.float32(r)
    lo2 = np.float32(r - np.float64(lo1))
    return jnp.asarray(hi), jnp.asarray(np.array([lo1, lo2], np.float32))


class VoxelConfig(eqx.Module):
    """Voxel-grid settings.

    Fields:
      leaf: voxel edge (metres), float32 array leaf (sweepable).
      leaf_lo: ``(2,)`` float32 remainders so that the exact leaf is ``leaf + leaf_lo[0] + leaf_lo[1]`` (set by the
        constructor from a float64 value, so ``VoxelConfig(0.03)`` uses the double 0.03 like Open3D; keep it 0
        when sweeping ``leaf`` with ``dataclasses.replace``: the constructor sets 0 for traced leaves).
      convention: ``"open3d"`` or ``"pcl"`` (static).
      capacity: output capacity (static); None = the input cloud's capacity.
      method: ``"hash"`` (default: open-addressing hash table built with scatter-min rounds, rows in order of each
        voxel's first point) or ``"sort"`` (one sort of packed int64 keys, rows in lexicographic voxel order)
        (static). Both give the same voxels; ``hash`` avoids XLA:CPU's slow sort.
    """

    leaf: Float[Array, ""]
    leaf_lo: Float[Array, ""]
    convention: str = eqx.field(static=True)
    capacity: int | None = eqx.field(static=True)
    method: str = eqx.field(static=True)

    def __init__(self, leaf=0.03, *, convention: str = "open3d", capacity: int | None = None, leaf_lo=None,
                 method: str = "hash"):
        hi, lo = _leaf_parts(leaf)
        self.leaf = hi
        self.leaf_lo = lo if leaf_lo is None else jnp.broadcast_to(jnp.asarray(leaf_lo, jnp.float32), (2,))
        self.convention = convention
        self.capacity = capacity
        self.method = method


def validate(cfg: VoxelConfig) -> VoxelConfig:
    """Boundary checks (ValueError naming the field)."""
    if cfg.convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {cfg.convention!r}")
    if cfg.method not in ("hash", "sort"):
        raise ValueError(f"method: expected 'hash' or 'sort', got {cfg.method!r}")
    if cfg.capacity is not None and (not isinstance(cfg.capacity, int) or cfg.capacity < 1):
        raise ValueError(f"capacity: expected a positive int or None, got {cfg.capacity!r}")
    check_range("leaf", cfg.leaf, 0.0, None, lo_open=True)
    return cfg


class VoxelGrid(NamedTuple):
    """Result of :func:`voxel_down_sample`.

    Fields:
      cloud: ``PointCloud`` of capacity ``c``: voxel centroids (metres), colours averaged (if the input has them),
        ``valid`` True for the first ``num_voxels`` rows.
      counts: ``(c,)`` int32 points per voxel (0 on invalid rows).
      voxel_index: ``(c, 3)`` int32 grid index ``(ix, iy, iz)`` of each voxel in the chosen convention.
      point_voxel: ``(n,)`` int32 output row of each input point's voxel, -1 for invalid / dropped points.
      num_voxels: int32 number of occupied voxels kept (<= c).
      overflow: bool, True when there were more occupied voxels than ``c`` (the last ones were dropped).
      range_ok: bool, False when the occupied grid's extent (in voxels) is too large for the packed sort key
        (> 2^(62 - ceil(log2(n+1))) cells, e.g. a 1 mm leaf over kilometres): memberships are then unreliable,
        the case where PCL refuses the cloud ("integer indices would overflow").
    """

    cloud: PointCloud
    counts: Int[Array, " c"]
    voxel_index: Int[Array, "c 3"]
    point_voxel: Int[Array, " n"]
    num_voxels: Int[Array, ""]
    overflow: Bool[Array, ""]
    range_ok: Bool[Array, ""]


# ------------------------------------------------------------------------------------ grid indices
def voxel_indices(cloud: PointCloud, cfg: VoxelConfig):
    """Per-point voxel grid index ``(n, 3)`` int32 and the usable-point mask ``(n,)`` (valid and finite)."""
    idx, ok, _, _, _ = _indices(cloud, cfg)
    return idx, ok


def _indices(cloud: PointCloud, cfg: VoxelConfig):
    """Grid indices, usable mask, each point's offset from its voxel's corner ``(n, 3)`` float32 (metres; keeps
    float32 centroid sums accurate), the grid origin (3,) and the float32 leaf.

    Open3D's index is evaluated in float64 (a local ``jax.enable_x64`` block, as Open3D does in C++: Kinect depths
    are whole millimetres, so with a 3 cm leaf many points lie exactly on voxel faces and float32 misassigns ~1 % of
    office1's points); PCL's in float32 like PCL.
    """
    xyz = cloud.xyz.astype(jnp.float32)
    leaf_ok = jnp.isfinite(cfg.leaf) & (cfg.leaf > 0)  # a zero / negative / NaN leaf gives an empty grid, no NaN
    ok = cloud.valid & jnp.all(jnp.isfinite(xyz), axis=-1) & leaf_ok
    safe = jnp.where(ok[:, None], xyz, 0.0)
    leaf32 = jnp.where(leaf_ok, cfg.leaf, 1.0)
    if cfg.convention == "pcl":
        inv = jnp.float32(1.0) / leaf32
        idx = jnp.floor(safe * inv)
        # PCL's int cast of out-of-range values is undefined; clamp into int32 (PCL rejects such clouds)
        idx = jnp.clip(idx, -(2.0**30), 2.0**30)
        origin = jnp.zeros((3,), jnp.float32)
        corner = idx * leaf32
    else:
        with jax.enable_x64(True):
            leaf = cfg.leaf.astype(jnp.float64) + cfg.leaf_lo[0].astype(jnp.float64) + cfg.leaf_lo[1].astype(jnp.float64)
            leaf = jnp.where(leaf_ok, leaf, 1.0)
            p64 = safe.astype(jnp.float64)
            pmin = jnp.min(jnp.where(ok[:, None], p64, jnp.inf), axis=0)
            pmin = jnp.where(jnp.any(ok), pmin, 0.0)
            vmin = pmin - leaf * 0.5  # Open3D: voxel_min_bound = min_bound - voxel_size * 0.5
            idx64 = jnp.clip(jnp.floor((p64 - vmin) / leaf), 0.0, 2.0**30)
            idx = idx64.astype(jnp.float32)
            origin = vmin.astype(jnp.float32)
        corner = origin + idx * leaf32
    offset = jnp.where(ok[:, None], safe - corner, 0.0)
    return jnp.where(ok[:, None], idx.astype(jnp.int32), 0), ok, offset, origin, leaf32


def _sorted_keys(idx, ok, n):
    """Sort points by voxel: int64 keys ``linear_voxel << b | point`` (one single-array sort, far faster on CPU
    than a multi-operand ``lax.sort``). Returns ``(perm, seg_start, range_ok)`` with ``perm`` int32 sorted point
    order, ``new`` True where a new voxel starts and ``range_ok`` False if the grid is too large for the key."""
    bits = max(1, int(np.ceil(np.log2(n + 1))))
    lo = jnp.min(jnp.where(ok[:, None], idx, jnp.iinfo(jnp.int32).max), axis=0)
    rel = jnp.where(ok[:, None], idx - lo, 0)
    with jax.enable_x64(True):
        r = rel.astype(jnp.int64)
        dims = jnp.max(r, axis=0) + 1
        lin = (r[:, 0] * dims[1] + r[:, 1]) * dims[2] + r[:, 2]
        limit = jnp.int64(1) << (62 - bits)
        range_ok = (dims[0].astype(jnp.float64) * dims[1] * dims[2]) < limit.astype(jnp.float64)
        lin = jnp.where(ok, lin, limit)  # invalid points sort last
        key = (lin << bits) | jnp.arange(n, dtype=jnp.int64)
        s = jax.lax.sort(key)
        perm = (s & ((jnp.int64(1) << bits) - 1)).astype(jnp.int32)
        slin = s >> bits
        new = jnp.concatenate([jnp.ones((1,), bool), slin[1:] != slin[:-1]])
    return perm, new, range_ok


def _hash_groups(idx, ok, n):
    """Group points by voxel with an open-addressing hash table (linear probing), no sort.

    Each round, the unresolved points look at their current bucket: a bucket owned by a point of the same voxel
    resolves them, one owned by another voxel sends them to the next bucket, an empty one is claimed by scatter-min
    of the point index (all points of a voxel probe in lockstep, so the owner is the voxel's first point).
    Returns ``owner_of_point (n,)`` int32: the first point of each point's voxel (n for unusable points).
    """
    bits = max(4, int(np.ceil(np.log2(4 * n + 1))))  # table >= 4n: load factor <= 1/4
    size = 1 << bits
    u = idx.astype(jnp.uint32)
    h = (u[:, 0] * jnp.uint32(73856093)) ^ (u[:, 1] * jnp.uint32(19349663)) ^ (u[:, 2] * jnp.uint32(83492791))
    h = ((h * jnp.uint32(0x9E3779B1)) >> jnp.uint32(32 - bits)).astype(jnp.int32)
    ar = jnp.arange(n, dtype=jnp.int32)
    sentinel = jnp.int32(n)

    def look(owner, bucket):
        own = owner[bucket]
        occupied = own < sentinel
        same = occupied & jnp.all(idx[jnp.minimum(own, n - 1)] == idx, axis=-1)
        return own, occupied, same

    def body(state):
        owner, bucket, done, first, rounds = state
        own, occupied, same = look(owner, bucket)
        claim = ~done & ~occupied
        owner = owner.at[jnp.where(claim, bucket, size)].min(ar, mode="drop")
        own, occupied, same = look(owner, bucket)
        newly = ~done & same
        first = jnp.where(newly, own, first)
        moved = ~done & ~same
        bucket = jnp.where(moved, (bucket + 1) & (size - 1), bucket)
        return owner, bucket, done | newly, first, rounds + 1

    def cond(state):
        return jnp.any(~state[2]) & (state[4] < size)

    owner0 = jnp.full((size,), sentinel, jnp.int32)
    state = (owner0, h, ~ok, jnp.full((n,), sentinel, jnp.int32), jnp.int32(0))
    _, _, _, first, _ = jax.lax.while_loop(cond, body, state)
    return jnp.where(ok, first, sentinel)


def _voxel_hash(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    n = cloud.capacity
    cap = n if cfg.capacity is None else cfg.capacity
    idx, ok, offset, origin, leaf32 = _indices(cloud, cfg)
    first = _hash_groups(idx, ok, n)
    ar = jnp.arange(n, dtype=jnp.int32)
    is_first = ok & (first == ar)
    rows = jnp.cumsum(is_first.astype(jnp.int32)) - 1  # voxel rows in order of their first point
    total = jnp.sum(is_first.astype(jnp.int32))
    seg = jnp.where(ok, rows[jnp.minimum(first, n - 1)], cap)
    keep = ok & (seg < cap)
    seg = jnp.where(keep, seg, cap)
    cols = [offset, jnp.ones((n, 1), jnp.float32)]
    if cloud.rgb is not None:
        cols.insert(1, cloud.rgb.astype(jnp.float32))
    payload = jnp.where(keep[:, None], jnp.concatenate(cols, axis=1), 0.0)
    sums = jax.ops.segment_sum(payload, seg, num_segments=cap + 1)[:cap]
    counts = sums[:, -1].astype(jnp.int32)
    vvalid = counts > 0
    denom = jnp.maximum(sums[:, -1:], 1.0)
    first_of_row = jnp.zeros((cap + 1,), jnp.int32).at[jnp.where(is_first & keep, seg, cap)].set(ar, mode="drop")
    vox_index = jnp.where(vvalid[:, None], idx[first_of_row[:cap]], 0)
    corner = origin + vox_index.astype(jnp.float32) * leaf32
    centroid = jnp.where(vvalid[:, None], corner + sums[:, :3] / denom, 0.0)
    rgb = None if cloud.rgb is None else jnp.where(vvalid[:, None], sums[:, 3:6] / denom, 0.0)
    return VoxelGrid(
        cloud=PointCloud(centroid, vvalid, rgb),
        counts=counts,
        voxel_index=vox_index,
        point_voxel=jnp.where(keep, seg, -1).astype(jnp.int32),
        num_voxels=jnp.minimum(total, cap).astype(jnp.int32),
        overflow=total > cap,
        range_ok=jnp.asarray(True),
    )


def voxel_down_sample(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    """Replace the points of each occupied voxel by their centroid.

    Args:
      cloud: ``n``-capacity cloud (metres); invalid or non-finite rows are ignored.
      cfg: :class:`VoxelConfig` (``convention`` and ``capacity`` are static: changing them recompiles).

    Returns:
      :class:`VoxelGrid` with output capacity ``cfg.capacity or n``.

    Vectorised, no Python loops: voxel membership by a hash table (``method="hash"``, a ``while_loop`` of
    scatter-min rounds, 2-3 rounds on real clouds) or one sort of packed int64 (voxel, point) keys
    (``method="sort"``), then one ``segment_sum`` for counts, positions and colours. Centroids are accumulated as offsets from each voxel's corner, which keeps
    float32 sums accurate to ~1e-7 m.
    """
    if cfg.method == "hash":
        return _voxel_hash(cloud, cfg)
    n = cloud.capacity
    cap = n if cfg.capacity is None else cfg.capacity
    idx, ok, offset, origin, leaf32 = _indices(cloud, cfg)
    perm, new, range_ok = _sorted_keys(idx, ok, n)
    s_ok = ok[perm]
    seg = jnp.cumsum(new.astype(jnp.int32)) - 1
    total = jnp.sum((new & s_ok).astype(jnp.int32))
    keep = s_ok & (seg < cap)
    seg = jnp.where(keep, seg, cap)  # sink row
    # one segment sum of [offset from the voxel corner (3), colour (3), 1]: float32 sums of small offsets are
    # accurate to ~1e-9 m, the corner is the same float32 value for every point of a voxel
    cols = [offset, ok[:, None].astype(jnp.float32)]
    if cloud.rgb is not None:
        cols.insert(1, jnp.where(ok[:, None], cloud.rgb.astype(jnp.float32), 0.0))
    payload = jnp.where(keep[:, None], jnp.concatenate(cols, axis=1)[perm], 0.0)
    sums = jax.ops.segment_sum(payload, seg, num_segments=cap + 1, indices_are_sorted=True)[:cap]
    counts = sums[:, -1].astype(jnp.int32)
    vvalid = counts > 0
    denom = jnp.maximum(sums[:, -1:], 1.0)
    vox_index = jax.ops.segment_max(jnp.where(keep[:, None], idx[perm], 0), seg, num_segments=cap + 1,
                                    indices_are_sorted=True)[:cap]
    vox_index = jnp.where(vvalid[:, None], vox_index, 0)
    corner = origin + vox_index.astype(jnp.float32) * leaf32  # the same float32 expression as per point
    centroid = jnp.where(vvalid[:, None], corner + sums[:, :3] / denom, 0.0)
    rgb = None if cloud.rgb is None else jnp.where(vvalid[:, None], sums[:, 3:6] / denom, 0.0)
    point_voxel = jnp.zeros((n,), jnp.int32).at[perm].set(jnp.where(keep, seg, -1), unique_indices=True)
    num = jnp.minimum(total, cap).astype(jnp.int32)
    return VoxelGrid(
        cloud=PointCloud(centroid, vvalid, rgb),
        counts=counts,
        voxel_index=vox_index,
        point_voxel=point_voxel,
        num_voxels=num,
        overflow=total > cap,
        range_ok=range_ok,
    )


def voxel_down_sample_checked(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    """:func:`voxel_down_sample` with boundary validation (ValueError for bad shapes / leaf / convention)."""
    if not isinstance(cloud, PointCloud):
        raise ValueError(f"cloud: expected a PointCloud, got {type(cloud).__name__}")
    check_array("cloud.xyz", cloud.xyz, ndim=2, dtype_kind="f")
    validate(cfg)
    return voxel_down_sample(cloud, cfg)


def shrink(cloud: PointCloud, capacity: int) -> PointCloud:
    """Keep the first ``capacity`` rows of a voxel-grid output (its valid rows come first), host-side.

    ``capacity`` is static (a new shape compiles anew): round ``num_voxels`` up, e.g. to a multiple of 4096, so
    later stages pay for the voxels, not the input's capacity. Rows beyond ``capacity`` are dropped.
    """
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity: expected a positive int, got {capacity!r}")
    rgb = None if cloud.rgb is None else cloud.rgb[:capacity]
    return PointCloud(cloud.xyz[:capacity], cloud.valid[:capacity], rgb)


def round_capacity(count: int, multiple: int = 4096) -> int:
    """``count`` rounded up to a positive multiple of ``multiple`` (a few static shapes instead of one per count)."""
    return max(multiple, -(-int(count) // multiple) * multiple)
