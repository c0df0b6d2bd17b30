"""Boundary validation shared by every public wrapper.

Checks run in Python on static information (shapes, dtypes) and on concrete values only where the caller
passed concrete arrays; under ``jit``/``vmap`` value checks are skipped (shapes are still checked, they are static).
Every error names the argument, what was expected and what was received.
"""

from __future__ import annotations

from typing import Sequence

import jax
import numpy as np


def is_concrete(x) -> bool:
    """True when ``x`` holds real values (not a tracer), so value checks are possible."""
    return not isinstance(x, jax.core.Tracer)


def check_array(
    name: str,
    x,
    *,
    shape: Sequence[int | None | str] | None = None,
    ndim: int | Sequence[int] | None = None,
    dtype_kind: str | None = None,
    dtypes: Sequence[str] | None = None,
):
    """Validate shape/dtype of an array argument; return it unchanged.

    Args:
      name: argument name used in the message.
      x: the array (numpy, jax or tracer).
      shape: expected shape; ``None`` or a string (a dimension name) matches any size in that axis.
      ndim: expected rank (or ranks).
      dtype_kind: numpy dtype kinds accepted, e.g. ``"f"``, ``"fui"``, ``"u"``, ``"b"``.
      dtypes: exact dtype names accepted, e.g. ``("uint8",)``.
    """
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise ValueError(f"{name}: expected an array, got {type(x).__name__}")
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
        if x.ndim not in allowed:
            raise ValueError(f"{name}: expected rank {' or '.join(map(str, allowed))}, got shape {tuple(x.shape)}")
    if shape is not None:
        ok = len(shape) == x.ndim and all(
            (s is None or isinstance(s, str) or s == d) for s, d in zip(shape, x.shape)
        )
        if not ok:
            pretty = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name}: expected shape {pretty}, got {tuple(x.shape)}")
    if dtype_kind is not None and np.dtype(x.dtype).kind not in dtype_kind:
        raise ValueError(f"{name}: expected dtype kind in {dtype_kind!r}, got {x.dtype}")
    if dtypes is not None and str(x.dtype) not in dtypes:
        raise ValueError(f"{name}: expected dtype {' or '.join(dtypes)}, got {x.dtype}")
    return x


def check_finite(name: str, x):
    """Raise if a concrete array holds NaN/inf (skipped for tracers)."""
    if is_concrete(x) and not bool(np.all(np.isfinite(np.asarray(x)))):
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(np.asarray(x))))
        raise ValueError(f"{name}: expected finite values, got {bad} non-finite entries")
    return x


def check_range(name: str, value, lo=None, hi=None, *, lo_open=False, hi_open=False):
    """Raise if a concrete scalar/array leaves [lo, hi] (open ends optional); skipped for tracers."""
    if not is_concrete(value):
        return value
    v = np.asarray(value)
    bad = np.zeros(v.shape, bool)
    if lo is not None:
        bad |= (v <= lo) if lo_open else (v < lo)
    if hi is not None:
        bad |= (v >= hi) if hi_open else (v > hi)
    if np.any(bad) or np.any(np.isnan(v)):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(
            f"{name}: expected values in {lb}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{rb}, got {v if v.size < 8 else f'min {v.min()} max {v.max()}'}"
        )
    return value
