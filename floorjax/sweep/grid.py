"""Sweep grids over a stage's config fields: validation, expansion, and the static/traced split.

A config is an ``eqx.Module``. Its sweepable fields are found by walking the Module (nested Modules give dotted
keys such as ``model.k``):

* **static** fields (``eqx.field(static=True)``: grid size, colour space, rule) set shapes or Python branches;
  each distinct combination of static values is its own compiled function.
* **traced** fields (array leaves: thresholds, noise levels) are swept by ``vmap`` inside one compiled call.

A grid is either a Cartesian product (``{"threshold": [20, 30], "rule": ["algorithm", "text"]}``; the first key
varies slowest, as in ``itertools.product``) or an explicit list of points (``[{"threshold": 20}, ...]``, every
point with the same keys). Keys and values are checked before anything runs: an unknown key raises
``ValueError`` naming it and listing the valid ones; a value of the wrong type raises ``ValueError``.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class FieldInfo:
    """One sweepable config field.

    ``kind`` is ``"static"`` or ``"traced"``; ``default`` is the base config's value; for traced fields ``shape``
    and ``dtype`` are the leaf's; ``choices`` (static only, optional) restricts the allowed values.
    """

    key: str
    kind: str
    default: Any
    shape: tuple[int, ...] = ()
    dtype: Any = None
    choices: tuple | None = None


def _is_array(x) -> bool:
    return isinstance(x, (jax.Array, np.ndarray, np.generic))


def config_fields(config: eqx.Module, choices: Mapping[str, Sequence] | None = None) -> dict[str, FieldInfo]:
    """The sweepable fields of ``config``, keyed by (dotted) field name, in declaration order.

    Args:
        config: an ``eqx.Module`` (a stage's base config).
        choices: optional allowed values per static key (e.g. ``{"rule": ("algorithm", "text")}``).

    Returns:
        ``{key: FieldInfo}``. Fields holding ``None``, callables or other non-numeric leaves are not sweepable.
    """
    choices = dict(choices or {})
    out: dict[str, FieldInfo] = {}

    def walk(obj, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            val = getattr(obj, f.name, None)
            key = prefix + f.name
            if isinstance(val, eqx.Module):
                walk(val, key + ".")
                continue
            if f.metadata.get("static", False):
                if val is None or isinstance(val, (bool, int, float, str, tuple)):
                    ch = choices.get(key)
                    out[key] = FieldInfo(key, "static", val, choices=None if ch is None else tuple(ch))
            elif _is_array(val):
                arr = np.asarray(val)
                if arr.dtype.kind in "biuf":
                    out[key] = FieldInfo(key, "traced", val, tuple(arr.shape), arr.dtype)
            elif isinstance(val, numbers.Number) and not isinstance(val, bool):
                dt = np.asarray(val).dtype
                out[key] = FieldInfo(key, "traced", val, (), dt)

    if not isinstance(config, eqx.Module):
        raise ValueError(f"config: expected an equinox Module, got {type(config).__name__}")
    walk(config, "")
    return out


def _check_static_value(info: FieldInfo, v):
    d = info.default
    bad = None
    if isinstance(d, bool):
        if not isinstance(v, (bool, np.bool_)):
            bad = "bool"
        v = bool(v) if bad is None else v
    elif isinstance(d, int):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (numbers.Integral,)):
            bad = "int"
        else:
            v = int(v)
    elif isinstance(d, float):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
            bad = "float"
        else:
            v = float(v)
    elif isinstance(d, str):
        if not isinstance(v, str):
            bad = "str"
    elif isinstance(d, tuple):
        if isinstance(v, list):
            v = tuple(v)
        if not isinstance(v, tuple) or len(v) != len(d):
            bad = f"tuple of {len(d)} like {d!r}"
        else:
            items = []
            for a, b in zip(v, d):
                if isinstance(b, numbers.Integral) and not isinstance(b, bool):
                    if isinstance(a, bool) or not isinstance(a, numbers.Integral):
                        bad = f"tuple of {len(d)} ints like {d!r}"
                        break
                    items.append(int(a))
                elif isinstance(b, numbers.Real) and not isinstance(b, bool):
                    if isinstance(a, bool) or not isinstance(a, numbers.Real):
                        bad = f"tuple of {len(d)} numbers like {d!r}"
                        break
                    items.append(float(a))
                else:
                    items.append(a)
            v = tuple(items) if bad is None else v
    if bad is not None:
        raise ValueError(f"grid[{info.key!r}]: static field expects a {bad}, got {v!r} ({type(v).__name__})")
    if info.choices is not None and v not in info.choices:
        raise ValueError(f"grid[{info.key!r}]: expected one of {info.choices}, got {v!r}")
    return v


def _check_traced_value(info: FieldInfo, v):
    if isinstance(v, (str, bytes, bool, np.bool_)) or v is None:
        raise ValueError(f"grid[{info.key!r}]: traced field expects a number (shape {info.shape}), "
                         f"got {v!r} ({type(v).__name__})")
    try:
        arr = np.asarray(v)
    except Exception:  # noqa: BLE001 - anything not array-like is a type error at the boundary
        raise ValueError(f"grid[{info.key!r}]: traced field expects a number, got {type(v).__name__}") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"grid[{info.key!r}]: traced field expects a number, got {v!r} (dtype {arr.dtype})")
    if arr.shape != info.shape:
        raise ValueError(f"grid[{info.key!r}]: expected shape {info.shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"grid[{info.key!r}]: expected finite values, got {v!r}")
    if np.dtype(info.dtype).kind in "iu" and np.any(arr != np.round(arr)):
        raise ValueError(f"grid[{info.key!r}]: integer field expects whole numbers, got {v!r}")
    if arr.shape == ():
        return int(arr) if np.dtype(info.dtype).kind in "iu" else float(arr)
    return arr.astype(info.dtype)


@dataclass(frozen=True)
class Grid:
    """A validated, expanded sweep grid.

    Attributes:
        keys: swept keys, in grid order (the table's config columns).
        points: one dict per config, in sweep order (its index is the table's ``config`` column).
        fields: ``FieldInfo`` of every swept key.
    """

    keys: tuple[str, ...]
    points: tuple[dict, ...]
    fields: dict

    @property
    def static_keys(self) -> tuple[str, ...]:
        return tuple(k for k in self.keys if self.fields[k].kind == "static")

    @property
    def traced_keys(self) -> tuple[str, ...]:
        return tuple(k for k in self.keys if self.fields[k].kind == "traced")

    def __len__(self) -> int:
        return len(self.points)

    def static_groups(self) -> list[tuple[dict, list[int]]]:
        """``[(static values, [config indices])]`` in order of first appearance: one compiled function each."""
        groups: dict[tuple, list[int]] = {}
        reps: dict[tuple, dict] = {}
        for i, p in enumerate(self.points):
            sk = tuple((k, _hashable(p[k])) for k in self.static_keys)
            groups.setdefault(sk, []).append(i)
            reps.setdefault(sk, {k: p[k] for k in self.static_keys})
        return [(reps[sk], idx) for sk, idx in groups.items()]


def _hashable(v):
    if isinstance(v, np.ndarray):
        return (v.shape, tuple(v.ravel().tolist()))
    return v


def make_grid(config: eqx.Module, grid, choices: Mapping[str, Sequence] | None = None) -> Grid:
    """Validate ``grid`` against ``config`` and expand it.

    Args:
        config: the stage's base config (an ``eqx.Module``).
        grid: ``{key: [values...]}`` (Cartesian product, first key slowest), or a list of ``{key: value}``
            points (explicit), or an already built :class:`Grid` (returned as is). An empty dict means the
            base config alone.
        choices: allowed values for static keys (optional).

    Raises:
        ValueError: unknown key (the message lists the valid keys), wrong value type or shape, an empty value
            list, or explicit points with different keys.
    """
    if isinstance(grid, Grid):
        return grid
    fields = config_fields(config, choices)

    def check_key(k):
        if k not in fields:
            valid = ", ".join(f"{n} ({fi.kind})" for n, fi in fields.items())
            raise ValueError(f"grid: unknown key {k!r}; valid keys for {type(config).__name__}: {valid}")

    if isinstance(grid, Mapping):
        keys = tuple(grid.keys())
        values = []
        for k in keys:
            check_key(k)
            vs = grid[k]
            if isinstance(vs, (str, bytes)) or not isinstance(vs, (Sequence, np.ndarray)):
                vs = [vs]
            vs = list(vs)
            if not vs:
                raise ValueError(f"grid[{k!r}]: expected at least one value, got none")
            values.append([_check(fields[k], v) for v in vs])
        points = tuple(dict(zip(keys, combo)) for combo in itertools.product(*values))
    elif isinstance(grid, Sequence) and not isinstance(grid, (str, bytes)):
        if not grid:
            raise ValueError("grid: expected at least one point, got an empty list")
        keys = None
        pts = []
        for i, p in enumerate(grid):
            if not isinstance(p, Mapping):
                raise ValueError(f"grid[{i}]: expected a dict of field values, got {type(p).__name__}")
            for k in p:
                check_key(k)
            if keys is None:
                keys = tuple(p.keys())
            elif set(p.keys()) != set(keys):
                raise ValueError(f"grid[{i}]: every point needs the keys {keys}, got {tuple(p.keys())}")
            pts.append({k: _check(fields[k], p[k]) for k in keys})
        points = tuple(pts)
    else:
        raise ValueError(f"grid: expected a dict of value lists or a list of points, got {type(grid).__name__}")
    if not points:
        points = ({},)
    return Grid(keys=keys, points=points, fields={k: fields[k] for k in keys})


def _check(info: FieldInfo, v):
    return _check_static_value(info, v) if info.kind == "static" else _check_traced_value(info, v)


def _get_path(obj, key: str):
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _set_static(obj, parts: list[str], value):
    name = parts[0]
    if len(parts) > 1:
        value = _set_static(getattr(obj, name), parts[1:], value)
    try:
        return dataclasses.replace(obj, **{name: value})
    except TypeError:  # a Module with a custom __init__: copy and set the (frozen) field directly
        new = copy.copy(obj)
        object.__setattr__(new, name, value)
        return new


def with_static(config: eqx.Module, values: Mapping[str, Any]) -> eqx.Module:
    """``config`` with static (and/or any) fields replaced by ``values`` (dotted keys allowed)."""
    for k, v in values.items():
        config = _set_static(config, k.split("."), v)
    return config


def with_traced(config: eqx.Module, values: Mapping[str, Any]) -> eqx.Module:
    """``config`` with traced leaves replaced (works on tracers: uses ``eqx.tree_at``, never ``__init__``)."""
    if not values:
        return config
    keys = list(values)
    return eqx.tree_at(lambda c: [_get_path(c, k) for k in keys], config,
                       [jnp.asarray(values[k], dtype=jnp.asarray(_get_path(config, k)).dtype) for k in keys])


def linspace_values(lo: float, hi: float, n: int) -> list[float]:
    """``n`` evenly spaced values from ``lo`` to ``hi`` inclusive, rounded to 10 decimals so they print cleanly."""
    if n < 1:
        raise ValueError(f"n: expected >= 1, got {n}")
    if n == 1:
        return [float(lo)]
    return [round(float(v), 10) for v in np.linspace(lo, hi, n)]


def format_value(v) -> str:
    """Deterministic text of a config value for the table (floats by ``repr``, tuples as ``AxB``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        f = float(v)
        return repr(f) if math.isfinite(f) else str(f)
    if isinstance(v, tuple):
        return "x".join(format_value(a) for a in v)
    if isinstance(v, np.ndarray):
        return " ".join(format_value(a) for a in v.ravel().tolist())
    if v is None:
        return ""
    return str(v)
