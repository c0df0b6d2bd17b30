"""Depth noise of a structured-light sensor and the one definition of "on a plane".

Noise model (Kinect, Khoshelham & Elberink 2012): the depth ``z`` (metres, along the camera z axis) of a pixel
has the standard deviation ``sigma_z(z) = 1.425e-3 z^2``. A pixel's point is ``p = z r`` with ``r = (x/z, y/z,
1)`` its viewing ray (camera frame: x right, y down, z forward), so a depth error ``dz`` moves the point along
the ray and changes its distance to a plane ``n . p + d = 0`` (unit ``n``) by ``dz (n . r)``. The noise of
the point-to-plane distance is therefore

    sigma(p) = sigma_z(z) |n . r| = 1.425e-3 z^2 |n . (x/z, y/z, 1)| = 1.425e-3 z |n . p|        (metres)

and a point is **on the plane** when ``|n . p + d| <= base + num_sigmas * sigma(p)``: ``base`` covers what does
not grow with depth (flatness of the surface, the plane's own error), the second term lets far points, which
depth quantisation spreads over centimetres, stay on their plane. Every "on the floor" / inlier test of the
package uses :func:`plane_tolerance` with the caller's ``base`` and ``num_sigmas``:

* RANSAC inliers and refinement (:mod:`floorjax.depth.ransac`, ``RansacConfig.distance``, ``noise_sigmas`` 1
  when range-aware),
* the depth floor mask of a frame (:func:`floorjax.depth.planes.floor_mask`, 2 cm + 3 sigma),
* the training pixels of the colour model (:mod:`floorjax.colour.segment`, ``floor_tolerance`` + 3 sigma).

3 sigma (``3 x 1.425e-3 = 4.275e-3``) replaces the ``0.0043`` coefficient used before this module existed.

Evaluation truth should not be made with a method's own rule: a colour segmentation scored against the mask
:func:`on_plane` gives with the same tolerance as its training pixels partly measures its own input. Use an
independent truth (the synthetic renderer's floor labels, hand labels) where one exists and say so where the
depth-labelled floor is the only reference (the paper's protocol).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from floorjax.core.geometry import Plane

KINECT_SIGMA_COEFF = 1.425e-3
"""``sigma_z(z) = KINECT_SIGMA_COEFF * z^2`` (metres^-1; Khoshelham & Elberink 2012)."""


def depth_sigma(z: Float[Array, "*p"]) -> Float[Array, "*p"]:
    """Standard deviation (metres) of a Kinect depth reading at depth ``z`` (metres): ``1.425e-3 z^2``."""
    z = jnp.asarray(z, jnp.float32)
    return KINECT_SIGMA_COEFF * z * z


def plane_tolerance(xyz: Float[Array, "*p 3"], normal: Float[Array, "3"], base, num_sigmas) -> Float[Array, "*p"]:
    """Distance-to-plane tolerance (metres) of camera-frame points: ``base + num_sigmas * 1.425e-3 z |n . p|``.

    Args:
      xyz: ``(..., 3)`` camera-frame points (metres); rows without depth may hold anything finite (0 gives
        ``base``).
      normal: ``(3,)`` unit plane normal.
      base: depth-independent tolerance (metres).
      num_sigmas: how many sigma of the distance noise (module docstring) are added; 0 = a constant band.

    Returns:
      ``(...)`` float32 tolerances.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    n = jnp.asarray(normal, jnp.float32)
    sp = xyz[..., 0] * n[0] + xyz[..., 1] * n[1] + xyz[..., 2] * n[2]
    k = jnp.asarray(num_sigmas, jnp.float32) * KINECT_SIGMA_COEFF
    return jnp.asarray(base, jnp.float32) + k * xyz[..., 2] * jnp.abs(sp)


def on_plane(xyz: Float[Array, "*p 3"], valid: Bool[Array, "*p"], plane: Plane, base, num_sigmas) -> Bool[Array, "*p"]:
    """Points on ``plane``: valid, the plane valid, and ``|n . p + d| <=`` :func:`plane_tolerance`.

    Args:
      xyz: ``(..., 3)`` camera-frame points (metres). valid: ``(...)`` which points exist.
      plane: one camera-frame plane (unit normal). base, num_sigmas: as :func:`plane_tolerance`.
    """
    xyz = jnp.where(valid[..., None], jnp.asarray(xyz, jnp.float32), 0.0)
    n, d = plane.normal, plane.offset
    dist = jnp.abs(xyz[..., 0] * n[0] + xyz[..., 1] * n[1] + xyz[..., 2] * n[2] + d)
    return valid & plane.is_valid() & (dist <= plane_tolerance(xyz, n, base, num_sigmas))
