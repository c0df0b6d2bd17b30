"""What a sweep *is*, written beside its table so that ``resume`` can refuse to mix two sweeps.

A fingerprint is a JSON-ready dict:

* ``stage``: the stage's name and the ``module:qualname`` of each of its functions (``evaluate``, ``init``,
  ``step``, ``prepare``, ``check``) and its flags (``keyed``, ``prepare_uses``);
* ``grid``: the swept keys, the number of configs and a SHA-256 of every config's printed values, in order;
* ``config``: every leaf of the base config and of the stage's ``params``, static and traced, by path
  (``config.pf.sigma``, ``params.max_speed``): small leaves by value, large arrays by dtype, shape and SHA-256;
* ``key``: the sweep key's implementation and data (keyed stages);
* ``settings``: what sets the table's float roundings (``vmap_block``);
* ``frames``: the frame ids (count and SHA-256 of the list) and, per frame id, the SHA-256 of the frame's content
  (the loader's output: every leaf's dtype, shape and bytes). Content hashes are recorded as frames are loaded.

:func:`differences` lists, in words, what differs between two fingerprints (an empty list: the same sweep).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import jax
import numpy as np

#: leaves with at most this many elements are recorded by value (readable messages), larger ones by hash
SMALL = 16


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else str(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def frame_hash(frame) -> str:
    """SHA-256 (hex) of a frame pytree's structure and every leaf's dtype, shape and bytes."""
    leaves, treedef = jax.tree_util.tree_flatten(frame)
    h = hashlib.sha256(str(treedef).encode())
    for x in leaves:
        a = np.ascontiguousarray(np.asarray(x))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    return h.hexdigest()


def _leaf_text(x) -> str:
    if isinstance(x, (jax.Array, np.ndarray, np.generic)):
        a = np.asarray(x)
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a = np.asarray(jax.random.key_data(x))
        if a.size <= SMALL:
            return f"{a.dtype.name}{list(a.shape)} {a.tolist()!r}"
        return f"{a.dtype.name}{list(a.shape)} sha256:{_digest(np.ascontiguousarray(a).tobytes())[:16]}"
    if callable(x):
        return f"callable {getattr(x, '__module__', '?')}:{getattr(x, '__qualname__', type(x).__name__)}"
    return repr(x)


def leaves(tree, prefix: str) -> dict[str, str]:
    """``{path: text}`` of every leaf of ``tree``: traced leaves (``jax.tree_util`` paths) and the static fields
    of every ``dataclass`` (equinox Module) inside it."""
    out: dict[str, str] = {}
    if tree is None:
        return out
    for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
        out[prefix + jax.tree_util.keystr(path)] = _leaf_text(x)

    def walk(obj, p):
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name, None)
                if f.metadata.get("static", False):
                    out[f"{p}.{f.name} (static)"] = _leaf_text(v)
                else:
                    walk(v, f"{p}.{f.name}")
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                walk(v, f"{p}[{i}]")
        elif isinstance(obj, dict):
            for k, v in obj.items():
                walk(v, f"{p}[{k!r}]")

    walk(tree, prefix)
    return out


def _fn(f) -> str | None:
    if f is None:
        return None
    return f"{getattr(f, '__module__', '?')}:{getattr(f, '__qualname__', type(f).__name__)}"


def make_fingerprint(stage, grid, config_text, frame_ids, *, key_meta: dict, settings: dict) -> dict:
    """The fingerprint of a sweep (see the module docstring; ``frames.hashes`` starts empty)."""
    pts = json.dumps([list(c) for c in config_text])
    return {
        "stage": {"name": stage.name, "evaluate": _fn(stage.evaluate), "init": _fn(stage.init),
                  "step": _fn(stage.step), "prepare": _fn(stage.prepare), "check": _fn(stage.check),
                  "keyed": bool(stage.keyed), "prepare_uses": list(stage.prepare_uses)},
        "grid": {"keys": list(grid.keys), "configs": len(config_text), "sha256": _digest(pts)},
        "config": {**leaves(stage.config, "config"), **leaves(stage.params, "params")},
        "key": key_meta.get("key"),
        "settings": dict(settings),
        "frames": {"count": len(frame_ids), "ids_sha256": _digest(json.dumps(list(frame_ids))), "hashes": {}},
    }


def _short(v, n: int = 120) -> str:
    s = json.dumps(v) if not isinstance(v, str) else v
    return s if len(s) <= n else s[: n - 3] + "..."


def differences(old: dict, new: dict, *, check_hashes: bool = True) -> list[str]:
    """What changed from ``old`` to ``new``, one phrase per difference (empty: the same sweep). Frame content
    hashes are compared for the frame ids both record (``check_hashes``)."""
    out = []
    for part in ("stage", "settings"):
        a, b = old.get(part) or {}, new.get(part) or {}
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out.append(f"{part} {k}: {_short(a.get(k))} -> {_short(b.get(k))}")
    go, gn = old.get("grid") or {}, new.get("grid") or {}
    if go.get("keys") != gn.get("keys"):
        out.append(f"grid keys: {go.get('keys')} -> {gn.get('keys')}")
    elif go.get("configs") != gn.get("configs"):
        out.append(f"grid: {go.get('configs')} configs -> {gn.get('configs')}")
    elif go.get("sha256") != gn.get("sha256"):
        out.append("grid: the configs' values differ")
    co, cn = old.get("config") or {}, new.get("config") or {}
    changed = [k for k in sorted(set(co) | set(cn)) if co.get(k) != cn.get(k)]
    for k in changed[:8]:
        out.append(f"{k}: {_short(co.get(k, '(absent)'))} -> {_short(cn.get(k, '(absent)'))}")
    if len(changed) > 8:
        out.append(f"... and {len(changed) - 8} more config leaves")
    if old.get("key") != new.get("key"):
        out.append(f"key: {_short(old.get('key'))} -> {_short(new.get('key'))}")
    fo, fn = old.get("frames") or {}, new.get("frames") or {}
    if fo.get("count") != fn.get("count"):
        out.append(f"frames: {fo.get('count')} -> {fn.get('count')}")
    elif fo.get("ids_sha256") != fn.get("ids_sha256"):
        out.append("frames: the frame ids differ")
    if check_hashes:
        ho, hn = fo.get("hashes") or {}, fn.get("hashes") or {}
        bad = [k for k in ho if k in hn and ho[k] != hn[k]]
        for k in bad[:5]:
            out.append(f"frame {k!r} content: sha256 {ho[k][:12]} -> {hn[k][:12]}")
        if len(bad) > 5:
            out.append(f"... and {len(bad) - 5} more frames' content")
    return out


__all__ = ["make_fingerprint", "frame_hash", "leaves", "differences"]
