"""Files in, device work out: threaded image decoding overlapped with jitted work on chunks of frames, through
reusable 64-byte-aligned host buffers (no extra host -> device copy on CPU).

Three pieces, usable on their own:

* :func:`decode_images`: ``read(path)`` for every path in a ``concurrent.futures.ThreadPoolExecutor`` (OpenCV's
  ``imread`` / ``imdecode`` release the GIL, so the decoders run in parallel), at most ``prefetch`` files ahead
  of the consumer (bounded memory), results in the order of ``paths``. A file that cannot be read raises a
  ``ValueError`` / ``FileNotFoundError`` naming it (or, with ``errors="return"``, is yielded as the exception).
* :func:`map_chunks`: stacks consecutive same-shape images into chunks of up to ``chunk`` frames, each copied into
  one of ``depth`` reusable aligned buffers, and calls ``fn`` on each chunk as soon as it is full **without waiting
  for the result** (JAX dispatch is asynchronous), so the device works on chunk ``i`` while the decoder threads
  and this loop fill chunk ``i + 1``. A buffer is refilled only after the call that read it has finished.
  :func:`map_stack` is the same for a numpy stack already in memory (the chunks of an aligned stack are views:
  no copy at all).
* :func:`host_aligned` / :func:`device_frames`: a stack as a C-contiguous 64-byte-aligned numpy array (the input
  itself when it already is one, else one copy into a fresh aligned buffer), and that as a jax array: on the CPU
  backend ``jax.device_put`` (and a jitted call) *aliases* an aligned C-contiguous numpy array instead of copying
  it, and copies a misaligned one through a much slower path (measured in ``experiments/bench_pcam.py``).

The chunk buffers come from a small pool (at most ``POOL_MAX_BYTES``): a stream takes them, and gives them back
when it is finished and all the work that read them is done, so the next stream of the same shape writes into
memory that is already mapped (a fresh buffer costs a page fault per 4 KiB on first write).

Why aligned buffers: numpy's allocator returns addresses that are 16 mod 64 for large arrays, so every numpy stack
a user hands to a jitted function is copied by XLA's host-to-device path (about 4x slower than ``np.copyto`` into
a warm buffer on this machine). The aliasing is only legal while nobody writes the buffer; the reusable buffers
here are written only after the device work that read them is finished (``jax.block_until_ready`` on its
result), and the arrays handed to ``fn`` must not be kept by it (its *results* may be kept).

Host-side only (threads, numpy, ``jax.device_put``); nothing here is traced.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ALIGN = 64  # bytes: what XLA:CPU needs to alias a host buffer


def default_workers() -> int:
    """Decoder threads by default: the CPU count (at least 1, at most 8)."""
    return max(1, min(8, os.cpu_count() or 1))


@dataclass
class StreamStats:
    """What a stream spent its time on (seconds; filled in while the stream runs).

    ``workers``: decoder threads. ``decode_s``: time the decoder threads spent in ``read`` (summed over threads, so
    it can exceed the wall time). ``decode_wait_s``: time the consumer waited for a decoded image (decoding not
    hidden behind other work). ``dispatch_s``: time in the calls of ``fn`` (tracing and compilation included: a
    jitted call returns before its work is done). ``device_wait_s``: time spent waiting for device results before
    reusing a buffer or at the end. ``copy_s``: copying frames into the aligned buffers. ``chunks`` / ``frames``:
    how many went through."""

    workers: int = 0
    decode_s: float = 0.0
    decode_wait_s: float = 0.0
    dispatch_s: float = 0.0
    device_wait_s: float = 0.0
    copy_s: float = 0.0
    chunks: int = 0
    frames: int = 0
    _t: list = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        return {"workers": self.workers, "decode_s": self.decode_s, "decode_wait_s": self.decode_wait_s,
                "dispatch_s": self.dispatch_s, "device_wait_s": self.device_wait_s, "copy_s": self.copy_s,
                "chunks": self.chunks, "frames": self.frames}


# ----------------------------------------------------------------------------------------------------------------
# aligned host buffers


def aligned_empty(shape, dtype=np.uint8, align: int = ALIGN) -> np.ndarray:
    """An uninitialised C-contiguous array whose data starts on an ``align``-byte boundary."""
    dtype = np.dtype(dtype)
    shape = tuple(int(s) for s in shape)
    n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    buf = np.empty(n + align, np.uint8)
    start = (-buf.ctypes.data) % align
    return buf[start : start + n].view(dtype).reshape(shape)


def is_aligned(a: np.ndarray, align: int = ALIGN) -> bool:
    """True when ``a`` is C-contiguous and its data starts on an ``align``-byte boundary (XLA:CPU aliases it)."""
    return bool(a.flags.c_contiguous) and a.ctypes.data % align == 0


def host_aligned(frames, align: int = ALIGN) -> np.ndarray:
    """``frames`` as an aligned C-contiguous numpy array: the same array when it already is one (no copy), else one
    copy into a fresh aligned buffer (numpy's allocator: transparent huge pages for large arrays)."""
    a = np.asarray(frames)
    if is_aligned(a, align):
        return a
    out = aligned_empty(a.shape, a.dtype, align)
    np.copyto(out, a)
    return out


def device_frames(frames):
    """``frames`` (numpy, any alignment, or already a jax array) as a jax array with at most one host copy: an
    aligned C-contiguous numpy array is aliased (zero-copy on CPU; do not write it afterwards), a misaligned one is
    copied once into an aligned buffer that the jax array then owns. Use it in place of ``jnp.asarray`` before a
    jitted call on a large uint8 stack."""
    import jax

    if isinstance(frames, jax.Array):
        return frames
    return jax.device_put(host_aligned(frames))


# reusable chunk buffers: handed to one stream at a time and given back once all the work that read them is done,
# so a second stream of the same shape writes into memory that is already mapped (no page faults on a fresh buffer)
_POOL: dict = {}
_POOL_LOCK = threading.Lock()
POOL_MAX_BYTES = 512 * 2**20


def _acquire(shape, dtype) -> np.ndarray:
    key = (tuple(shape), np.dtype(dtype).str)
    with _POOL_LOCK:
        free = _POOL.get(key)
        if free:
            return free.pop()
    return aligned_empty(shape, dtype)


def _release(bufs) -> None:
    with _POOL_LOCK:
        held = sum(b.nbytes for free in _POOL.values() for b in free)
        for b in bufs:
            if held + b.nbytes > POOL_MAX_BYTES:
                break
            _POOL.setdefault((b.shape, b.dtype.str), []).append(b)
            held += b.nbytes


# ----------------------------------------------------------------------------------------------------------------
# threaded decoding


def _checked_count(value, name: str, default: int) -> int:
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def _naming(path, exc: BaseException) -> Exception:
    """``exc`` as an exception whose message names ``path`` (unchanged when it already does)."""
    if isinstance(exc, (ValueError, FileNotFoundError)) and str(path) in str(exc):
        return exc
    return ValueError(f"{path}: could not read the image ({type(exc).__name__}: {exc})")


def decode_images(paths: Sequence, read: Callable | None = None, *, workers: int | None = None,
                  prefetch: int | None = None, errors: str = "raise",
                  stats: StreamStats | None = None) -> Iterator[tuple[int, Path, object]]:
    """``(index, path, read(path))`` for every path, in order, decoded by ``workers`` threads.

    Args:
      paths: image files (any path-like).
      read: ``read(path) -> result`` (default :func:`floorjax.io._images.read_rgb8`: ``(h, w, 3)`` uint8 RGB).
        It runs in a worker thread; OpenCV decoding releases the GIL.
      workers: decoder threads (default :func:`default_workers`).
      prefetch: files decoded ahead of the consumer at most (default ``2 * workers``): bounds the memory held by
        decoded images waiting to be consumed.
      errors: ``"raise"``: an exception from ``read`` is raised when its file's turn comes, as a ``ValueError`` /
        ``FileNotFoundError`` naming the file (the files before it have been yielded); ``"return"``: it is
        yielded in place of the result.
      stats: filled in (``workers``, ``decode_s``, ``decode_wait_s``).
    """
    if errors not in ("raise", "return"):
        raise ValueError(f"errors: expected 'raise' or 'return', got {errors!r}")
    if read is None:
        from floorjax.io._images import read_rgb8 as read
    workers = _checked_count(workers, "workers", default_workers())
    prefetch = _checked_count(prefetch, "prefetch", 2 * workers)
    stats = StreamStats() if stats is None else stats
    stats.workers = workers
    paths = [Path(p) for p in paths]

    def task(p):
        t0 = time.perf_counter()
        try:
            return read(p), None
        except Exception as e:  # noqa: BLE001 - handed to the consumer, naming the file
            return None, _naming(p, e)
        finally:
            stats._t.append(time.perf_counter() - t0)  # list.append is atomic

    pending: deque = deque()
    ex = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="floorjax-decode")
    try:
        todo = iter(enumerate(paths))
        for i, p in todo:
            pending.append((i, p, ex.submit(task, p)))
            if len(pending) >= prefetch:
                break
        while pending:
            i, p, fut = pending.popleft()
            t0 = time.perf_counter()
            result, problem = fut.result()
            stats.decode_wait_s += time.perf_counter() - t0
            if problem is not None:
                if errors == "raise":
                    raise problem
                result = problem
            yield i, p, result
            # refill only once the consumer is back for the next item: the one it held counts against `prefetch`
            nxt = next(todo, None)
            if nxt is not None:
                pending.append((*nxt, ex.submit(task, nxt[1])))
    finally:
        for _, _, fut in pending:
            fut.cancel()
        ex.shutdown(wait=True, cancel_futures=True)
        stats.decode_s = float(sum(stats._t))


