"""Pinhole camera, RGB-D frames, projection and back-projection.

Conventions (the whole package): camera frame x right, y down, z forward, metres. Pixel ``(u, v)``: u = column,
v = row, the centre of the top-left pixel is (0, 0). Images are HWC; ``rgb`` is uint8 in RGB order (OpenCV's BGR is
converted by the loaders). Depth is float32 metres along z with NaN for "no reading".

Projection is seed 001 eq. 2: ``u = fx x / z + cx``, ``v = fy y / z + cy``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, UInt8

from floorjax.core._checks import check_array
from floorjax.core.geometry import PointCloud


class Intrinsics(eqx.Module):
    """Pinhole intrinsics. ``fx fy cx cy`` are array leaves (pixels), so they can be differentiated or vmapped;
    ``width``/``height`` (pixels) are static because they set image shapes."""

    fx: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))
    fy: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))
    cx: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))
    cy: Float[Array, ""] = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32))
    width: int = eqx.field(static=True, default=640)
    height: int = eqx.field(static=True, default=480)

    @classmethod
    def kinect(cls) -> "Intrinsics":
        """The PCL grabber's Kinect intrinsics (fx = fy = 525, cx = 320, cy = 240, 640x480)."""
        return cls(525.0, 525.0, 320.0, 240.0, 640, 480)

    def matrix(self) -> Float[Array, "3 3"]:
        """The 3x3 camera matrix K."""
        z, o = jnp.zeros_like(self.fx), jnp.ones_like(self.fx)
        return jnp.stack(
            [jnp.stack([self.fx, z, self.cx]), jnp.stack([z, self.fy, self.cy]), jnp.stack([z, z, o])]
        )

    def to_dict(self) -> dict:
        return {
            "fx": float(self.fx), "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
            "width": self.width, "height": self.height,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(d["fx"], d["fy"], d["cx"], d["cy"], int(d["width"]), int(d["height"]))


def project(points: Float[Array, "*b 3"], intr: Intrinsics, *, min_depth: float = 1e-6):
    """Project camera-frame points (metres) to pixels (seed 001 eq. 2).

    Args:
      points: ``(..., 3)`` camera-frame points.
      intr: intrinsics.
      min_depth: points with ``z <= min_depth`` are behind the camera.

    Returns:
      ``(uv, in_front)``: ``uv (..., 2)`` pixel coordinates (column, row), zero where ``in_front`` is False;
      ``in_front (...)`` bool. Inside-the-image tests are left to :func:`in_image`.
    """
    z = points[..., 2]
    in_front = z > min_depth
    z_safe = jnp.where(in_front, z, 1.0)  # safe value before division: NaN-free gradients
    u = intr.fx * points[..., 0] / z_safe + intr.cx
    v = intr.fy * points[..., 1] / z_safe + intr.cy
    uv = jnp.stack([u, v], axis=-1)
    return jnp.where(in_front[..., None], uv, 0.0), in_front


def in_image(uv: Float[Array, "*b 2"], intr: Intrinsics) -> Bool[Array, "*b"]:
    """True where pixel coordinates fall on a pixel of the image (rounding to the nearest pixel centre)."""
    u, v = uv[..., 0], uv[..., 1]
    return (u > -0.5) & (u < intr.width - 0.5) & (v > -0.5) & (v < intr.height - 0.5)


def pixel_rays(uv: Float[Array, "*b 2"], intr: Intrinsics) -> Float[Array, "*b 3"]:
    """Viewing rays of pixel coordinates: ``((u - cx) / fx, (v - cy) / fy, 1)``, camera frame, scaled to z = 1.

    The one owner of rays from pixels: the point seen at pixel ``uv`` with z-depth ``z`` (metres) is
    ``z * pixel_rays(uv, intr)`` (:func:`back_project`); the rays of a whole image are
    ``pixel_rays(pixel_grid(intr.height, intr.width), intr)`` ``(h, w, 3)``.

    Args:
      uv: ``(..., 2)`` pixel coordinates (column, row; pixel centres at integers).
      intr: intrinsics.

    Returns:
      ``(..., 3)`` float32 directions (not unit length: z = 1).
    """
    uv = jnp.asarray(uv, jnp.float32)
    return jnp.stack([(uv[..., 0] - intr.cx) / intr.fx, (uv[..., 1] - intr.cy) / intr.fy, jnp.ones_like(uv[..., 0])], -1)


def back_project(uv: Float[Array, "*b 2"], depth: Float[Array, "*b"], intr: Intrinsics) -> Float[Array, "*b 3"]:
    """Inverse of :func:`project`: pixel ``(u, v)`` with z-depth (metres) -> camera-frame point ``z * ray(uv)``."""
    return pixel_rays(uv, intr) * jnp.asarray(depth)[..., None]


def pixel_grid(height: int, width: int) -> Float[Array, "h w 2"]:
    """Pixel centres ``(u, v)`` of an ``h x w`` image, shape ``(h, w, 2)``."""
    v, u = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32), indexing="ij")
    return jnp.stack([u, v], axis=-1)


