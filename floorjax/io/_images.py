"""Image reading with errors that name the file (OpenCV underneath; BGR is converted to RGB)."""

from __future__ import annotations

import numpy as np

from floorjax.io._files import bad_file, require_file


def read_image_unchanged(path) -> np.ndarray:
    """The image as stored (OpenCV ``IMREAD_UNCHANGED``: colour in BGR order)."""
    import cv2

    p = require_file(path)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise bad_file(p, "not an image OpenCV can read (truncated or unknown format)")
    return img


def read_rgb8(path) -> np.ndarray:
    """``(h, w, 3)`` uint8 RGB; a grey image is repeated to three channels, alpha is dropped."""
    import cv2

    img = read_image_unchanged(path)
    if img.dtype != np.uint8:
        raise bad_file(path, f"colour image: expected 8-bit channels, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    raise bad_file(path, f"colour image: expected 1, 3 or 4 channels, got {img.shape[2]}")


def read_depth16(path) -> np.ndarray:
    """``(h, w)`` uint16 raw depth (one channel, 16 bit)."""
    img = read_image_unchanged(path)
    if img.ndim != 2:
        raise bad_file(path, f"depth image: expected one channel, got shape {img.shape}")
    if img.dtype != np.uint16:
        raise bad_file(path, f"depth image: expected uint16, got {img.dtype}")
    return img


def raw_depth_to_metres(raw: np.ndarray, scale: float) -> np.ndarray:
    """``raw * scale`` as float32 metres; 0 (no reading) becomes NaN."""
    d = raw.astype(np.float32) * np.float32(scale)
    d[raw == 0] = np.nan
    return d
