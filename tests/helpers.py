"""Test tolerances and comparisons (fail on NaN)."""

import numpy as np

F32 = dict(rtol=1e-4, atol=1e-4)
F64 = dict(rtol=1e-8, atol=1e-8)


def assert_close(actual, expected, rtol=1e-4, atol=1e-4, err_msg=""):
    a = np.asarray(actual)
    e = np.asarray(expected)
    assert np.all(np.isfinite(a)), f"non-finite values in result {err_msg}"
    np.testing.assert_allclose(a, e, rtol=rtol, atol=atol, err_msg=err_msg)
