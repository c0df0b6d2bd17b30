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


def _hsv_channels(r, g, b) -> tuple[Float[Array, "*b"], Float[Array, "*b"], Float[Array, "*b"]]:
    """H (degrees), S and V (:func:`rgb_to_hsv`'s values) as three planar ``(...)`` arrays from planar float
    ``r, g, b`` on any common scale (V comes out on that scale: [0, 1] for unit floats, 0..255 for uint8 levels).
    One division for H (the hue sector's numerator and offset are selected first) and one for S."""
    v = jnp.maximum(jnp.maximum(r, g), b)
    mn = jnp.minimum(jnp.minimum(r, g), b)
    diff = v - mn
    s = jnp.where(v > 0, diff / jnp.where(v > 0, v, 1.0), 0.0)
    dsafe = jnp.where(diff > 0, diff, 1.0)  # safe value before the division, then where
    num = jnp.where(v == r, g - b, jnp.where(v == g, b - r, r - g))
    offset = jnp.where(v == r, 0.0, jnp.where(v == g, 120.0, 240.0))
    h = offset + 60.0 * num / dsafe
    h = jnp.where(diff > 0, h, 0.0)
    h = jnp.where(h < 0, h + 360.0, h)
    return h, s, v


def rgb_to_hsv(rgb: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """Float RGB in [0, 1] -> HSV as OpenCV's float32 ``COLOR_RGB2HSV``: H degrees [0, 360), S, V in [0, 1].

    Grey pixels (max == min) get H = 0 and black pixels S = 0, as in OpenCV; no NaN for any input in range.
    """
    x = _as_unit_float(rgb)
    return jnp.stack(_hsv_channels(x[..., 0], x[..., 1], x[..., 2]), axis=-1)


def _srgb_to_linear(c):
    return jnp.where(c <= 0.04045, c / 12.92, ((jnp.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4)


def _srgb_table() -> np.ndarray:
    """The sRGB -> linear curve at the 256 levels of uint8 input, evaluated in float64 and rounded once to
    float32: the reference :func:`_srgb_u8_to_linear` is checked against at every level (``tests/test_colour.py``)."""
    c = np.arange(256, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


_SRGB_LUT = _srgb_table()
# w^(-1/5) on w = (c + 0.055) / 1.055 in [w(11 / 255), 1]: a cubic least-squares first guess (within 2.9 %),
# highest power first (np.polyfit of w^-0.2 on 2,000 points of the interval, rounded to float32)
_SRGB_ROOT5_GUESS = (-1.265059471130371, 2.814563751220703, -2.319678544998169, 1.7548965215682983)


def _srgb_u8_to_linear(u: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """The sRGB curve at uint8 levels ``u`` (float32 0..255): ``u / (255 * 12.92)`` up to level 10, else
    ``w^2.4 = (w z)^3`` with ``w = (u / 255 + 0.055) / 1.055`` and ``z = w^(-1/5)`` from a cubic first guess and
    three Newton steps ``z <- z (6 - w z^5) / 5``: multiplications only, so XLA fuses it into its consumers
    (a 256-entry table gather costs XLA:CPU ~3 ns a lookup and stays a separate pass; the float ``pow`` an
    "expensive" libm call). Within 6 float32 ulps (6e-7 relative) of the float64 curve at every level (checked
    against :data:`_SRGB_LUT` at all 256 in ``tests/test_colour.py``)."""
    w = u * jnp.float32(1.0 / 269.025) + jnp.float32(14.025 / 269.025)
    z = jnp.float32(_SRGB_ROOT5_GUESS[0])
    for c in _SRGB_ROOT5_GUESS[1:]:
        z = z * w + jnp.float32(c)
    for _ in range(3):
        z2 = z * z
        z = z * (6.0 - w * (z2 * z2 * z)) * 0.2
    y = w * z
    return jnp.where(u > 10.5, y * y * y, u * jnp.float32(1.0 / (255.0 * 12.92)))


def _linear_rgb(rgb) -> tuple[Float[Array, "*b"], Float[Array, "*b"], Float[Array, "*b"]]:
    """Linear R, G, B in [0, 1] as three planar ``(...)`` arrays: :func:`_srgb_u8_to_linear` for uint8 input,
    the sRGB curve (``pow``) for float input."""
    rgb = jnp.asarray(rgb)
    if rgb.dtype == jnp.uint8:
        if rgb.shape[-1:] != (3,):
            raise ValueError(f"rgb: expected shape (..., 3), got {tuple(rgb.shape)}")
        return tuple(_srgb_u8_to_linear(rgb[..., i].astype(jnp.float32)) for i in range(3))
    lin = _srgb_to_linear(_as_unit_float(rgb))
    return lin[..., 0], lin[..., 1], lin[..., 2]


_CBRT_MAGIC = 0x548C2B4B  # bits of a first guess of t^(-1/3): MAGIC - bits(t) / 3 (within ~10 %)


def fast_cbrt(t: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """Cube root of positive float32 ``t`` (callers clamp to ``t >= 0.008856``) with multiplications only, so XLA
    fuses it with its producers and consumers into one vectorised loop (``jnp.cbrt`` is a scalar libm call per
    element on XLA:CPU; a division, integer or float, is an "expensive" op that XLA does not duplicate into
    several consumers, so a Newton iteration with divisions is split into many materialised passes).

    A bit-level first guess of ``z = t^(-1/3)`` (``MAGIC - bits(t) / 3``), three Newton steps
    ``z <- z (4 - t z^3) / 3``, then ``y = t z^2`` and one Newton step on ``y^3 = t`` with ``1 / (3 y^2)`` taken as
    ``z^2 / 3``. Relative error <= 2 float32 ulps for ``t`` in [1e-3, 1e3] (``tests/test_colour.py``)."""
    t = jnp.asarray(t, jnp.float32)
    i = jax.lax.bitcast_convert_type(t, jnp.int32)
    q = (i.astype(jnp.float32) * (1.0 / 3.0)).astype(jnp.int32)  # bits / 3 in float32: close enough for a guess
    z = jax.lax.bitcast_convert_type(jnp.int32(_CBRT_MAGIC) - q, jnp.float32)
    for _ in range(3):
        z = z * (4.0 - t * (z * z * z)) * (1.0 / 3.0)
    z2 = z * z
    y = t * z2
    return y - (y * y * y - t) * z2 * (1.0 / 3.0)


def _lab_f(t):
    return jnp.where(t > _LAB_T, fast_cbrt(jnp.maximum(t, _LAB_T)), 7.787 * t + 16.0 / 116.0)


def _lab_channels(rgb) -> tuple[Float[Array, "*b"], Float[Array, "*b"], Float[Array, "*b"]]:
    """CIELAB L, a, b (:func:`rgb_to_lab`'s values) as three planar ``(...)`` arrays."""
    r, g, b = _linear_rgb(rgb)
    xyz = [
        (m[0] / wp) * r + (m[1] / wp) * g + (m[2] / wp) * b for m, wp in zip(_RGB2XYZ, _WHITE_D65)
    ]
    fx, fy, fz = _lab_f(xyz[0]), _lab_f(xyz[1]), _lab_f(xyz[2])
    y = xyz[1]
    L = jnp.where(y > _LAB_T, 116.0 * fy - 16.0, 903.3 * y)
    return L, 500.0 * (fx - fy), 200.0 * (fy - fz)


def rgb_to_lab(rgb: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """Float RGB in [0, 1] (or uint8 in [0, 255]) -> CIELAB (D65, sRGB gamma) as OpenCV's float32
    ``COLOR_RGB2Lab``: L in [0, 100].

    uint8 input takes the sRGB curve from :func:`_srgb_u8_to_linear`; the 3x3 product with the
    sRGB -> XYZ matrix (white point folded in) is unrolled into element-wise multiply-adds; the cube root is
    :func:`fast_cbrt`."""
    return jnp.stack(_lab_channels(rgb), axis=-1)


def _feature_channels(rgb, space: str) -> tuple[Float[Array, "*b"], Float[Array, "*b"], Float[Array, "*b"]]:
    """:func:`features` as its three channels, each a planar ``(...)`` float32 array (the same values).

    The per-pixel consumers (:func:`floorjax.colour.gaussians.min_mahalanobis`) read one channel at a time: with
    the per-channel scale applied before :func:`features` stacks them, XLA resolves the stack + slice and fuses the
    conversion into the consumer instead of materialising and re-slicing the interleaved ``(..., 3)`` array."""
    _check_space(space)
    rgb = jnp.asarray(rgb)
    if space == "lab":
        L, a, b = _lab_channels(rgb if rgb.dtype == jnp.uint8 else _as_unit_float(rgb))
        return L * jnp.float32(255.0 / 100.0), a + 128.0, b + 128.0
    if rgb.dtype == jnp.uint8:
        # the 0..255 levels as floats: (u / 255) * 255 == u exactly in float32 for every uint8 u, and HSV's ratios
        # are scale-free (no division by 255 to materialise)
        if rgb.shape[-1:] != (3,):
            raise ValueError(f"rgb: expected shape (..., 3), got {tuple(rgb.shape)}")
        u = tuple(rgb[..., i].astype(jnp.float32) for i in range(3))
        if space == "rgb":
            return u
        h, s, v = _hsv_channels(*u)
        return h * 0.5, s * 255.0, v
    x = _as_unit_float(rgb)
    if space == "rgb":
        return tuple(x[..., i] * 255.0 for i in range(3))
    h, s, v = _hsv_channels(x[..., 0], x[..., 1], x[..., 2])
    return h * 0.5, s * 255.0, v * 255.0


def features(rgb, space: str) -> Float[Array, "*b 3"]:
    """Colour features on the 8-bit scale of ``space`` (see the module docstring), float32, unrounded.

    Args:
      rgb: ``(..., 3)`` uint8 [0, 255] or float [0, 1], RGB order.
      space: static, one of ``"rgb" "hsv" "lab"``.

    Returns:
      ``(..., 3)`` float32: RGB 0..255; HSV (H/2, 255 S, 255 V); Lab (2.55 L, a + 128, b + 128).
    """
    return jnp.stack(_feature_channels(rgb, space), axis=-1)


def feature_planes(rgb, space: str) -> tuple[Float[Array, "*b"], Float[Array, "*b"], Float[Array, "*b"]]:
    """:func:`features` as its three channels, each a planar ``(...)`` float32 array, bit-identical to
    ``features(rgb, space)[..., i]``, materialised (an ``optimization_barrier``): for callers that keep the features
    (the fit path, :func:`floorjax.colour.segment.fit_features`). XLA writes the three planes in one vectorised
    loop; computing the interleaved ``(..., 3)`` array instead costs 2-4x as much on XLA:CPU (each output element
    selects its channel, so the shared subexpressions are recomputed per channel and the loop is not vectorised).
    Per-pixel consumers that fuse the conversion (the labelling graph) should call :func:`features` instead.

    Args:
      rgb: ``(..., 3)`` uint8 [0, 255] or float [0, 1], RGB order.
      space: static, one of ``"rgb" "hsv" "lab"``.
    """
    return jax.lax.optimization_barrier(_feature_channels(rgb, space))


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