# ----------------------------------------------------------------------------------------------------------------
# chunks through reusable aligned buffers, overlapped with (asynchronous) device work


class _Ring:
    """``depth`` aligned buffers of ``(chunk, *frame_shape)``, each with the result of the last call that read it."""

    def __init__(self, depth: int, chunk: int, stats: StreamStats):
        self.depth, self.chunk, self.stats = depth, chunk, stats
        self.shape = None
        self.bufs: list = []
        self.tokens: list = []
        self.next = 0

    def take(self, frame_shape, dtype) -> int:
        """The index of the next buffer for frames of this shape, once the work that last read it is done."""
        import jax

        if self.shape != (tuple(frame_shape), np.dtype(dtype)):
            self.release()
            self.shape = (tuple(frame_shape), np.dtype(dtype))
            self.bufs = [_acquire((self.chunk, *frame_shape), dtype) for _ in range(self.depth)]
            self.tokens = [None] * self.depth
            self.next = 0
        k = self.next
        if self.tokens[k] is not None:
            t0 = time.perf_counter()
            jax.block_until_ready(self.tokens[k])
            self.stats.device_wait_s += time.perf_counter() - t0
            self.tokens[k] = None
        return k

    def hold(self, k: int, token) -> None:
        self.tokens[k] = token
        self.next = (k + 1) % self.depth

    def release(self) -> None:
        """Wait for all the work that read the buffers, then give them back to the pool."""
        import jax

        t0 = time.perf_counter()
        for tok in self.tokens:
            if tok is not None:
                jax.block_until_ready(tok)
        self.stats.device_wait_s += time.perf_counter() - t0
        _release(self.bufs)
        self.bufs, self.tokens, self.shape = [], [], None


