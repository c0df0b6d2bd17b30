"""Host-side file helpers shared by the loaders: errors that name the file, transparent gzip, atomic writes."""

from __future__ import annotations

import gzip
import os
import tempfile
import zlib
from pathlib import Path


def bad_file(path, problem: str, line: int | None = None) -> ValueError:
    """A ``ValueError`` whose message names the file (and line, 1-based) and the problem."""
    where = f"{path}" if line is None else f"{path}:{line}"
    return ValueError(f"{where}: {problem}")


def require_file(path) -> Path:
    """``Path(path)``; ``FileNotFoundError`` naming it when it is not a readable file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file")
    return p


def read_bytes(path) -> bytes:
    """The file's bytes, gunzipped when it is gzip (by magic number, not by name); truncated gzip -> ValueError."""
    p = require_file(path)
    data = p.read_bytes()
    if data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (EOFError, OSError, zlib.error) as e:
            raise bad_file(p, f"corrupt or truncated gzip data ({e})") from None
    return data


def read_text(path) -> str:
    """The file as text (gzip transparent); undecodable bytes -> ValueError."""
    data = read_bytes(path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            return data.decode("latin-1")
        except UnicodeDecodeError as e:  # pragma: no cover - latin-1 decodes everything
            raise bad_file(path, f"not a text file ({e})") from None


def atomic_write_bytes(path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, then rename: a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))
