"""Colour spaces against OpenCV's cvtColor (conventions in floorjax/colour.py's docstring)."""

import cv2
import jax
import numpy as np
import pytest
from helpers import assert_close

from floorjax.colour import spaces as colour


@pytest.fixture(scope="module")
def float_img():
    rng = np.random.default_rng(1)
    x = rng.random((24, 32, 3)).astype(np.float32)
    # corner cases: black, white, grey, primaries, a hue just below 360, very dark
    x[0, :8] = [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1e-3], [0.01, 0.02, 0.03]]
    return x


@pytest.fixture(scope="module")
def u8_img():
    rng = np.random.default_rng(2)
    u = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    u[0, :6] = [[0, 0, 0], [255, 255, 255], [128, 128, 128], [255, 0, 0], [0, 255, 0], [0, 0, 255]]
    return u


def test_hsv_float_matches_opencv(float_img):
    ref = cv2.cvtColor(float_img, cv2.COLOR_RGB2HSV)
    got = np.asarray(colour.rgb_to_hsv(float_img))
    # relative to each channel's range (H 360, S and V 1)
    err = np.abs(got - ref) / np.array([360.0, 1.0, 1.0])
    assert np.all(np.isfinite(got))
    assert err.max() < 1e-3


def test_lab_float_matches_opencv_exact_path(float_img):
    # OpenCV's linear-RGB path (COLOR_LRGB2Lab) evaluates the CIE formulas directly; feed it linearised sRGB
    lin = np.where(float_img <= 0.04045, float_img / 12.92, ((float_img + 0.055) / 1.055) ** 2.4).astype(np.float32)
    ref = cv2.cvtColor(lin, cv2.COLOR_LRGB2Lab)
    got = np.asarray(colour.rgb_to_lab(float_img))
    err = np.abs(got - ref) / np.array([100.0, 255.0, 255.0])
    assert err.max() < 1e-3


def test_lab_float_close_to_opencv_srgb_path(float_img):
    # COLOR_RGB2Lab interpolates a 3-D lookup table in OpenCV (fixed point), so it is ~0.4 units off the
    # formula; floorjax computes the formula. Bound the difference by OpenCV's table error.
    ref = cv2.cvtColor(float_img, cv2.COLOR_RGB2Lab)
    got = np.asarray(colour.rgb_to_lab(float_img))
    assert np.abs(got - ref).max() < 0.6


def test_uint8_hsv_within_one_level(u8_img):
    ref = cv2.cvtColor(u8_img, cv2.COLOR_RGB2HSV).astype(int)
    got = np.asarray(colour.convert_uint8(u8_img, "hsv")).astype(int)
    d = np.abs(got - ref)
    d[..., 0] = np.minimum(d[..., 0], 180 - d[..., 0])  # hue is circular: 0 and 179 are one level apart
    assert got[..., 0].max() < 180
    assert d.max() <= 1


def test_uint8_lab_within_one_level(u8_img):
    ref = cv2.cvtColor(u8_img, cv2.COLOR_RGB2Lab).astype(int)
    got = np.asarray(colour.convert_uint8(u8_img, "lab")).astype(int)
    d = np.abs(got - ref)
    # OpenCV's 8-bit Lab interpolates a table: a few very dark colours differ by 2 (measured over all 2^24
    # colours: 0.017 % of them, at most 3 levels, all with max(R, G, B) < 134)
    assert (d > 1).mean() < 1e-3
    assert d.max() <= 3
    dark = u8_img.max(axis=-1) < 134
    assert d[~dark].max() <= 1


def test_features_scale_conventions(u8_img):
    f = {s: np.asarray(colour.features(u8_img, s)) for s in colour.SPACES}
    assert_close(f["rgb"], u8_img.astype(np.float32))
    ref_hsv = cv2.cvtColor(u8_img.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV) * np.array([0.5, 255, 255])
    assert_close(f["hsv"], ref_hsv, rtol=1e-4, atol=2e-3)
    stacked = np.asarray(colour.all_features(u8_img))
    assert stacked.shape == (3, 64, 64, 3)
    assert_close(stacked[2], f["lab"])


