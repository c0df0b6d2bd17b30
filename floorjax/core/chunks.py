"""Memory-bounded maps over a leading axis: the one chunking idiom of floorjax.

A stage that scores many items at once (RANSAC hypotheses, particles) would materialise an ``items x points``
intermediate; :func:`chunked_map` bounds it to ``chunk x points`` by running ``lax.map`` over fixed-size chunks of
the items. Every config field that sets such a size is called ``chunk`` (static: it sets shapes).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def chunked_map(fn: Callable, xs, chunk: int):
    """``fn`` over the leading axis of ``xs`` in chunks of ``chunk`` items (``lax.map`` over the chunks).

    ``fn`` is *batched*: it maps a pytree of arrays with leading axis ``c`` to a pytree of arrays with leading
    axis ``c`` (wrap a per-item function in ``jax.vmap``). With ``n <= chunk`` items it is called once on all of
    them; otherwise ``xs`` is padded to a multiple of ``chunk`` by repeating its last item (so padding never feeds
    ``fn`` values it would not see anyway), reshaped to ``(n_chunks, chunk, ...)``, mapped, and the result trimmed
    back to ``n`` items. Equal to ``fn(xs)`` up to floating-point reassociation; pure, works under ``jax.jit`` and
    ``jax.vmap``.

    Args:
      fn: batched function ``xs[:c] -> ys[:c]``.
      xs: pytree of arrays sharing the leading size ``n``.
      chunk: items per chunk (a positive Python int, static).
    """
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise ValueError(f"chunk: expected a positive int, got {chunk!r}")
    leaves = jax.tree_util.tree_leaves(xs)
    if not leaves:
        raise ValueError("xs: expected at least one array")
    n = leaves[0].shape[0]
    if any(leaf.shape[:1] != (n,) for leaf in leaves):
        raise ValueError(f"xs: expected one leading size, got {[tuple(leaf.shape) for leaf in leaves]}")
    if n <= chunk:
        return fn(xs)
    pad = (-n) % chunk

    def split(x):
        if pad:
            x = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad, *x.shape[1:]))], axis=0)
        return x.reshape(-1, chunk, *x.shape[1:])

    ys = jax.lax.map(fn, jax.tree_util.tree_map(split, xs))
    return jax.tree_util.tree_map(lambda y: y.reshape(-1, *y.shape[2:])[:n], ys)


def chunk_for_budget(per_item: int, *, budget: int = 1 << 18, minimum: int = 8) -> int:
    """Items per chunk that keep ``chunk * per_item`` near ``budget`` elements (at least ``minimum``): the default
    when a config leaves ``chunk`` None."""
    return max(minimum, budget // max(int(per_item), 1))
