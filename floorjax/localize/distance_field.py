"""Distance field of an occupancy map and its bilinear lookup (the ``D(.)`` of eq. 2 in paper 002).

Built once on the host (:meth:`DistanceField.from_map`): ``cv2.distanceTransform`` (L2, exact mask) of the
non-occupied cells gives, for every cell centre, the Euclidean distance (metres) to the centre of the nearest
occupied cell; occupied cells are 0 and unknown cells count as not occupied. Values are capped at ``max_distance``.

Lookup (traced, differentiable in the query point, hence in the pose): world point ``(x, y)`` -> continuous cell
coordinates ``u = (x - ox) / res - 0.5``, ``v = (y - oy) / res - 0.5`` (integers at cell centres, matching
:class:`~floorjax.core.occupancy.OccupancyMap`), then bilinear interpolation of the four surrounding cell centres.
Inside the map extent but beyond the outermost centres the edge value is used (``scipy.ndimage.map_coordinates``
``order=1, mode="nearest"``); points outside the map extent (and non-finite points) cost ``max_distance``.

Speed (issue 12/14, measured on the csail map, 2.8 M cells, with ``experiments/bench_localize.py``): the four
corners are read as four scalar gathers from the flattened field at ``i, i + 1, i + w, i + w + 1`` (``i = iv * w +
iu``) instead of one ``(2, 2)`` patch gather: XLA:CPU fuses scalar gathers into the surrounding elementwise loop
but runs a slice gather as a separate generic loop, and the flat form is 3-5x faster with bit-identical values.
:func:`lookup_nearest` reads one cell (the cell containing the point, no interpolation, not differentiable in the
point) for callers that need neither the gradient nor sub-cell accuracy (about 3x cheaper again).

Row pairs (issue 14): :class:`DistanceField` also holds ``pairs``, ``distance[iy, ix] + 1j * distance[iy, ix + 1]``
as one complex number per cell (built with the field; the last column pairs with itself), so a bilinear lookup
reads its four corners as **two** 64-bit gathers (at ``i`` and ``i + w``) instead of four 32-bit ones: the same
values bit for bit, cheaper robust likelihoods on XLA:CPU (whose gathers are scalar loads plus index clamping, so
their count is the cost), for three times the field's memory. Each pair is interpolated along its row by one
complex product, ``real((d0 + i d1) * (1 - fu - i fu)) = d0 (1 - fu) + d1 fu`` (the same values bit for bit): read
once, the gathers fuse into the surrounding loop (read as real and imaginary parts, XLA materialised each gather
in a loop of its own; ~15 % cheaper likelihoods).
"""

from __future__ import annotations

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Complex, Float

from floorjax.core._checks import check_array, check_range
from floorjax.core.occupancy import OCCUPIED, OccupancyMap
from floorjax.core.pose import Pose2


