"""Test tolerances and comparisons (fail on NaN)."""

import numpy as np

F32 = dict(rtol=1e-4, atol=1e-4)
F64 = dict(rtol=1e-8, atol=1e-8)


def assert_close(actual, expected, rtol=1e-4, atol=1e-4, err_msg=""):
    a = np.asarray(actual)
    e = np.asarray(expected)
    assert np.all(np.isfinite(a)), f"non-finite values in result {err_msg}"
    np.testing.assert_allclose(a, e, rtol=rtol, atol=atol, err_msg=err_msg)


def np_block_means(x, rows, cols):
    """Numpy reference: per-block means of the bottom half of ``x`` (H, W[, K]) cut into ``rows x cols`` blocks
    (PCAM's cells when the resize is the identity)."""
    b = x[x.shape[0] // 2:]
    e0 = (np.arange(rows + 1) * b.shape[0]) // rows
    e1 = (np.arange(cols + 1) * b.shape[1]) // cols
    return np.array([[b[e0[i]:e0[i + 1], e1[j]:e1[j + 1]].mean(axis=(0, 1)) for j in range(cols)]
                     for i in range(rows)])
