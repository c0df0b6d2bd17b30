"""Colour spaces RGB, HSV and CIELAB in JAX, matching OpenCV's ``cv2.cvtColor`` (seed 001, section 3).

Conventions (checked against OpenCV 4.x/5.x in ``tests/test_colour.py``):

* Input images are RGB order (not OpenCV's BGR), HWC, either uint8 in [0, 255] or float in [0, 1].
* Float conversions (:func:`rgb_to_hsv`, :func:`rgb_to_lab`) follow OpenCV's float32 conventions:
  HSV: H in degrees [0, 360), S and V in [0, 1]; Lab: D65 white, sRGB gamma, L in [0, 100], a and b roughly
  [-127, 127]. They match ``cv2.cvtColor(float32, COLOR_RGB2HSV / COLOR_RGB2Lab)`` within 1e-3 relative.
* 8-bit conversions (:func:`convert_uint8`) follow OpenCV's 8-bit conventions: H = degrees / 2 in [0, 180),
  S = 255 S, V = 255 V; L = 255 L / 100, a + 128, b + 128. They match OpenCV within one level.
* :func:`features` gives the float32 features the colour models use: the 8-bit scale of each space
  (RGB 0..255; HSV H 0..180, S, V 0..255; Lab L*255/100, a+128, b+128) but *not* rounded, so the
  covariances are not quantised. Mahalanobis distances are invariant to per-channel affine rescaling, so only
  the (nonlinear) choice of space matters, not the scale. Hue is treated as a linear coordinate, as OpenCV
  and the paper do (its wrap at 0/180 is one source of HSV's larger distances, the paper's Fig. 11).

``space`` arguments are static strings from :data:`SPACES`; :func:`all_features` stacks every space so a
sweep over spaces stays inside one jit (index the leading axis).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, UInt8

from floorjax.core._checks import check_array

SPACES: tuple[str, ...] = ("rgb", "hsv", "lab")

# sRGB (D65) -> XYZ, OpenCV's coefficients (imgproc/src/color_lab.cpp: sRGB2XYZ_D65)
_RGB2XYZ = (
    (0.412453, 0.357580, 0.180423),
    (0.212671, 0.715160, 0.072169),
    (0.019334, 0.119193, 0.950227),
)
_WHITE_D65 = (0.950456, 1.0, 1.088754)
_LAB_T = 0.008856


def _check_space(space: str) -> str:
    if space not in SPACES:
        raise ValueError(f"space: expected one of {SPACES}, got {space!r}")
    return space


def _as_unit_float(rgb) -> Float[Array, "*b 3"]:
    """uint8 [0, 255] or float [0, 1] -> float32 [0, 1]."""
    rgb = jnp.asarray(rgb)
    if rgb.shape[-1:] != (3,):
        raise ValueError(f"rgb: expected shape (..., 3), got {tuple(rgb.shape)}")
    if rgb.dtype == jnp.uint8:
        return rgb.astype(jnp.float32) / 255.0
    check_array("rgb", rgb, dtype_kind="f")
    return rgb.astype(jnp.float32)


def rgb_to_hsv(rgb: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """Float RGB in [0, 1] -> HSV as OpenCV's float32 ``COLOR_RGB2HSV``: H degrees [0, 360), S, V in [0, 1].

    Grey pixels (max == min) get H = 0 and black pixels S = 0, as in OpenCV; no NaN for any input in range.
    """
    rgb = _as_unit_float(rgb)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    v = jnp.maximum(jnp.maximum(r, g), b)
    mn = jnp.minimum(jnp.minimum(r, g), b)
    diff = v - mn
    s = jnp.where(v > 0, diff / jnp.where(v > 0, v, 1.0), 0.0)
    dsafe = jnp.where(diff > 0, diff, 1.0)  # safe value before the division, then where
    h = jnp.where(
        v == r,
        60.0 * (g - b) / dsafe,
        jnp.where(v == g, 120.0 + 60.0 * (b - r) / dsafe, 240.0 + 60.0 * (r - g) / dsafe),
    )
    h = jnp.where(diff > 0, h, 0.0)
    h = jnp.where(h < 0, h + 360.0, h)
    return jnp.stack([h, s, v], axis=-1)


def _srgb_to_linear(c):
    return jnp.where(c <= 0.04045, c / 12.92, ((jnp.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4)


def _srgb_table() -> np.ndarray:
    """The sRGB -> linear curve at the 256 levels of uint8 input, evaluated in float64 and rounded once to
    float32 (so a lookup is the curve to within half an ulp for uint8 input; the float32 ``pow`` path is within
    a few ulps)."""
    c = np.arange(256, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


_SRGB_LUT = _srgb_table()


def _linear_rgb(rgb) -> Float[Array, "*b 3"]:
    """Linear RGB in [0, 1]: a 256-entry table lookup (gather) for uint8 input, the sRGB curve for float input."""
    rgb = jnp.asarray(rgb)
    if rgb.dtype == jnp.uint8:
        if rgb.shape[-1:] != (3,):
            raise ValueError(f"rgb: expected shape (..., 3), got {tuple(rgb.shape)}")
        return jnp.asarray(_SRGB_LUT)[rgb.astype(jnp.int32)]
    return _srgb_to_linear(_as_unit_float(rgb))


def fast_cbrt(t: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """Cube root of positive float32 ``t`` (callers clamp to ``t >= 0.008856``): a bit-level first guess
    (the float's exponent divided by 3, within ~5 %) and three Newton steps ``y -= (y^3 - t) / (3 y^2)``, all
    element-wise so XLA fuses and vectorises it (``jnp.cbrt`` is a scalar libm call per element on XLA:CPU).
    Relative error <= 2 float32 ulps for ``t`` in [1e-3, 1e3] (``tests/test_colour.py``)."""
    t = jnp.asarray(t, jnp.float32)
    i = jax.lax.bitcast_convert_type(t, jnp.int32)
    y = jax.lax.bitcast_convert_type(i // 3 + 709921077, jnp.float32)
    for _ in range(3):
        y2 = y * y
        y = y - (y2 * y - t) / (3.0 * y2)
    return y


def _lab_f(t):
    return jnp.where(t > _LAB_T, fast_cbrt(jnp.maximum(t, _LAB_T)), 7.787 * t + 16.0 / 116.0)


def rgb_to_lab(rgb: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """Float RGB in [0, 1] (or uint8 in [0, 255]) -> CIELAB (D65, sRGB gamma) as OpenCV's float32
    ``COLOR_RGB2Lab``: L in [0, 100].

    uint8 input takes the sRGB curve from a 256-entry table (:func:`_srgb_table`); the 3x3 product with the
    sRGB -> XYZ matrix (white point folded in) is unrolled into element-wise multiply-adds."""
    lin = _linear_rgb(rgb)
    r, g, b = lin[..., 0], lin[..., 1], lin[..., 2]
    xyz = [
        (m[0] / wp) * r + (m[1] / wp) * g + (m[2] / wp) * b for m, wp in zip(_RGB2XYZ, _WHITE_D65)
    ]
    fx, fy, fz = _lab_f(xyz[0]), _lab_f(xyz[1]), _lab_f(xyz[2])
    y = xyz[1]
    L = jnp.where(y > _LAB_T, 116.0 * fy - 16.0, 903.3 * y)
    a = 500.0 * (fx - fy)
    b = 200.0 * (fy - fz)
    return jnp.stack([L, a, b], axis=-1)


def features(rgb, space: str) -> Float[Array, "*b 3"]:
    """Colour features on the 8-bit scale of ``space`` (see the module docstring), float32, unrounded.

    Args:
      rgb: ``(..., 3)`` uint8 [0, 255] or float [0, 1], RGB order.
      space: static, one of ``"rgb" "hsv" "lab"``.

    Returns:
      ``(..., 3)`` float32: RGB 0..255; HSV (H/2, 255 S, 255 V); Lab (2.55 L, a + 128, b + 128).
    """
    _check_space(space)
    x = _as_unit_float(rgb)
    if space == "rgb":
        return x * 255.0
    if space == "hsv":
        hsv = rgb_to_hsv(x)
        return hsv * jnp.asarray([0.5, 255.0, 255.0], jnp.float32)
    lab = rgb_to_lab(rgb if jnp.asarray(rgb).dtype == jnp.uint8 else x)
    return lab * jnp.asarray([255.0 / 100.0, 1.0, 1.0], jnp.float32) + jnp.asarray([0.0, 128.0, 128.0], jnp.float32)


_LUMINANCE_AXES = {"rgb": (1.0, 1.0, 1.0), "hsv": (0.0, 0.0, 1.0), "lab": (1.0, 0.0, 0.0)}


def luminance_axis(space: str) -> Float[Array, " 3"]:
    """The unit direction of :func:`features` along which brightness moves in ``space``: the grey diagonal
    ``(1, 1, 1) / sqrt 3`` in RGB, V in HSV, L in Lab (static ``space``)."""
    u = np.asarray(_LUMINANCE_AXES[_check_space(space)], np.float32)
    return jnp.asarray(u / np.linalg.norm(u))


def all_features(rgb, spaces: tuple[str, ...] = SPACES) -> Float[Array, "s *b 3"]:
    """:func:`features` for every space in ``spaces`` (static), stacked on a new leading axis."""
    return jnp.stack([features(rgb, s) for s in spaces], axis=0)


def convert_uint8(rgb: UInt8[Array, "*b 3"], space: str) -> UInt8[Array, "*b 3"]:
    """uint8 RGB -> uint8 ``space`` as OpenCV's 8-bit ``cvtColor`` (within one level): hue is 0..179."""
    _check_space(space)
    check_array("rgb", rgb, dtypes=("uint8",))
    if space == "rgb":
        return jnp.asarray(rgb)
    f = features(rgb, space)
    q = jnp.floor(f + 0.5)
    if space == "hsv":
        q = q.at[..., 0].set(jnp.where(q[..., 0] >= 180.0, q[..., 0] - 180.0, q[..., 0]))
    return jnp.clip(q, 0, 255).astype(jnp.uint8)
