"""Native CPU kernels (XLA FFI custom calls), built on demand with the system C++ compiler.

``voxel_grid.cc``: the ``method="hash"`` voxel grid of :mod:`floorjax.depth.voxel` in one C++ pass (the pure-XLA
path's floor on XLA:CPU is its scatter / gather passes; see that module). :func:`load` compiles it once per source,
jaxlib version and platform into ``<compile cache>/native`` (:func:`floorjax.core.compile_cache.default_dir`, i.e.
``$FLOORJAX_CACHE_DIR/native`` or ``~/.cache/floorjax/xla/native``), writing a temporary file and ``os.replace``-ing
it (concurrent builders are safe), loads it with ``ctypes`` and registers its handler for the CPU platform.

Nothing raises: with ``FLOORJAX_NO_NATIVE=1``, no compiler (``$CXX``, else ``c++`` / ``g++`` on ``PATH``), a failed
build or load, :func:`load` returns ``(False, reason)`` and the callers keep the pure-XLA path (visible through
:func:`floorjax.depth.voxel.backend`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from floorjax.core import compile_cache

VOXEL_TARGET = "floorjax_voxel_grid"
SOURCE = Path(__file__).with_name("voxel_grid.cc")
FLAGS = ("-O3", "-std=c++17", "-shared", "-fPIC", "-ffp-contract=off")  # no -march: the cache may be shared

_lock = threading.Lock()
_state: dict[str, tuple[bool, str]] = {}
_libs: list = []  # keep the loaded libraries alive


def disabled_by_env() -> bool:
    return os.environ.get("FLOORJAX_NO_NATIVE", "").strip().lower() in ("1", "true", "yes")


def _compiler() -> list[str] | None:
    cxx = os.environ.get("CXX", "").strip()
    if cxx:
        return shlex.split(cxx)
    for name in ("c++", "g++", "clang++"):
        found = shutil.which(name)
        if found:
            return [found]
    return None


def cache_dir() -> Path:
    return compile_cache.default_dir() / "native"


def library_path() -> Path:
    """Where the built kernel lives: keyed by a hash of the source, the flags, the jaxlib version and the platform."""
    import jaxlib

    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(repr((FLAGS, jaxlib.__version__, sys.platform, platform.machine())).encode())
    return cache_dir() / f"voxel_grid-{h.hexdigest()[:16]}.so"


def build(out: Path) -> None:
    """Compile ``voxel_grid.cc`` into ``out`` (a temporary name in the same folder, then ``os.replace``).
    Raises RuntimeError with the compiler's message on failure."""
    import jax

    cxx = _compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler ($CXX, c++, g++, clang++)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.stem + ".", suffix=".tmp.so", dir=out.parent)
    os.close(fd)
    try:
        cmd = [*cxx, *FLAGS, "-isystem", jax.ffi.include_dir(), str(SOURCE), "-o", tmp]
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            msg = (proc.stderr or proc.stdout).strip().splitlines()
            raise RuntimeError(f"build failed ({' '.join(cxx)} exited {proc.returncode}): "
                               f"{msg[-1] if msg else 'no output'}")
        os.replace(tmp, out)
    except (OSError, subprocess.SubprocessError) as e:
        raise RuntimeError(f"build failed: {e}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load() -> tuple[bool, str]:
    """Build (if needed), load and register the native voxel-grid kernel once per process.

    Returns ``(True, path of the library)`` or ``(False, why the pure-XLA path is used)``."""
    with _lock:
        if "voxel" not in _state:
            _state["voxel"] = try_load()
        return _state["voxel"]


def try_load(register: bool = True) -> tuple[bool, str]:
    """:func:`load` without its per-process memo (tests call it with a changed environment); ``register`` False
    builds and loads the library but registers nothing."""
    if disabled_by_env():
        return False, "FLOORJAX_NO_NATIVE is set"
    try:
        import jax

        path = library_path()
        if not path.exists():
            build(path)
        lib = ctypes.CDLL(str(path))
        if register:
            jax.ffi.register_ffi_target(VOXEL_TARGET, jax.ffi.pycapsule(lib.FloorjaxVoxelGrid), platform="cpu")
            _libs.append(lib)
        return True, str(path)
    except Exception as e:  # noqa: BLE001 - any failure means the XLA path, reported in the reason
        return False, str(e) or type(e).__name__