class DistanceField(eqx.Module):
    """Distance (metres) from each cell centre to the nearest occupied cell centre.

    Fields:
      distance: ``(h, w)`` float32 metres, ``distance[iy, ix]``, row 0 at the origin, capped at ``max_distance``.
      resolution: metres per cell (scalar leaf).
      origin: ``(2,)`` world ``(x, y)`` of the corner of cell ``(0, 0)`` (metres).
      max_distance: the cap, also the cost of a point off the map (metres, scalar leaf).
      has_occupied: scalar bool; False when the map had no occupied cell (then ``distance == max_distance``).
      pairs: ``(h, w)`` complex (complex64 for a float32 field), derived:
        ``distance[iy, ix] + 1j * distance[iy, min(ix + 1, w - 1)]`` (:func:`row_pairs`, module docstring); the
        constructor always rebuilds it from ``distance`` (a ``pairs`` argument is ignored, so
        ``dataclasses.replace`` stays consistent). :func:`lookup` reads it, so a gradient with respect to the
        field's values lands on ``pairs``, not ``distance``.
    """

    distance: Float[Array, "h w"]
    resolution: Float[Array, ""]
    origin: Float[Array, "2"]
    max_distance: Float[Array, ""]
    has_occupied: Bool[Array, ""]
    pairs: Complex[Array, "h w"]

    def __init__(self, distance, resolution, origin, max_distance, has_occupied, pairs=None):
        del pairs  # always rebuilt from ``distance`` (``dataclasses.replace`` passes the old one)
        self.distance = distance
        self.resolution = resolution
        self.origin = origin
        self.max_distance = max_distance
        self.has_occupied = has_occupied
        self.pairs = row_pairs(distance)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.distance.shape)

    @classmethod
    def from_map(cls, omap: OccupancyMap, *, max_distance: float | None = None) -> "DistanceField":
        """Host-side: the distance field of an occupancy map (``cv2.distanceTransform``, run once).

        Args:
          omap: the map (``grid`` 1 occupied / 0 free / -1 unknown), at least 2x2 cells.
          max_distance: cap in metres; default the largest distance in the map (the map diagonal when the map has
            no occupied cell). Off-map points cost this value.

        Returns:
          :class:`DistanceField` (same grid, resolution and origin as ``omap``).
        """
        grid = np.asarray(omap.grid)
        check_array("omap.grid", grid, ndim=2)
        h, w = grid.shape
        if h < 2 or w < 2:
            raise ValueError(f"omap.grid: expected at least 2x2 cells, got {grid.shape}")
        res = float(omap.resolution)
        check_range("omap.resolution", res, 0.0, lo_open=True)
        if abs(float(np.asarray(omap.origin)[2])) > 1e-9:
            raise ValueError("omap.origin: expected theta 0 (map_server maps are axis aligned), "
                             f"got {float(omap.origin[2])}")
        occ = grid == OCCUPIED
        has_occ = bool(occ.any())
        if has_occ:
            d = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)
            d *= np.float32(res)
            default_cap = float(d.max())
        else:
            default_cap = float(np.hypot(h, w) * res)
            d = np.full((h, w), default_cap, np.float32)
        cap = default_cap if max_distance is None else float(max_distance)
        check_range("max_distance", cap, 0.0, lo_open=True)
        d = np.minimum(d, np.float32(cap))
        return cls(
            distance=jnp.asarray(d),
            resolution=jnp.asarray(res, jnp.float32),
            origin=jnp.asarray(np.asarray(omap.origin)[:2], jnp.float32),
            max_distance=jnp.asarray(cap, jnp.float32),
            has_occupied=jnp.asarray(has_occ),
        )


def row_pairs(distance: Float[Array, "h w"]) -> Complex[Array, "h w"]:
    """``distance[..., ix] + 1j * distance[..., min(ix + 1, w - 1)]``, the layout of ``DistanceField.pairs``:
    complex128 for a float64 field, complex64 otherwise (float16 / bfloat16 upcast exactly)."""
    d = jnp.asarray(distance)
    d = d.astype(jnp.float64 if d.dtype == jnp.float64 else jnp.float32)
    return jax.lax.complex(d, jnp.concatenate([d[..., 1:], d[..., -1:]], axis=-1))


