"""Ground edges: the floor region's boundary minus the field-of-view edges (paper 002, section 2.2).

The paper takes the concave hull of the floor points and drops the hull points that lie near the lines where
the field-of-view planes cut the ground. floorjax computes a vectorised equivalent on a fixed ground-frame grid:

1. **Rasterise** the floor points (ground frame, :class:`~floorjax.core.mount.GroundFrame`) into a grid of
   ``grid_x x grid_y`` cells of ``resolution`` metres, ``x`` in ``[x_min, x_min + grid_x res)`` forward and ``y``
   centred on the camera's foot. With ``splat="segments"`` (organised clouds, the default) the segments between
   4-adjacent floor pixels are sampled too (``samples`` points each, only where the two points are closer than
   ``max_gap_m``): far from the camera the floor pixels are further apart than a cell along the range, and the
   segments keep the region connected the way a mesh of the organised cloud would. ``splat="points"`` splats
   the points alone (unorganised clouds).
2. **Close** small holes (dropouts): ``close_iters`` binary dilations then erosions with a 3x3 window.
3. **Boundary** cells: floor cells with a non-floor 4-neighbour (outside the grid counts as non-floor). Each is
   placed half a cell outwards along its outward normal (the sum of the directions to its non-floor neighbours),
   so the point sits on the region's edge rather than at the boundary cell's centre.
4. **Field-of-view edges** are removed: cells closer than ``fov_margin_m`` to the intersection with the ground of
   one of the four image-border planes (the planes through the camera centre and the image border rays) or of
   the depth-range planes ``z_cam = min_depth_m`` / ``z_cam = max_depth_m`` (the sensor's range limits are planes
   too), closer than ``range_margin_m``.
5. Optionally (``drop_occluded``, needs the depth image) **occlusion edges** are removed: the probe point one
   ``probe_m`` outside the cell (along its outward normal, on the floor) is projected into the depth image;
   when the pixel there reads a depth more than ``occlusion_gap_m`` short of the probe's own depth, the floor
   beyond the boundary is hidden behind something nearer (the far side of an obstacle's shadow), not ended by
   an obstacle standing on the boundary, so the cell is dropped. Probes without a reading (no depth) are kept.
6. The kept points (at most ``capacity``, evenly subsampled in raster order when there are more) go into a
   fixed-capacity :class:`~floorjax.localize.edges.EdgePoints` in the **robot frame** (x forward, y left, metres)
   through the camera mount ``mount`` (the ground frame's pose in the robot frame; identity when the camera sits
   over the robot's origin looking straight ahead).

Everything is pure, fixed-shape and NaN-free: one frame per call (vmap over frames), no Python loop over
points or cells. Grid shape, capacity, ``samples``, ``close_iters``, ``splat`` and ``drop_occluded`` are
static; the metric knobs are array leaves.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from floorjax.core._checks import check_array, check_range
from floorjax.core.camera import Intrinsics, pixel_rays, project
from floorjax.core.mount import GroundFrame
from floorjax.core.pose import Pose2
from floorjax.localize.edges import EdgePoints

SPLATS = ("segments", "points")

_f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731

#: 4-neighbour offsets (dx, dy) in cells: +x, -x, +y, -y
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


class EdgeConfig(eqx.Module):
    """Ground-edge extraction settings (see the module docstring for the steps).

    Static: ``grid_x``, ``grid_y`` (cells forward / across), ``capacity`` (edge points out), ``samples`` (points per
    neighbour segment), ``close_iters``, ``splat`` (``"segments"`` or ``"points"``), ``drop_occluded``.
    Traced (metres unless said): ``resolution``, ``x_min`` (grid start ahead of the camera's foot),
    ``max_gap_m`` (longest neighbour segment splatted), ``fov_margin_m``, ``range_margin_m``, ``min_depth_m``,
    ``max_depth_m`` (the sensor's z-depth limits), ``probe_m``, ``occlusion_gap_m``, ``border_px`` (the image
    border planes pass this many pixels inside the outermost pixel centres' edge).
    """

    grid_x: int = eqx.field(static=True, default=96)
    grid_y: int = eqx.field(static=True, default=96)
    capacity: int = eqx.field(static=True, default=128)
    samples: int = eqx.field(static=True, default=6)
    close_iters: int = eqx.field(static=True, default=1)
    splat: str = eqx.field(static=True, default="segments")
    drop_occluded: bool = eqx.field(static=True, default=True)
    resolution: Float[Array, ""] = eqx.field(converter=_f32, default=0.05)
    x_min: Float[Array, ""] = eqx.field(converter=_f32, default=0.0)
    max_gap_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.4)
    fov_margin_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    range_margin_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.15)
    min_depth_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.45)
    max_depth_m: Float[Array, ""] = eqx.field(converter=_f32, default=4.0)
    probe_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.1)
    occlusion_gap_m: Float[Array, ""] = eqx.field(converter=_f32, default=0.25)
    border_px: Float[Array, ""] = eqx.field(converter=_f32, default=0.5)


def validate(cfg: EdgeConfig) -> EdgeConfig:
    """Boundary checks of a concrete :class:`EdgeConfig` (ValueError naming the field)."""
    for name in ("grid_x", "grid_y", "capacity", "samples"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"cfg.{name}: expected a positive int, got {v!r}")
    if not isinstance(cfg.close_iters, int) or cfg.close_iters < 0:
        raise ValueError(f"cfg.close_iters: expected a non-negative int, got {cfg.close_iters!r}")
    if cfg.splat not in SPLATS:
        raise ValueError(f"cfg.splat: expected one of {SPLATS}, got {cfg.splat!r}")
    check_range("cfg.resolution", cfg.resolution, 0.0, lo_open=True)
    for name in ("max_gap_m", "fov_margin_m", "range_margin_m", "min_depth_m", "probe_m", "occlusion_gap_m"):
        check_range(f"cfg.{name}", getattr(cfg, name), 0.0)
    check_range("cfg.max_depth_m", cfg.max_depth_m, 0.0, lo_open=True)
    return cfg


class GroundEdges(NamedTuple):
    """Result of :func:`extract_ground_edges` (one frame; a leading axis when vmapped).

    Fields:
      edges: :class:`~floorjax.localize.edges.EdgePoints` ``xy (capacity, 2)`` robot frame (m), ``valid``.
      floor: ``(grid_y, grid_x)`` bool floor grid after closing, ``floor[iy, ix]``.
      boundary: ``(grid_y, grid_x)`` bool boundary cells (before the FOV / occlusion filters).
      kept: ``(grid_y, grid_x)`` bool boundary cells that passed the filters.
      num_boundary: int32 boundary cells; num_kept: int32 cells kept (may exceed ``capacity``).
      overflow: bool, more kept cells than ``capacity`` (the output is an even subsample).
    """

    edges: EdgePoints
    floor: Bool[Array, "gy gx"]
    boundary: Bool[Array, "gy gx"]
    kept: Bool[Array, "gy gx"]
    num_boundary: Int[Array, ""]
    num_kept: Int[Array, ""]
    overflow: Bool[Array, ""]


def cell_centres(cfg: EdgeConfig) -> Float[Array, "gy gx 2"]:
    """Ground-frame ``(x, y)`` (m) of every cell centre, ``[iy, ix]``."""
    ix = jnp.arange(cfg.grid_x, dtype=jnp.float32)
    iy = jnp.arange(cfg.grid_y, dtype=jnp.float32)
    x = cfg.x_min + (ix + 0.5) * cfg.resolution
    y = (iy + 0.5 - cfg.grid_y / 2.0) * cfg.resolution
    yy, xx = jnp.meshgrid(y, x, indexing="ij")
    return jnp.stack([xx, yy], -1)


def _splat_points(points_g, mask, cfg: EdgeConfig):
    """Sample points (ground frame xy) with validity, ``(m, 2)``, ``(m,)``."""
    xy = points_g[..., :2]
    pts = [xy.reshape(-1, 2)]
    ok = [mask.reshape(-1)]
    if cfg.splat == "segments" and points_g.ndim == 3:
        t = (jnp.arange(1, cfg.samples + 1, dtype=jnp.float32) / (cfg.samples + 1))[:, None, None, None]
        for a, b, ma, mb in ((xy[:, :-1], xy[:, 1:], mask[:, :-1], mask[:, 1:]),
                             (xy[:-1], xy[1:], mask[:-1], mask[1:])):
            gap = jnp.linalg.norm(a - b, axis=-1)
            seg_ok = ma & mb & (gap <= cfg.max_gap_m)
            s = a[None] + t * (b - a)[None]
            pts.append(s.reshape(-1, 2))
            ok.append(jnp.broadcast_to(seg_ok[None], s.shape[:-1]).reshape(-1))
    return jnp.concatenate(pts), jnp.concatenate(ok)


def rasterise(points_g: Float[Array, "*s 3"], mask: Bool[Array, "*s"], cfg: EdgeConfig) -> Bool[Array, "gy gx"]:
    """Floor grid ``(grid_y, grid_x)``: cells holding at least one floor sample (see step 1), before closing."""
    xy, ok = _splat_points(points_g, mask, cfg)
    u = (xy[:, 0] - cfg.x_min) / cfg.resolution
    v = xy[:, 1] / cfg.resolution + cfg.grid_y / 2.0
    inside = ok & (u >= 0) & (u < cfg.grid_x) & (v >= 0) & (v < cfg.grid_y)
    ix = jnp.clip(jnp.floor(jnp.where(inside, u, 0.0)), 0, cfg.grid_x - 1).astype(jnp.int32)
    iy = jnp.clip(jnp.floor(jnp.where(inside, v, 0.0)), 0, cfg.grid_y - 1).astype(jnp.int32)
    counts = jnp.zeros(cfg.grid_y * cfg.grid_x, jnp.int32).at[iy * cfg.grid_x + ix].add(inside.astype(jnp.int32))
    return counts.reshape(cfg.grid_y, cfg.grid_x) > 0


def _window(grid, op, init, pad_value):
    g = jnp.pad(grid.astype(jnp.int32), 1, constant_values=pad_value)
    return jax.lax.reduce_window(g, init, op, (3, 3), (1, 1), "VALID") > 0


def close(grid: Bool[Array, "gy gx"], iters: int) -> Bool[Array, "gy gx"]:
    """Binary closing: ``iters`` 3x3 dilations then ``iters`` erosions (outside the grid: empty for the
    dilation, full for the erosion, so the closing never eats the grid's border)."""
    g = grid
    for _ in range(iters):
        g = _window(g, jax.lax.max, 0, 0)
    for _ in range(iters):
        g = _window(g, jax.lax.min, 1, 1)
    return g


def boundary_cells(floor: Bool[Array, "gy gx"]):
    """``(boundary (gy, gx) bool, outward (gy, gx, 2))``: floor cells with a non-floor 4-neighbour and the sum of
    the unit directions ``(dx, dy)`` towards their non-floor neighbours (outside the grid is non-floor)."""
    p = jnp.pad(floor, 1, constant_values=False)
    gy, gx = floor.shape
    outward = jnp.zeros((gy, gx, 2), jnp.float32)
    any_empty = jnp.zeros((gy, gx), bool)
    for dx, dy in _NEIGHBOURS:
        nb = p[1 + dy: 1 + dy + gy, 1 + dx: 1 + dx + gx]
        empty = ~nb
        any_empty = any_empty | empty
        outward = outward + empty[..., None] * jnp.array([dx, dy], jnp.float32)
    return floor & any_empty, outward


def fov_ground_lines(frame: GroundFrame, intr: Intrinsics, cfg: EdgeConfig) -> Float[Array, "6 3"]:
    """Lines ``a x + b y + c = 0`` (ground frame, m) where the image-border planes (left, right, top, bottom) and
    the depth-range planes (``z_cam = min_depth_m``, ``max_depth_m``) meet the ground, ``(6, 3)`` rows
    ``(a, b, c)``. A plane parallel to the ground gives ``a = b = 0`` (no line; distance treated as infinite)."""
    m = cfg.border_px
    u0, u1 = -0.5 + m, intr.width - 0.5 - m
    v0, v1 = -0.5 + m, intr.height - 0.5 - m
    corner = lambda u, v: pixel_rays(jnp.stack([jnp.asarray(u, jnp.float32), jnp.asarray(v, jnp.float32)]), intr)  # noqa: E731
    tl, tr, bl, br = corner(u0, v0), corner(u1, v0), corner(u0, v1), corner(u1, v1)
    # plane normals through the camera centre; sign irrelevant (distances are absolute)
    normals = jnp.stack([jnp.cross(tl, bl), jnp.cross(tr, br), jnp.cross(tl, tr), jnp.cross(bl, br)])
    rot, o = frame.rotation, frame.origin
    ng = normals @ rot.T  # (R m) for each plane
    border = jnp.concatenate([ng[:, :2], (normals @ o)[:, None]], axis=1)
    ez_g = rot[:, 2]  # camera z axis in the ground frame
    rng = jnp.stack([
        jnp.concatenate([ez_g[:2], (o[2] - cfg.min_depth_m)[None]]),
        jnp.concatenate([ez_g[:2], (o[2] - cfg.max_depth_m)[None]]),
    ])
    return jnp.concatenate([border, rng], axis=0)


def _line_distance(lines, xy):
    """``(gy, gx, 6)`` distances of points ``xy (gy, gx, 2)`` to the lines; inf for degenerate lines."""
    ab = jnp.linalg.norm(lines[:, :2], axis=-1)
    ok = ab > 1e-6
    num = jnp.abs(xy @ lines[:, :2].T + lines[:, 2])
    return jnp.where(ok, num / jnp.where(ok, ab, 1.0), jnp.inf)


def _select(mask_flat, xy_flat, capacity):
    """Up to ``capacity`` rows of ``xy_flat`` where ``mask_flat``, evenly spread over their raster order."""
    count = jnp.sum(mask_flat).astype(jnp.int32)
    cum = jnp.cumsum(mask_flat.astype(jnp.int32))
    j = jnp.arange(capacity, dtype=jnp.int32)
    take = jnp.minimum(count, capacity)
    # rank of the j-th selected element among the kept ones (0-based), evenly spaced when count > capacity
    rank = jnp.where(count > capacity, (j.astype(jnp.float32) * count / capacity).astype(jnp.int32), j)
    idx = jnp.searchsorted(cum, rank + 1, side="left", method="scan_unrolled")
    idx = jnp.clip(idx, 0, mask_flat.shape[0] - 1)
    valid = j < take
    return jnp.where(valid[:, None], xy_flat[idx], 0.0), valid, count


def extract_ground_edges(
    points_g: Float[Array, "*s 3"],
    mask: Bool[Array, "*s"],
    frame: GroundFrame,
    intr: Intrinsics,
    cfg: EdgeConfig,
    *,
    mount: Pose2 | None = None,
    depth: Float[Array, "h w"] | None = None,
) -> GroundEdges:
    """Ground edges of one frame (pure, fixed shapes; vmap over frames).

    Args:
      points_g: floor points in the **ground frame** (m): organised ``(h, w, 3)`` (pixel grid, for
        ``splat="segments"``) or ``(n, 3)``.
      mask: ``(h, w)`` / ``(n,)`` bool, the floor points.
      frame: the :class:`~floorjax.core.mount.GroundFrame` the points are expressed in (FOV lines, probes).
      intr: camera intrinsics.
      cfg: :class:`EdgeConfig`.
      mount: pose of the ground frame in the robot frame (``x, y`` m, ``theta`` rad); default identity.
      depth: ``(h, w)`` depth image (m, NaN = none) for the occlusion filter (ignored unless
        ``cfg.drop_occluded``; without it the filter is skipped).

    Returns:
      :class:`GroundEdges`.
    """
    check_array("points_g", points_g, dtype_kind="f")
    if points_g.shape[-1] != 3 or points_g.ndim not in (2, 3):
        raise ValueError(f"points_g: expected shape (h, w, 3) or (n, 3), got {tuple(points_g.shape)}")
    check_array("mask", mask, shape=points_g.shape[:-1], dtype_kind="b")
    points_g = jnp.where(mask[..., None], points_g, 0.0)
    floor = close(rasterise(points_g, mask, cfg), cfg.close_iters)
    boundary, outward = boundary_cells(floor)
    centres = cell_centres(cfg)
    on = jnp.linalg.norm(outward, axis=-1, keepdims=True)
    ok_n = on > 1e-6
    unit = jnp.where(ok_n, outward / jnp.where(ok_n, on, 1.0), 0.0)
    edge_xy = centres + 0.5 * cfg.resolution * unit

    lines = fov_ground_lines(frame, intr, cfg)
    dist = _line_distance(lines, edge_xy)
    near_fov = jnp.any(dist[..., :4] < cfg.fov_margin_m, axis=-1)
    near_range = jnp.any(dist[..., 4:] < cfg.range_margin_m, axis=-1)
    kept = boundary & ~near_fov & ~near_range

    if cfg.drop_occluded and depth is not None:
        check_array("depth", depth, shape=(intr.height, intr.width), dtype_kind="f")
        probe_g = centres + cfg.probe_m * unit
        probe_c = frame.ground_to_cam(jnp.concatenate([probe_g, jnp.zeros_like(probe_g[..., :1])], -1))
        uv, in_front = project(probe_c, intr)
        col = jnp.clip(jnp.round(uv[..., 0]), 0, intr.width - 1).astype(jnp.int32)
        row = jnp.clip(jnp.round(uv[..., 1]), 0, intr.height - 1).astype(jnp.int32)
        seen = depth[row, col]
        has = in_front & jnp.isfinite(seen)
        occluded = has & (jnp.where(has, seen, 0.0) < probe_c[..., 2] - cfg.occlusion_gap_m)
        kept = kept & ~occluded

    xy_flat = edge_xy.reshape(-1, 2)
    sel_xy, sel_valid, num_kept = _select(kept.reshape(-1), xy_flat, cfg.capacity)
    if mount is not None:
        sel_xy = mount.apply(sel_xy)
    sel_xy = jnp.where(sel_valid[:, None], sel_xy, 0.0)
    return GroundEdges(
        edges=EdgePoints(sel_xy.astype(jnp.float32), sel_valid),
        floor=floor, boundary=boundary, kept=kept,
        num_boundary=jnp.sum(boundary).astype(jnp.int32), num_kept=num_kept,
        overflow=num_kept > cfg.capacity,
    )