def test_jit_equals_eager_and_vmap_equals_loop(u8_img):
    batch = np.stack([u8_img[:16, :16], u8_img[16:32, :16], u8_img[32:48, 16:32]])
    eager = np.stack([np.asarray(colour.features(batch[0], s)) for s in colour.SPACES])
    jitted = np.asarray(jax.jit(colour.all_features)(batch[0]))
    assert_close(jitted, eager, rtol=1e-5, atol=1e-4)
    vm = np.asarray(jax.jit(jax.vmap(colour.all_features))(batch))
    loop = np.stack([np.asarray(colour.all_features(im)) for im in batch])
    assert_close(vm, loop, rtol=1e-5, atol=1e-4)


def test_bad_input():
    with pytest.raises(ValueError, match="space"):
        colour.features(np.zeros((2, 2, 3), np.uint8), "yuv")
    with pytest.raises(ValueError, match="rgb"):
        colour.features(np.zeros((2, 2, 4), np.uint8), "rgb")
    with pytest.raises(ValueError, match="rgb"):
        colour.convert_uint8(np.zeros((2, 2, 3), np.float32), "hsv")
    with pytest.raises(ValueError, match="rgb"):
        colour.rgb_to_hsv(np.zeros((2, 3), np.int32))


def test_fast_cbrt_and_srgb_table():
    import jax.numpy as jnp

    t = np.geomspace(1e-3, 1e3, 20001).astype(np.float32)
    got = np.asarray(jax.jit(colour.fast_cbrt)(jnp.asarray(t))).astype(np.float64)
    assert np.max(np.abs(got / np.cbrt(t.astype(np.float64)) - 1.0)) < 2.5e-7  # about 2 float32 ulps
    # the uint8 table is the sRGB curve at the 256 levels (float64, rounded once)
    c = np.arange(256) / 255.0
    ref = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    assert np.max(np.abs(colour._SRGB_LUT - ref)) <= 6e-8
    # the multiply-only curve of the uint8 path is the float64 curve at every level within 6 float32 ulps
    lin = np.asarray(jax.jit(colour._srgb_u8_to_linear)(jnp.arange(256, dtype=jnp.float32))).astype(np.float64)
    assert lin[0] == 0.0
    assert np.max(np.abs(lin[1:] / ref[1:] - 1.0)) < 7e-7
    assert np.max(np.abs(lin - colour._SRGB_LUT) / np.spacing(colour._SRGB_LUT)) <= 6
    # uint8 (table) and float (curve) paths of the features agree
    u = np.random.default_rng(3).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    a = np.asarray(colour.features(u, "lab"))
    b = np.asarray(colour.features(u.astype(np.float32) / 255.0, "lab"))
    assert np.max(np.abs(a - b)) < 2e-4


@pytest.mark.parametrize("space", colour.SPACES)
def test_luminance_axis_is_where_greys_move(space):
    """Greys of every level differ only along ``luminance_axis`` (features of an 8-bit grey ramp, above the
    sRGB curve's linear toe), which is a unit vector."""
    ramp = np.repeat(np.arange(40, 256, 24, dtype=np.uint8)[:, None], 3, axis=1)
    f = np.asarray(colour.features(ramp, space), np.float64)
    d = f[1:] - f[0]
    u = np.asarray(colour.luminance_axis(space), np.float64)
    assert_close(np.linalg.norm(u), 1.0, rtol=1e-6)
    across = d - (d @ u)[:, None] * u[None]
    assert np.abs(across).max() < 1e-3 * np.abs(d).max() and (d @ u).min() > 0
    with pytest.raises(ValueError, match="space"):
        colour.luminance_axis("xyz")


_PLANES = jax.jit(colour.feature_planes, static_argnums=1)
_FEATURES = jax.jit(colour.features, static_argnums=1)


@pytest.mark.parametrize("space", colour.SPACES)
def test_feature_planes_are_features_bit_for_bit(u8_img, float_img, space):
    """feature_planes (the fit path's planar layout) == features' channels exactly, uint8 and float, jitted; uint8
    RGB features are the levels themselves (numpy)."""
    for img in (u8_img, float_img):
        want = np.asarray(_FEATURES(img, space))
        got = [np.asarray(p) for p in _PLANES(img, space)]
        assert all(g.shape == img.shape[:-1] and g.dtype == np.float32 for g in got)
        np.testing.assert_array_equal(np.stack(got, axis=-1).view(np.uint32), want.view(np.uint32))
    if space == "rgb":
        np.testing.assert_array_equal(np.asarray(_FEATURES(u8_img, "rgb")), u8_img.astype(np.float32))
        np.testing.assert_array_equal(np.asarray(colour.features(float_img, "rgb")), float_img * np.float32(255))