def _drive(fn, chunks, state, stateful, ring, stats):
    """Call ``fn`` on each ``(keys, k, n)`` chunk of ``ring``'s buffers; yield ``(keys, out)`` one chunk behind
    (so a consumer blocking on ``out`` overlaps the next chunk's work)."""
    prev = None
    for keys, k, n, x in chunks:
        t0 = time.perf_counter()
        if stateful:
            state, out = fn(state, x)
            token = (state, out)
        else:
            out = fn(x)
            token = out
        stats.dispatch_s += time.perf_counter() - t0
        stats.chunks += 1
        stats.frames += n
        if k is not None:
            ring.hold(k, token)
        del x
        if prev is not None:
            yield prev
        prev = (keys, out)
    if prev is not None:
        yield prev
    ring.release()
    if stateful:
        yield None, state  # the final state (consumed by the public wrappers)


def _finish(gen, stateful):
    """The public generators: ``(keys, out)`` items; a stateful run's final state goes to ``final_state``."""
    for keys, out in gen:
        if keys is None and stateful:
            return out
        yield keys, out
    return None


def map_chunks(fn: Callable, items: Iterable, *, chunk: int = 64, state=None, depth: int = 2,
               stats: StreamStats | None = None) -> Iterator[tuple[list, object]]:
    """Run ``fn`` over ``items`` (``(key, image)`` pairs, e.g. from :func:`decode_images`) in chunks.

    Consecutive images of the same shape and dtype are copied into a ``(n, *shape)`` chunk (``n <= chunk``; a
    new chunk starts when the shape changes) in one of ``depth`` reusable 64-byte-aligned buffers; ``fn`` gets the
    chunk as that numpy view (``jax`` aliases it on CPU: no host -> device copy) and is called without waiting for
    its result. Yields ``(keys, out)`` per chunk in order, with ``out = fn(x)``, or with ``state`` given,
    ``state, out = fn(state, x)`` carried from chunk to chunk (the final state is the generator's return value:
    use :func:`run_chunks` to get it). ``fn`` must not keep ``x`` itself: the buffer is refilled once the result
    that read it is ready (``jax.block_until_ready``)."""
    chunk = _checked_count(chunk, "chunk", 64)
    depth = _checked_count(depth, "depth", 2)
    stats = StreamStats() if stats is None else stats
    ring = _Ring(depth, chunk, stats)
    stateful = state is not None

    def chunks():
        keys, k, n, shape = [], None, 0, None
        for key, img in items:
            img = np.asarray(img)
            if n and (n == chunk or (img.shape, img.dtype) != shape):
                yield keys, k, n, ring.bufs[k][:n]
                keys, n = [], 0
            if n == 0:
                shape = (img.shape, img.dtype)
                k = ring.take(img.shape, img.dtype)
            t0 = time.perf_counter()
            ring.bufs[k][n] = img
            stats.copy_s += time.perf_counter() - t0
            keys.append(key)
            n += 1
        if n:
            yield keys, k, n, ring.bufs[k][:n]

    return _finish(_drive(fn, chunks(), state, stateful, ring, stats), stateful)