def depth_to_points(depth: Float[Array, "h w"], intr: Intrinsics, *, max_depth: float = jnp.inf):
    """Back-project a depth image to an organized point grid.

    Returns ``(xyz (h, w, 3), valid (h, w))``; invalid pixels (NaN, <= 0, > max_depth) have xyz = 0.
    """
    h, w = depth.shape[-2:]
    valid = jnp.isfinite(depth) & (depth > 0) & (depth <= max_depth)
    d = jnp.where(valid, depth, 0.0)
    xyz = back_project(pixel_grid(h, w), d, intr)
    return jnp.where(valid[..., None], xyz, 0.0), valid


class RGBDFrame(eqx.Module):
    """One registered RGB-D frame.

    Fields:
      rgb: ``(h, w, 3)`` uint8, RGB order.
      depth: ``(h, w)`` float32 metres along the camera z axis, NaN = no reading.
      intrinsics: the camera (``width``/``height`` equal ``w``/``h``).
    """

    rgb: UInt8[Array, "h w 3"]
    depth: Float[Array, "h w"]
    intrinsics: Intrinsics

    def __check_init__(self):
        # shape-only checks: safe under jit/vmap (shapes are static); batched frames have extra leading axes
        check_array("rgb", self.rgb, dtypes=("uint8",))
        check_array("depth", self.depth, dtype_kind="f")
        if self.rgb.shape[-1] != 3 or self.rgb.shape[-3:-1] != self.depth.shape[-2:]:
            raise ValueError(f"rgb/depth: expected rgb (h, w, 3) and depth (h, w), got {self.rgb.shape} and {self.depth.shape}")
        if self.depth.shape[-2:] != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(
                f"intrinsics: width x height {self.intrinsics.width}x{self.intrinsics.height} does not match depth {self.depth.shape[-2:]}"
            )

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.depth.shape[-2:])

    def num_valid(self):
        """Number of pixels with a depth reading."""
        return jnp.sum(jnp.isfinite(self.depth) & (self.depth > 0))

    def to_cloud(self, *, max_depth: float = jnp.inf) -> PointCloud:
        """Organized frame -> fixed-capacity cloud of ``h*w`` points (row-major), colours as float RGB in [0, 1]."""
        xyz, valid = depth_to_points(self.depth, self.intrinsics, max_depth=max_depth)
        h, w = self.shape
        rgb = self.rgb.reshape(h * w, 3).astype(jnp.float32) / 255.0
        return PointCloud(xyz.reshape(h * w, 3), valid.reshape(h * w), rgb)


def frame_from_numpy(rgb: np.ndarray, depth_m: np.ndarray, intr: Intrinsics) -> RGBDFrame:
    """Build a frame from numpy arrays with boundary checks (depth 0 or negative becomes NaN)."""
    check_array("rgb", rgb, ndim=3, dtypes=("uint8",))
    check_array("depth", depth_m, ndim=2, dtype_kind="fui")
    d = np.asarray(depth_m, np.float32)
    d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
    return RGBDFrame(jnp.asarray(rgb), jnp.asarray(d), intr)
