"""The persistent XLA compilation cache: a second run of the same command on the same shapes compiles nothing.

:func:`enable` points JAX's on-disk cache at a per-user folder (``$FLOORJAX_CACHE_DIR``, else
``$XDG_CACHE_HOME/floorjax/xla``, else ``~/.cache/floorjax/xla``). The command line and the demo call it unless
``--no-cache`` is given or ``FLOORJAX_NO_CACHE=1`` is set; a notebook can call it too. Only compilations that
took at least ``min_compile_seconds`` are stored (tiny programs cost more to write than to compile;
``$FLOORJAX_CACHE_MIN_COMPILE_S`` overrides the default 0.2 s, e.g. 0 to store every program).
"""

from __future__ import annotations

import os
from pathlib import Path


def default_dir() -> Path:
    """The cache folder the command line uses (see the module docstring)."""
    if os.environ.get("FLOORJAX_CACHE_DIR"):
        return Path(os.environ["FLOORJAX_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "floorjax" / "xla"


def disabled_by_env() -> bool:
    return os.environ.get("FLOORJAX_NO_CACHE", "").strip().lower() in ("1", "true", "yes")


def enable(path=None, *, min_compile_seconds: float | None = None) -> Path | None:
    """Turn the persistent compilation cache on at ``path`` (default :func:`default_dir`); returns the folder, or
    None when the folder cannot be created (then nothing changes: the run just compiles as usual).
    ``min_compile_seconds`` (default ``$FLOORJAX_CACHE_MIN_COMPILE_S``, else 0.2): only programs that took at least
    this long to compile are stored."""
    import jax

    if min_compile_seconds is None:
        env = os.environ.get("FLOORJAX_CACHE_MIN_COMPILE_S", "").strip()
        try:
            min_compile_seconds = float(env) if env else 0.2
        except ValueError:
            raise ValueError(f"FLOORJAX_CACHE_MIN_COMPILE_S: expected a number of seconds, got {env!r}") from None

    folder = Path(path) if path is not None else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