def map_stack(fn: Callable, frames: np.ndarray, *, chunk: int = 64, state=None, depth: int = 2,
              stats: StreamStats | None = None) -> Iterator[tuple[range, object]]:
    """:func:`map_chunks` over a stack ``(T, ...)`` already in memory: chunks ``frames[i : i + chunk]``. When the
    stack is aligned and C-contiguous (:func:`is_aligned`) and a chunk's size in bytes is a multiple of 64, the
    chunks are views of it (no copy at all; do not write ``frames`` while the generator runs); otherwise each
    chunk is copied into a reusable aligned buffer (``np.copyto``, overlapped with the previous chunk's device
    work). Keys are the ``range`` of frame indices of each chunk."""
    chunk = _checked_count(chunk, "chunk", 64)
    depth = _checked_count(depth, "depth", 2)
    frames = np.asarray(frames)
    if frames.ndim < 1 or len(frames) == 0:
        raise ValueError(f"frames: expected a non-empty stack (T, ...), got shape {frames.shape}")
    stats = StreamStats() if stats is None else stats
    ring = _Ring(depth, chunk, stats)
    stateful = state is not None
    t = len(frames)
    views = is_aligned(frames) and (frames[0].nbytes * chunk) % ALIGN == 0

    def chunks():
        for i in range(0, t, chunk):
            j = min(i + chunk, t)
            if views:
                yield range(i, j), None, j - i, frames[i:j]
                continue
            k = ring.take(frames.shape[1:], frames.dtype)
            t0 = time.perf_counter()
            np.copyto(ring.bufs[k][: j - i], frames[i:j])
            stats.copy_s += time.perf_counter() - t0
            yield range(i, j), k, j - i, ring.bufs[k][: j - i]

    return _finish(_drive(fn, chunks(), state, stateful, ring, stats), stateful)


def run_chunks(gen) -> tuple[object, list]:
    """Drain a stateful :func:`map_chunks` / :func:`map_stack` generator: ``(final_state, [(keys, out), ...])``."""
    outs = []
    while True:
        try:
            outs.append(next(gen))
        except StopIteration as stop:
            return stop.value, outs
