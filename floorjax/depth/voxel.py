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

Output rows are in order of each voxel's first point (``method="hash"``) or sorted by voxel index (lexicographic ix,
iy, iz, ``method="sort"``); Open3D's order is a hash map's, so compare as sets.

Backends (``method="hash"``): on CPU the grid is computed by a native C++ kernel, an XLA FFI custom call
(``floorjax/depth/native/voxel_grid.cc``, built on first use into the compile-cache folder, see
:mod:`floorjax.depth.native`), which reproduces the pure-XLA hash path below: identical memberships, rows,
``counts``, ``voxel_index``, ``point_voxel``, ``num_voxels``, ``overflow``, ``packed`` and colours (the same float32
sums in the same point order); centroids within 1 float32 ulp (2.4e-7 m on the Kinect clouds: XLA:CPU contracts some
lanes of ``origin + index * leaf`` into fused multiply-adds, which portable C++ cannot follow). The pure-XLA path's
floor on XLA:CPU is its scatter / gather passes of the hash table (~2.3 ms on the Kinect clouds), the column build
+ scatter-add (~2.2 ms), the n-row output writes and two-thread overhead, which kept it at 0.7-1.0x Open3D's CPU
time on five_people after three sessions of work; the kernel does it in three plain loops, single-threaded.
Where the kernel is not available (``FLOORJAX_NO_NATIVE=1``, no compiler, a failed build) or on another platform
(``jax.lax.platform_dependent``: GPU keeps the XLA path) the pure-XLA path runs; :func:`backend` says which and why,
``VoxelConfig(backend="xla")`` asks for the XLA path. Differentiation: the native call has a JVP rule (centroid /
colour tangents = the voxel means of the input tangents, what the XLA path's derivative is), so ``jax.grad`` through
the centroids works on both backends (nothing in the repository differentiates through the voxel grid today).

Points with a non-finite coordinate are treated as invalid. Nothing here raises on data: an empty cloud
or a leaf that is not a positive finite number gives ``num_voxels = 0``; more voxels than the output capacity sets ``overflow`` and drops the last voxels.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.geometry import PointCloud
from floorjax.depth import native as _native

CONVENTIONS = ("open3d", "pcl")
BACKENDS = ("auto", "xla")


def _leaf_parts(leaf):
    """A float64 leaf as float32 ``hi`` and ``lo (2,)`` with ``hi + lo[0] + lo[1]`` = the double exactly."""
    if isinstance(leaf, jax.core.Tracer):
        return jnp.asarray(leaf, jnp.float32), jnp.zeros((2,), jnp.float32)
    l64 = np.float64(np.asarray(leaf))
    with np.errstate(invalid="ignore", over="ignore"):  # a non-finite leaf: NaN parts, an unusable leaf downstream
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
      method: ``"hash"`` (default: a linear-probing hash table of packed int32 voxel keys built with scatter-min
        rounds, rows in order of each voxel's first point; see ``VoxelGrid.packed`` for its fallback) or ``"sort"`` (one sort of packed int64 keys, rows in lexicographic voxel order)
        (static). Both give the same voxels; ``hash`` avoids XLA:CPU's slow sort.
      backend: ``"auto"`` (default: ``method="hash"`` on CPU runs the native kernel when :func:`backend` says
        ``"native"``) or ``"xla"`` (always the pure-XLA path) (static).
    """

    leaf: Float[Array, ""]
    leaf_lo: Float[Array, ""]
    convention: str = eqx.field(static=True)
    capacity: int | None = eqx.field(static=True)
    method: str = eqx.field(static=True)
    backend: str = eqx.field(static=True)

    def __init__(self, leaf=0.03, *, convention: str = "open3d", capacity: int | None = None, leaf_lo=None,
                 method: str = "hash", backend: str = "auto"):
        hi, lo = _leaf_parts(leaf)
        self.leaf = hi
        self.leaf_lo = lo if leaf_lo is None else jnp.broadcast_to(jnp.asarray(leaf_lo, jnp.float32), (2,))
        self.convention = convention
        self.capacity = capacity
        self.method = method
        self.backend = backend


def validate(cfg: VoxelConfig) -> VoxelConfig:
    """Boundary checks (ValueError naming the field)."""
    if cfg.convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {cfg.convention!r}")
    if cfg.method not in ("hash", "sort"):
        raise ValueError(f"method: expected 'hash' or 'sort', got {cfg.method!r}")
    if cfg.backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {cfg.backend!r}")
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
      packed: bool, ``method="hash"``: True when the voxels were grouped by their packed int32 key (the fast path:
        the occupied box has fewer than 2^31 - 2^11 cells, a 3 cm grid up to ~38 km a side, and at most 1/16 of the
        points collide in the first hash round); False when the slower fallback, a hash of the three indices, was
        taken (the same voxels, ~2x the time). Always True for ``method="sort"``. Native kernel (no slower path of
        its own: it groups by the packed key when the box fits, else by the three indices, at about the same cost):
        the XLA path's value, reproduced (the box fits the key, fewer than 2^27 points, and at most max(64, n / 16)
        points left unresolved by the XLA table's first round, evaluated per voxel), so a cloud reports the same
        flag on either backend; only the XLA round tag's limit (>= 2^13 probing rounds below 2^19 points) is not
        modelled (``_MAX_ROUNDS``, the tests' knob that forces it, selects the XLA path).
    """

    cloud: PointCloud
    counts: Int[Array, " c"]
    voxel_index: Int[Array, "c 3"]
    point_voxel: Int[Array, " n"]
    num_voxels: Int[Array, ""]
    overflow: Bool[Array, ""]
    range_ok: Bool[Array, ""]
    packed: Bool[Array, ""]


# ------------------------------------------------------------------------------------ grid indices
def voxel_indices(cloud: PointCloud, cfg: VoxelConfig):
    """Per-point voxel grid index ``(n, 3)`` int32 and the usable-point mask ``(n,)`` (valid and finite)."""
    g = _grid(cloud, cfg)
    return g.idx, g.ok


def _indices(cloud: PointCloud, cfg: VoxelConfig):
    """``(idx, ok, offset, origin, leaf32)`` of :func:`_grid` (kept for callers of the old helper)."""
    g = _grid(cloud, cfg)
    return g.idx, g.ok, g.offset, g.origin, g.leaf32


class _Grid(NamedTuple):
    idx: Int[Array, "n 3"]  # grid index per point (0 on unusable points)
    ok: Bool[Array, " n"]  # usable: valid, finite, leaf usable
    offset: Float[Array, "n 3"]  # point - its voxel's float32 corner (m), 0 on unusable points
    origin: Float[Array, " 3"]  # grid origin (m): the corner of voxel (0, 0, 0)
    leaf32: Float[Array, ""]  # float32 leaf (1 where the leaf is unusable)
    lo: Int[Array, " 3"]  # smallest occupied index per axis (the index of the cloud's min bound)
    dims: Int[Array, " 3"]  # occupied extent per axis in voxels (max - lo + 1; 1 for an empty cloud)


def _select_minmax(x, ok, block: int = 16):
    """Per-column min and max ``(3,)`` of the usable rows of ``x (n, 3)``: variadic reductions with a select
    combiner (no NaN propagation: unusable rows are +/-inf), first over blocks of ``block`` rows, then over the
    block results: ~3x faster on XLA:CPU than one reduction over the rows (and ~8x than ``jnp.min`` +
    ``jnp.max``). ``(+inf, -inf)`` when no row is usable."""

    def comb(a, b):
        return jnp.where(a[0] < b[0], a[0], b[0]), jnp.where(a[1] > b[1], a[1], b[1])

    init = (np.float32(np.inf), np.float32(-np.inf))
    lo = jnp.where(ok[:, None], x, jnp.inf)
    hi = jnp.where(ok[:, None], x, -jnp.inf)
    m = x.shape[0] - x.shape[0] % block  # the rows in whole blocks; the last < block rows join the second stage
    parts = jax.lax.reduce((lo[:m].reshape(-1, block, 3), hi[:m].reshape(-1, block, 3)), init, comb, (1,))
    lo = jnp.concatenate([parts[0], lo[m:]])
    hi = jnp.concatenate([parts[1], hi[m:]])
    return jax.lax.reduce((lo, hi), init, comb, (0,))


def _grid(cloud: PointCloud, cfg: VoxelConfig) -> _Grid:
    """Grid indices, usable mask, each point's offset from its voxel's corner (keeps float32 centroid sums
    accurate), the grid origin, the float32 leaf and the occupied index box.

    Open3D's index is evaluated in float64 (a local ``jax.enable_x64`` block, as Open3D does in C++: Kinect depths
    are whole millimetres, so with a 3 cm leaf many points lie exactly on voxel faces and float32 misassigns ~1 % of
    office1's points); PCL's in float32 like PCL. Only the elementwise index step is float64: the cloud's bounds
    are reduced in float32 (the min of float32 values is exact, and a float64 reduction is ~20x slower on
    XLA:CPU), and the box ``lo``/``dims`` comes from the same per-point expression applied to the bounds (floor of
    a rounded product or quotient is monotone, so it is the exact min / max index of the usable points).
    """
    f = _frame(cloud, cfg)
    xyz, ok, any_ok, index, origin, leaf32 = f.xyz, f.ok, f.any_ok, f.index, f.origin, f.leaf32
    lo, top = f.lo, f.top
    # the per-point index is computed inside a cond (true whenever a point is usable) so that XLA materializes the
    # int32 index once: left to itself it keeps the float64 quotient (2x the memory) and redoes the floor per use
    idx = jax.lax.cond(any_ok, lambda: jnp.where(ok[:, None], index(jnp.where(ok[:, None], xyz, 0.0)), 0),
                       lambda: jnp.zeros(xyz.shape, jnp.int32))
    # the same float32 corner expression is used per voxel (rows), so a voxel's offsets and its corner agree
    offset = jnp.where(ok[:, None], xyz - (origin + idx.astype(jnp.float32) * leaf32), 0.0)
    return _Grid(idx, ok, offset, origin, leaf32, lo, jnp.maximum(top - lo + 1, 1))


class _Frame(NamedTuple):
    xyz: Float[Array, "n 3"]  # float32 points
    ok: Bool[Array, " n"]  # usable: valid, finite, leaf usable
    any_ok: Bool[Array, ""]
    index: object  # float32 points (..., 3) -> int32 grid index (..., 3), the convention's expression
    index_alt: object  # the same function, written so that XLA cannot merge it with ``index`` (see _accumulate)
    origin: Float[Array, " 3"]  # grid origin (m): the corner of voxel (0, 0, 0)
    leaf32: Float[Array, ""]  # float32 leaf (1 where the leaf is unusable)
    lo: Int[Array, " 3"]  # index of the usable points' min bound (their smallest index per axis)
    top: Int[Array, " 3"]  # index of their max bound (their largest index per axis)


def _frame(cloud: PointCloud, cfg: VoxelConfig) -> _Frame:
    """The usable mask, the float32 bounds of the usable points and the convention's index expression (see
    :func:`_grid`)."""
    xyz = cloud.xyz.astype(jnp.float32)
    leaf_ok = jnp.isfinite(cfg.leaf) & (cfg.leaf > 0)  # a zero / negative / NaN leaf gives an empty grid, no NaN
    ok = cloud.valid & jnp.all(jnp.isfinite(xyz), axis=-1) & leaf_ok
    leaf32 = jnp.where(leaf_ok, cfg.leaf, 1.0)
    any_ok = jnp.any(ok)
    pmin, pmax = _select_minmax(xyz, ok)
    pmin = jnp.where(any_ok, pmin, 0.0)
    pmax = jnp.where(any_ok, pmax, 0.0)
    if cfg.convention == "pcl":
        inv = jnp.float32(1.0) / leaf32

        def index(p):  # PCL's int cast of out-of-range values is undefined; clamp into int32 (PCL rejects such)
            return jnp.clip(jnp.floor(p * inv), -(2.0**30), 2.0**30).astype(jnp.int32)

        origin = jnp.zeros((3,), jnp.float32)
        index_alt = index
    else:
        with jax.enable_x64(True):
            leaf = cfg.leaf.astype(jnp.float64) + cfg.leaf_lo[0].astype(jnp.float64) + cfg.leaf_lo[1].astype(jnp.float64)
            leaf = jnp.where(leaf_ok, leaf, 1.0)
            vmin = pmin.astype(jnp.float64) - leaf * 0.5  # Open3D: voxel_min_bound = min_bound - voxel_size * 0.5
            origin = vmin.astype(jnp.float32)

        # the divisor is written ``leaf + p * 0`` (exactly the leaf: the points are finite where evaluated) so that
        # it is no scalar broadcast: XLA turns a division by one into a multiplication by the reciprocal in some
        # computations (cond branches) and not in others, and the two can floor differently next to a voxel face;
        # a true division everywhere is Open3D's expression and keeps every evaluation of a point's index the same
        def index(p):
            with jax.enable_x64(True):
                p = p.astype(jnp.float64)
                return jnp.clip(jnp.floor((p - vmin) / (leaf + p * 0.0)), 0.0, 2.0**30).astype(jnp.int32)

        with jax.enable_x64(True):
            neg_vmin = leaf * 0.5 - pmin.astype(jnp.float64)  # exactly -vmin: round-to-nearest is sign-symmetric

        def index_alt(p):  # fl(p + (-vmin)) == fl(p - vmin): the same index, a different HLO expression
            with jax.enable_x64(True):
                p = p.astype(jnp.float64)
                return jnp.clip(jnp.floor((p + neg_vmin) / (leaf + p * 0.0)), 0.0, 2.0**30).astype(jnp.int32)

    return _Frame(xyz, ok, any_ok, index, index_alt, origin, leaf32, index(pmin), index(pmax))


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
    bits = _table_bits(n)  # >= 2n buckets: load factor <= 1/2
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


_EMPTY = np.int32(np.iinfo(np.int32).max)  # an empty bucket of the packed-key table (never a key)
# packed keys are < dims[0] * dims[1] * dims[2]; the box's cell count, a float32 product (two roundings, relative
# error < 2^-22), must stay below 2^31 - 1 (the empty bucket): compare it with 2^31 - 2^11
_KEY_LIMIT = float(2**31 - 2**11)
_TABLE_LOAD = 1.5  # table buckets per point, rounded up to a power of 2: 2^19 for the Kinect clouds (240-310k points)
_SLOTS_DIV = 16  # slots for the points left after the first hash round: n / 16 (the Kinect clouds leave 1.4-2.7 %)
_MAX_ROUNDS = None  # a cap on the probing rounds below the round tag's limit (tests set it to force the fallback)


def _table_bits(n: int) -> int:
    """log2 of the fallback hash table's size: >= 2n buckets (load <= 1/2 even if every point is its own voxel)."""
    return max(4, int(np.ceil(np.log2(2 * n + 1))))


def _packed_first(g: _Grid, n: int):
    """Group points by voxel with a linear-probing hash table of packed int64 entries, no sort.

    Each voxel has an int32 key, its mixed-radix index in the occupied box (``(rx * dy + ry) * dz + rz``, exact
    when the box has fewer than 2^31 - 2^11 cells, checked by the caller). A table entry packs
    ``(round << 31 + p) | (key << p) | point`` (``p`` bits for a point index): in round ``r`` every unresolved point
    scatter-mins its entry into bucket ``home(key) + r`` and reads the bucket back. The round tag makes an entry
    written in an earlier round smaller than any later one, so an occupied bucket is never taken over (no
    look-before-claim gather); among a round's claimants of an empty bucket the smallest key wins, and, as all
    points of a voxel probe in lockstep, the winning entry carries its voxel's first point. A point is resolved
    when the bucket holds its key.

    Round 0 runs over all points; the few left (those of voxels whose home bucket another voxel won: 1.4-2.7 % of
    the points of the Kinect clouds with a table of >= 1.5 n buckets) are compacted into ``n // 16`` slots and
    probe on in a ``while_loop`` over those slots only (2-3 more rounds on real clouds). One scatter and one gather
    per round.

    Returns ``(first (n,) int32, resolved)``: the first point of each point's voxel (n for unusable points) and
    False when more than ``n // 16`` points were left after round 0 (a cloud with about as many voxels as points)
    or the round tag ran out: ``first`` is then not to be used (the caller falls back to the index hash).
    """
    rel = g.idx - g.lo
    return _packed_first_keys((rel[:, 0] * g.dims[1] + rel[:, 1]) * g.dims[2] + rel[:, 2], g.ok, n)


def _packed_first_keys(key, ok, n: int, fallback=None):
    """:func:`_packed_first` given the packed int32 keys ``key (n,)`` (any value where not ``ok``).

    ``fallback``: a function returning ``first (n,)`` by another method, called (inside the branch that needs it)
    where the packed table does not resolve every point; None: ``first`` is then all n (not to be used). Each
    branch computes its own ``first`` (a pass-through of an outer value out of a ``cond`` costs a copy)."""
    bits = max(4, int(np.ceil(np.log2(_TABLE_LOAD * n + 1))))  # >= 1.5 n buckets: load <= 1 / 3 at 2 points per voxel
    size = 1 << bits
    pbits = max(1, int(np.ceil(np.log2(n + 1))))
    shift = 31 + pbits  # the round tag's position
    max_rounds = (1 << (63 - shift)) - 1
    if _MAX_ROUNDS is not None:
        max_rounds = min(max_rounds, _MAX_ROUNDS)
    slots = max(64, n // _SLOTS_DIV)
    home = ((key.astype(jnp.uint32) * jnp.uint32(0x9E3779B1)) >> jnp.uint32(32 - bits)).astype(jnp.int32)
    ar = jnp.arange(n, dtype=jnp.int32)
    with jax.enable_x64(True):
        empty = np.int64(np.iinfo(np.int64).max)
        point_mask = (1 << pbits) - 1

        def probe(table, key, home, pt, done, r):
            """One round for the points not ``done``: claim bucket ``home + r``, read it back."""
            b = jnp.where(done, size, (home + r) & (size - 1))  # resolved points write / read nowhere
            entry = (r.astype(jnp.int64) << shift) | (key.astype(jnp.int64) << pbits) | pt.astype(jnp.int64)
            table = table.at[b].min(entry, mode="drop")
            got = table.at[b].get(mode="fill", fill_value=empty)
            hit = ~done & (((got >> pbits) & 0x7FFFFFFF) == key.astype(jnp.int64))
            return table, hit, (got & point_mask).astype(jnp.int32)

        def rounds(table, key, home, pt, done, first):
            def body(state):
                table, done, first, r = state
                table, hit, f = probe(table, key, home, pt, done, r)
                return table, done | hit, jnp.where(hit, f, first), r + 1

            def cond(state):
                return jnp.any(~state[1]) & (state[3] < max_rounds)

            _, done, first, _ = jax.lax.while_loop(cond, body, (table, done, first, jnp.int32(1)))
            return first, jnp.all(done)

        table, hit, f0 = probe(jnp.full((size,), empty), key, home, ar, ~ok, jnp.int32(0))
        left = ok & ~hit
        if fallback is None:
            def fallback():
                return jnp.full((n,), n, jnp.int32)

        def compacted():
            slot = jnp.where(left, _cumsum_i32(left.astype(jnp.int32)) - 1, slots)
            pts = jnp.full((slots,), n, jnp.int32).at[slot].set(ar, mode="drop")  # n: an unused slot
            live = pts < n
            sub = jnp.where(live, pts, 0)
            f, resolved = rounds(table, key[sub], home[sub], sub, ~live, jnp.full((slots,), n, jnp.int32))
            return jax.lax.cond(resolved, lambda: (jnp.where(hit, f0, n).at[pts].set(f, mode="drop"), resolved),
                                lambda: (fallback(), resolved))

        def too_many():
            return fallback(), jnp.asarray(False)

        return jax.lax.cond(jnp.sum(left.astype(jnp.int32)) <= slots, compacted, too_many)


def _cumsum_i32(x):
    """Inclusive prefix sum of a 1-D int32 array of 0/1 flags as three levels of 64-wide triangular int8 x int8 ->
    int32 matmuls (exact integer arithmetic: the flags and the 64-wide block totals fit int8) instead of
    ``jnp.cumsum``, which XLA:CPU evaluates ~3x slower as an associative scan; the int8 matmul is ~2x faster than
    the same in float32 (measured at 307,200 flags). ``jnp.cumsum`` for up to 64 or from 2^31 elements."""
    m = x.shape[0]
    b = 64
    if m >= 2**31 or m <= b:
        return jnp.cumsum(x.astype(jnp.int32))
    tri = jnp.triu(jnp.ones((b, b), jnp.int8))

    def level(v):  # (k * b,) int8 in [0, b] -> inclusive int32 sums within blocks of b, and the block totals (k,)
        w = jnp.dot(v.reshape(-1, b), tri, preferred_element_type=jnp.int32)
        return w, w[:, -1]

    pad = (-m) % (b * b)
    w1, t1 = level(jnp.pad(x.astype(jnp.int8), (0, pad)))
    t1 = jnp.pad(t1, (0, (-t1.shape[0]) % b))
    w2, t2 = level(t1.astype(jnp.int8))  # block totals <= b = 64: exact in int8
    off2 = (jnp.cumsum(t2) - t2)[:, None]  # <= m / b^2 blocks: a short scan
    off1 = (w2 - t1.reshape(-1, b) + off2).reshape(-1)[: w1.shape[0]]
    return (w1 + off1[:, None]).reshape(-1)[:m]


def _columns(cols):
    """``jnp.concatenate(cols, axis=1)`` as a sum of zero-padded blocks: one elementwise fusion, where XLA:CPU's
    minor-axis concatenate is ~2x slower than the scatter it feeds (exact: the padding adds zeros)."""
    width = sum(c.shape[1] for c in cols)
    out, at = None, 0
    for c in cols:
        block = jnp.pad(c, ((0, 0), (at, width - at - c.shape[1])))
        out = block if out is None else out + block
        at += c.shape[1]
    return out


class _Keyed(NamedTuple):
    key: Int[Array, " n"]  # packed int32 voxel key (position in the occupied box), 0 on unusable points
    ok: Bool[Array, " n"]  # usable: valid, finite, leaf usable
    packed: Bool[Array, ""]  # the box has fewer than _KEY_LIMIT cells (the keys are exact)
    frame: _Frame
    lo: Int[Array, " 3"]  # the occupied box's smallest index per axis
    dims: Int[Array, " 3"]  # its extent per axis in voxels (the key's radices)


def _keyed(cloud: PointCloud, cfg: VoxelConfig) -> _Keyed:
    """The per-point packed int32 key, in one loop over the points (the float64 index is evaluated inside it and
    not kept; the corner offsets are computed where they are summed, see :func:`_accumulate`)."""
    f = _frame(cloud, cfg)
    ok = f.ok
    dims = jnp.maximum(f.top - f.lo + 1, 1)
    packed = dims[0].astype(jnp.float32) * dims[1].astype(jnp.float32) * dims[2].astype(jnp.float32) < _KEY_LIMIT
    rel = f.index(jnp.where(ok[:, None], f.xyz, 0.0)) - f.lo
    key = jnp.where(ok, (rel[:, 0] * dims[1] + rel[:, 1]) * dims[2] + rel[:, 2], 0)
    return _Keyed(key, ok, packed, f, f.lo, dims)


def _decode(key, lo, dims):
    """Grid index ``(c, 3)`` int32 of packed keys ``key (c,)`` (``(rx * dy + ry) * dz + rz`` plus ``lo``), in
    float64: ``floor((key + 1/2) / radix)`` is exact for keys below 2^50 (the quotient is at least ``1 / (2 radix)``
    from an integer, far more than the rounding of a division or of XLA's multiply by a reciprocal), and the
    products of integers below 2^53 are exact."""
    with jax.enable_x64(True):
        d = dims.astype(jnp.float64)
        radix = jnp.stack([d[1] * d[2], d[2], jnp.float64(1.0)])
        k = key.astype(jnp.float64)[:, None] + 0.5
        rel = jnp.floor(k / radix) - d * jnp.floor(k / (radix * d))
        return rel.astype(jnp.int32) + lo


def _voxel_hash(cloud: PointCloud, cfg: VoxelConfig, cap: int | None = None) -> VoxelGrid:
    n = cloud.capacity
    if cap is None:
        cap = n if cfg.capacity is None else cfg.capacity
    k = _keyed(cloud, cfg)
    ok = k.ok
    # the packed key needs the occupied box below 2^31 - 1 cells (a 3 cm grid over 38 x 38 x 38 km); beyond, the
    # hash of the three indices (slower: three compares per probe) gives the same voxels, flagged in ``packed``
    packed = k.packed
    if n < 2**27:  # the packed entry needs a point index of <= 27 bits (and leaves >= 5 bits of round tag)
        def fallback():
            return _hash_groups(_grid(cloud, cfg).idx, ok, n)

        # one cond per decision, each branch computing its own ``first`` (no pass-through copies)
        first, packed = jax.lax.cond(packed, lambda: _packed_first_keys(k.key, ok, n, fallback),
                                     lambda: (fallback(), jnp.asarray(False)))
    else:
        packed = jnp.asarray(False)
        first = _hash_groups(_grid(cloud, cfg).idx, ok, n)
    ar = jnp.arange(n, dtype=jnp.int32)
    is_first = ok & (first == ar)
    rows = _cumsum_i32(is_first.astype(jnp.int32)) - 1  # voxel rows in order of their first point
    total = rows[-1] + 1
    # the voxel rows are accumulated into min(cap, n / 4) rows when the voxels fit (the Kinect clouds' ~27-37k voxels
    # of ~240-310k rows do), zero-padded to cap: the same outputs as accumulating into cap rows (taken otherwise),
    # without the cap-row segment sum, gathers and divisions (under vmap the cond evaluates both)
    small = min(cap, _fast_capacity(n))
    outs = (jax.lax.cond(total <= small, lambda: _accumulate(cloud, k, rows, first, is_first, small, cap),
                         lambda: _accumulate(cloud, k, rows, first, is_first, cap, cap))
            if small < cap else _accumulate(cloud, k, rows, first, is_first, cap, cap))
    centroid, vvalid, rgb, counts, vox_index, point_voxel = outs
    return VoxelGrid(
        cloud=PointCloud(centroid, vvalid, rgb),
        counts=counts,
        voxel_index=vox_index,
        point_voxel=point_voxel,
        num_voxels=jnp.minimum(total, cap).astype(jnp.int32),
        overflow=total > cap,
        range_ok=jnp.asarray(True),
        packed=packed,
    )


def _fast_capacity(n: int) -> int:
    """Rows the hash path accumulates into when the voxels fit: n / 4 rounded up to a multiple of 4096."""
    return max(4096, -(-(n // 4) // 4096) * 4096)


def _accumulate(cloud: PointCloud, g: _Keyed, rows, first, is_first, c: int, cap: int):
    """Per-voxel outputs of the hash path, accumulated into ``c <= cap`` rows and zero-padded to ``cap``:
    ``(centroid, valid, rgb, counts, voxel_index, point_voxel)``; voxels of row >= c are dropped."""
    n = cloud.capacity
    ar = jnp.arange(n, dtype=jnp.int32)
    seg = jnp.where(g.ok, rows.at[first].get(mode="fill", fill_value=c), c)
    keep = g.ok & (seg < c)
    seg = jnp.where(keep, seg, c)
    # one segment sum (XLA:CPU's scatter costs per row far more than per column, up to 8 float32 columns: one
    # vector; 11 columns cost ~3x 8) of [offset from the voxel corner (3), colour (3), 1, point index if the point
    # is its voxel's first, else 0]: float32 sums of small offsets are accurate to ~1e-9 m; the last column sums
    # to the voxel's first point (one non-zero term, exact below 2^24 points). seg == c (unusable or dropped
    # points) is out of range: dropped
    # each point's offset from its voxel's float32 corner, computed here, inside the loop that builds the summed
    # columns (one pass over the points; a separate (n, 3) offset array costs a write and a read). ``index_alt``:
    # the key's ``index`` would be merged with this one by XLA, which then materializes their shared (n, 3) float64
    # quotient; the same float32 corner expression is used per voxel (rows), so a voxel's offsets and its corner agree
    f = g.frame
    xs = jnp.where(g.ok[:, None], f.xyz, 0.0)
    cols = [jnp.where(g.ok[:, None], xs - (f.origin + f.index_alt(xs).astype(jnp.float32) * f.leaf32), 0.0)]
    if cloud.rgb is not None:
        cols.append(cloud.rgb.astype(jnp.float32))
    cols.append(jnp.ones((n, 1), jnp.float32))
    if n < 2**24:
        cols.append(jnp.where(is_first, ar, 0).astype(jnp.float32)[:, None])
    sums = jax.ops.segment_sum(_columns(cols), seg, num_segments=c)
    k = 3 if cloud.rgb is None else 6
    count = sums[:, k]
    vvalid = count > 0
    if n < 2**24:
        first_of_row = sums[:, k + 1].astype(jnp.int32)
    else:  # the point index is not exact in float32: a scatter of its own
        first_of_row = jnp.zeros((c,), jnp.int32).at[jnp.where(is_first, seg, c)].set(ar, mode="drop")
    # each voxel's index: decoded from its first point's packed key (c rows of float64 arithmetic) when the keys are
    # exact, else the index of its first point (a (c, 3) gather and the float64 index); empty rows gather out of
    # range: zeros
    row_first = jnp.where(vvalid, first_of_row, n)

    def by_key():
        return jnp.where(vvalid[:, None], _decode(g.key.at[row_first].get(mode="fill", fill_value=0), g.lo, g.dims), 0)

    def by_point():
        return jnp.where(vvalid[:, None], f.index(f.xyz.at[row_first].get(mode="fill", fill_value=0.0)), 0)

    vox_index = jax.lax.cond(g.packed, by_key, by_point)
    inv = 1.0 / jnp.maximum(count, 1.0)[:, None]
    corner = f.origin + vox_index.astype(jnp.float32) * f.leaf32
    centroid = jnp.where(vvalid[:, None], corner + sums[:, :3] * inv, 0.0)
    rgb = None if cloud.rgb is None else sums[:, 3:6] * inv  # 0 on empty rows (zero sums)

    outs = (centroid, vvalid, rgb, count.astype(jnp.int32), vox_index)
    if c == cap:
        return outs + (jnp.where(keep, seg, -1).astype(jnp.int32),)
    outs = jax.lax.optimization_barrier(outs)  # (XLA:CPU drops the barrier before fusing: a no-op there)
    outs = tuple(None if x is None else _pad_rows(x, cap) for x in outs)
    return outs + (jnp.where(keep, seg, -1).astype(jnp.int32),)


def _pad_rows(x, rows: int):
    """``x (c, ...)`` zero-padded to ``rows`` rows, as a pad of the flattened array (the same row-major bytes):
    XLA:CPU's 2-D pad loop over a minor dimension of 3 is ~1.7x slower than the 1-D one (measured on (77824, 3) ->
    (307200, 3) float32, the per-row expression fused into either)."""
    if x.ndim == 1:
        return jnp.pad(x, (0, rows - x.shape[0]))
    width = int(np.prod(x.shape[1:]))
    return jnp.pad(x.reshape(-1), (0, (rows - x.shape[0]) * width)).reshape((rows,) + x.shape[1:])


# ------------------------------------------------------------------------------------ native backend
def backend() -> tuple[str, str]:
    """Which backend ``method="hash"`` with ``backend="auto"`` runs on the default device, and why:
    ``("native", path of the built kernel)`` or ``("xla", reason)`` (``FLOORJAX_NO_NATIVE`` set, no compiler, the
    build's error, or a non-CPU default device). The first call builds the kernel if it is not cached (seconds)."""
    ok, why = _native.load()
    if not ok:
        return "xla", why
    if jax.default_backend() != "cpu":
        return "xla", f"default device is {jax.default_backend()}: the native kernel is CPU-only"
    return "native", why


def _native_ready() -> bool:
    return _native.load()[0]


@functools.partial(jax.custom_jvp, nondiff_argnums=(5, 6))
def _native_call(xyz, valid, rgb, leaf, leaf_lo, convention: int, cap: int):
    n = xyz.shape[0]
    c3 = cap if rgb.shape[0] else 0
    shapes = (jax.ShapeDtypeStruct((cap, 3), jnp.float32), jax.ShapeDtypeStruct((cap,), jnp.bool_),
              jax.ShapeDtypeStruct((c3, 3), jnp.float32), jax.ShapeDtypeStruct((cap,), jnp.int32),
              jax.ShapeDtypeStruct((cap, 3), jnp.int32), jax.ShapeDtypeStruct((n,), jnp.int32),
              jax.ShapeDtypeStruct((), jnp.int32), jax.ShapeDtypeStruct((), jnp.bool_),
              jax.ShapeDtypeStruct((), jnp.bool_))
    call = jax.ffi.ffi_call(_native.VOXEL_TARGET, shapes, vmap_method="sequential")
    return tuple(call(xyz, valid, rgb, leaf, leaf_lo, convention=np.int32(convention)))


@_native_call.defjvp
def _native_call_jvp(convention, cap, primals, tangents):
    """Centroid / colour tangents: the means over each voxel of the input tangents (the XLA path's derivative:
    its corner terms cancel); the integer / boolean outputs have none."""
    out = _native_call(*primals, convention, cap)
    dxyz, _, drgb = tangents[:3]
    pv, counts = out[5], out[3]
    seg = jnp.where(pv >= 0, pv, cap)
    inv = (1.0 / jnp.maximum(counts, 1).astype(jnp.float32))[:, None]
    dcen = jnp.where(out[1][:, None], jax.ops.segment_sum(dxyz, seg, num_segments=cap) * inv, 0.0)
    drgb_out = (jax.ops.segment_sum(drgb, seg, num_segments=cap) * inv) if out[2].shape[0] else jnp.zeros_like(out[2])

    def zero(x):
        return np.zeros(x.shape, jax.dtypes.float0)

    return out, (dcen, zero(out[1]), drgb_out, zero(out[3]), zero(out[4]), zero(out[5]), zero(out[6]), zero(out[7]),
                 zero(out[8]))


def _voxel_native(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    """The hash path's outputs from the native kernel (see the module docstring)."""
    n = cloud.capacity
    cap = n if cfg.capacity is None else cfg.capacity
    xyz = cloud.xyz.astype(jnp.float32)
    rgb = jnp.zeros((0, 3), jnp.float32) if cloud.rgb is None else cloud.rgb.astype(jnp.float32)
    leaf = jnp.asarray(cfg.leaf, jnp.float32)
    leaf_lo = jnp.broadcast_to(jnp.asarray(cfg.leaf_lo, jnp.float32), (2,))
    cen, vvalid, vrgb, counts, vidx, pv, num, overflow, packed = _native_call(
        xyz, cloud.valid.astype(jnp.bool_), rgb, leaf, leaf_lo, 0 if cfg.convention == "open3d" else 1, cap)
    return VoxelGrid(cloud=PointCloud(cen, vvalid, None if cloud.rgb is None else vrgb), counts=counts,
                     voxel_index=vidx, point_voxel=pv, num_voxels=num, overflow=overflow,
                     range_ok=jnp.asarray(True), packed=packed)


def voxel_down_sample(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    """Replace the points of each occupied voxel by their centroid.

    Args:
      cloud: ``n``-capacity cloud (metres); invalid or non-finite rows are ignored.
      cfg: :class:`VoxelConfig` (``convention`` and ``capacity`` are static: changing them recompiles).

    Returns:
      :class:`VoxelGrid` with output capacity ``cfg.capacity or n``.

    Vectorised, no Python loops. ``method="hash"``: in one loop over the points, the grid index in float64 (Open3D)
    and from it each point's int32 key (the index's position in the occupied box); a linear-probing table of int64
    (round, key, point) entries built by scatter-min (one round over all points, then a ``while_loop`` over the few
    collided points compacted into n / 16 slots); voxel rows numbered by a prefix sum over each voxel's first point;
    one ``segment_sum`` of [offset from the voxel's corner, colour, 1, first point] per voxel (the offsets computed
    in the loop that builds these columns), into ``min(capacity, n / 4)`` rows when the voxels fit (zero-padded to
    the capacity: the same outputs as accumulating into ``capacity`` rows, which is done otherwise); each voxel's
    index decoded from its first point's key (c rows). Boxes or clouds the packed key cannot take fall back to a
    hash of the three indices (``packed`` False; each voxel's index is then its first point's).
    ``method="sort"``: one sort of packed int64 (voxel, point) keys, then ``segment_sum``. Centroids are
    accumulated as offsets from each voxel's corner, which keeps float32 sums accurate to ~1e-7 m.
    ``method="hash"``, ``backend="auto"`` on CPU: the native kernel (same outputs, see the module docstring and
    :func:`backend`), chosen at lowering time by ``jax.lax.platform_dependent`` (other platforms: the XLA path).
    """
    if cfg.method == "hash" and cfg.backend == "auto" and _MAX_ROUNDS is None and _native_ready():
        return jax.lax.platform_dependent(cloud, cfg, cpu=_voxel_native, default=_voxel_xla)
    return _voxel_xla(cloud, cfg)


def _voxel_xla(cloud: PointCloud, cfg: VoxelConfig) -> VoxelGrid:
    """The pure-XLA :func:`voxel_down_sample` (both methods)."""
    if cfg.method == "hash":
        n = cloud.capacity
        if n % 2:
            # an odd number of rows is padded with one invalid row (same outputs, point_voxel cut back to n): on
            # XLA:CPU with two threads, the loops over an odd number of points ran ~4x slower (the float64 key loop
            # 6.1 vs 1.6 ms for 239,075 vs 239,074 or 239,076 points; the whole call 20.0 vs 13.4 ms CPU time)
            rgb = None if cloud.rgb is None else jnp.pad(cloud.rgb, ((0, 1), (0, 0)))
            even = PointCloud(jnp.pad(cloud.xyz, ((0, 1), (0, 0))), jnp.pad(cloud.valid, (0, 1)), rgb)
            grid = _voxel_hash(even, cfg, cap=n if cfg.capacity is None else cfg.capacity)
            return grid._replace(point_voxel=grid.point_voxel[:n])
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
        packed=jnp.asarray(True),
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