def lookup(field: DistanceField, xy: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    """Bilinear distance (metres) at world points ``xy (*n, 2)``; off-map or non-finite points -> ``max_distance``.

    Differentiable in ``xy`` (piecewise bilinear; gradient 0 off the map). Two scalar gathers per point from the
    flattened row pairs ``field.pairs`` (module docstring; scalar gathers fuse in XLA, unlike a ``(2, 2)`` patch
    gather).
    """
    h, w = field.distance.shape
    u = (xy[..., 0] - field.origin[0]) / field.resolution - 0.5
    v = (xy[..., 1] - field.origin[1]) / field.resolution - 0.5
    inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)  # False for NaN too
    u = jnp.where(inside, u, 0.0)  # safe value before the floor/cast
    v = jnp.where(inside, v, 0.0)
    iu = jnp.clip(jnp.floor(u), 0, w - 2)
    iv = jnp.clip(jnp.floor(v), 0, h - 2)
    fu = jnp.clip(u - iu, 0.0, 1.0)
    fv = jnp.clip(v - iv, 0.0, 1.0)
    flat = field.pairs.reshape(-1)
    # unsigned: 0 <= i and i + w < h * w (clipped above), so the gathers skip negative-index wrapping
    i = iv.astype(jnp.uint32) * jnp.uint32(w) + iu.astype(jnp.uint32)
    # the row interpolation as one complex product, real((d0 + i d1) (1 - fu - i fu)) = d0 (1 - fu) + d1 fu (the
    # same two products and one sum, bit for bit): each gathered pair is then read once, and XLA fuses the gathers
    # into the transform + bilinear loop instead of materialising them (~15 % cheaper lookups on XLA:CPU)
    rdt = jnp.result_type(jnp.real(flat).dtype, fu.dtype)  # float32, or float64 for float64 points / fields
    wt = jax.lax.complex((1 - fu).astype(rdt), (-fu).astype(rdt))

    def row(j):  # cell (iu, row) and its right neighbour in one load, interpolated along the row
        return jnp.real(flat.at[j].get(mode="promise_in_bounds") * wt)

    top = row(i)  # row iv
    bot = row(i + jnp.uint32(w))  # row iv + 1
    val = top * (1 - fv) + bot * fv
    return jnp.where(inside, val, field.max_distance)


def lookup_nearest(field: DistanceField, xy: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    """Distance (metres) of the cell containing each world point ``xy (*n, 2)`` (no interpolation); off-map or
    non-finite points -> ``max_distance``.

    The cell is ``(floor((x - ox) / res), floor((y - oy) / res))``, so at cell centres this equals :func:`lookup`
    and elsewhere differs from it by at most the field's change across one cell (``<= resolution * sqrt(2)``, the
    distance field being 1-Lipschitz). Piecewise constant: its gradient in ``xy`` is 0 (use :func:`lookup` to
    optimise a pose). One scalar gather per point.
    """
    h, w = field.distance.shape
    u = jnp.floor((xy[..., 0] - field.origin[0]) / field.resolution)
    v = jnp.floor((xy[..., 1] - field.origin[1]) / field.resolution)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)  # False for NaN too
    i = jnp.where(inside, v, 0.0).astype(jnp.uint32) * jnp.uint32(w) + jnp.where(inside, u, 0.0).astype(jnp.uint32)
    val = field.distance.reshape(-1).at[i].get(mode="promise_in_bounds")
    return jnp.where(inside, val, field.max_distance)


def point_distances(field: DistanceField, poses: Float[Array, "*p 3"], xy: Float[Array, "e 2"], *,
                    interpolation: str = "bilinear") -> Float[Array, "*p e"]:
    """``D(P_i^{pose})`` for every pose and point (metres): the per-point terms of eq. 2 (paper 002); robot-frame
    points ``xy (e, 2)`` go to the world through :meth:`floorjax.core.pose.Pose2.apply_many`.

    ``interpolation`` (static): ``"bilinear"`` (:func:`lookup`, the default) or ``"nearest"``
    (:func:`lookup_nearest`)."""
    world = Pose2(poses).apply_many(xy)
    if interpolation == "bilinear":
        return lookup(field, world)
    if interpolation == "nearest":
        return lookup_nearest(field, world)
    raise ValueError(f"interpolation: expected 'bilinear' or 'nearest', got {interpolation!r}")


def edge_cost(field: DistanceField, pose: Float[Array, "3"], xy: Float[Array, "e 2"], valid: Bool[Array, " e"]) -> Float[Array, ""]:
    """Eq. 2 of paper 002 for one pose: ``C = sum_i valid_i * D(R(theta) p_i + t)`` (metres, L1 sum).

    Differentiable in ``pose``; an empty edge set costs 0."""
    return jnp.sum(jnp.where(valid, point_distances(field, pose, xy), 0.0))
