"""The sweep engine: a stage's configs x a dataset's frames, vmapped in fixed-shape chunks, sharded over devices.

Execution model (see :func:`run_sweep`):

* The grid is validated and expanded (:mod:`floorjax.sweep.grid`). Configs that share their static values form a
  *group*; each group is one compiled function, compiled once and reused for every chunk.
* A chunk is ``C`` configs x ``F`` frames: ``vmap`` over configs of (``vmap`` over frames of ``stage.evaluate``),
  or for a sequential stage ``vmap`` over configs of (``lax.scan`` over frames of ``stage.step``, the state carried
  from chunk to chunk). Work that does not depend on the config (decoding, resizing) is computed once per frame:
  ``vmap`` batches only what depends on the batched config leaves.
* Shared path (``Stage.shared``): configs of a static group whose traced values differ only in the stage's
  ``cheap_keys`` (e.g. thresholds) form a subgroup; each micro-batch is one subgroup (padded to the group's largest
  by repeating its last config), ``shared`` runs once per frame on it and ``shared_step`` / ``shared_evaluate`` per
  config (PCAM: one region fill as a bottleneck map per frame, then a comparison per threshold).
* Chunk shapes never change: the last config block is padded by repeating its last config, the last frame block
  by repeating its last frame, and a mask drops the padding (a sequential stage's state does not advance on a
  padded frame). So nothing recompiles.
* ``C`` comes from a memory budget: the group's chunk function is compiled at 1 and 2 configs per device and
  XLA's ``memory_analysis()`` (arguments + outputs + temporaries) gives the cost per config; ``C`` is the
  largest that fits the budget (per device) with ``prefetch`` frame blocks held in host memory.
* The config axis is sharded over a ``jax.sharding.Mesh`` of the chosen devices (``NamedSharding`` with
  ``PartitionSpec("configs")``); frames are replicated. The same code runs on one CPU, several CPU devices
  (``XLA_FLAGS=--xla_force_host_platform_device_count=N``) or several GPUs. Results are per item, independent of
  how configs are spread over devices, so the table is identical for any device count.
* Frames are loaded (and copied to the devices) in a background thread, ``prefetch`` blocks ahead, while the
  previous chunk computes; results are fetched one chunk behind the dispatch, so host work overlaps device work.
  An unreadable frame (its loader raises an ``Exception``, or it has another shape) is reported (warning, log,
  ``SweepResult.skipped_frames``) and skipped; the rest of the dataset still runs.
* Rows go to the journal (:mod:`floorjax.sweep.table`) as each chunk finishes; ``resume=True`` skips every chunk
  whose rows are already there.
* Nothing is hidden in module state: a random stage (``Stage.keyed``) gets frame ``i``'s key ``fold_in(key, i)``
  from the caller's ``run_sweep(..., key=)``, and data a stage reads but does not sweep travels as its traced
  ``Stage.params``. The only caches are of compiled chunks, keyed on the stage's function objects (held by the
  cache, so never reused ids), the config's structure and static values, and the argument shapes.

* The mesh has axes ``("hosts", "configs")``: one row of devices per process. In one process the hosts axis
  has size 1. In a multi-host run (:mod:`floorjax.sweep.distributed`, after ``jax.distributed.initialize``) a
  stateless stage splits the frames over hosts (each process loads only its share) and a sequential stage the
  configs over every device; results reach process 0 by an all-gather and only process 0 writes ``out``. The table
  is byte-identical to a one-process run.
* Resume cannot mix sweeps: the journal keeps a fingerprint (:mod:`floorjax.sweep.fingerprint`: stage functions,
  grid, every leaf of the base config and params, key, ``vmap_block``, frame ids and content hashes) beside the
  table; a resumed run with any difference raises ``ValueError`` saying what changed, before writing anything.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from floorjax.sweep.grid import Grid, format_value, make_grid, with_static, with_traced
from floorjax.sweep.table import Journal, Table

log = logging.getLogger("floorjax.sweep")

AXIS = "configs"


# ----------------------------------------------------------------------------------------------------------------
# stages and datasets


@dataclass(frozen=True)
class Stage:
    """What a sweep runs: a config Module and a per-(frame, config) function returning scalar metrics.

    Attributes:
        name: short name (progress bar, logs).
        config: the base config (``eqx.Module``); grid keys are its field names (dotted for nested Modules).
        evaluate: ``evaluate(frame, cfg) -> {metric: scalar array}`` for one frame and one config (pure, not
            jitted; ``frame`` is the pytree the dataset's loader returns, as jax arrays). Give this *or*
            ``init``/``step``.
        init: sequential stages: ``init(cfg) -> state`` (pytree of arrays).
        step: sequential stages: ``step(state, frame, cfg) -> (state, {metric: scalar})``; frames run in dataset
            order, the state carried across chunks.
        choices: allowed values of static keys (``{"rule": ("algorithm", "text")}``), checked before running.
        check: optional ``check(cfg, frame_example)`` raising ``ValueError`` for a config that cannot run on
            these frames (e.g. a grid larger than the image); called once per static group before compiling.
        prepare: optional ``prepare(frame, cfg) -> features``: the config-independent part of the stage (e.g.
            colour conversion, grid means), computed once per frame and static group and handed to
            ``evaluate``/``step`` in place of the frame. It may read only the config's *static* fields (its
            traced leaves are the base config's, not the swept values), unless listed in ``prepare_uses``.
        prepare_uses: traced keys that ``prepare`` reads; when a grid sweeps one of them, ``prepare`` runs per
            config inside ``evaluate``/``step`` instead (correct, slower).
        keyed: ``prepare`` is random: it is called ``prepare(frame, cfg, key)`` with the frame's own PRNG key,
            ``fold_in(key, i)`` of the key given to :func:`run_sweep` and the frame's position ``i`` in the dataset
            (so results depend neither on the chunking nor on resuming). Needs ``prepare``.
        params: a pytree of arrays (e.g. an ``eqx.Module``) that ``evaluate``/``step`` read but the grid does not
            sweep; passed to them as their last argument (``evaluate(frame, cfg, params)``, ``step(state, frame,
            cfg, params)``) as traced data replicated on every device, so stage functions can be module-level
            (compiled chunks are reused) and never close over a config. Static fields of ``params`` are part of
            the compiled function.
        cheap_keys: traced keys that only the cheap, per-config end of the stage reads (e.g. thresholds). With
            ``shared`` and ``shared_step`` (sequential) / ``shared_evaluate``, configs of a static group whose other
            traced values are equal form a *subgroup* and the expensive part runs once per frame and subgroup.
        shared: ``shared(features, cfg[, params]) -> shared features``: the part of ``evaluate``/``step`` that
            does not read ``cheap_keys`` (``cfg`` is the subgroup's first config; its cheap keys must not be read).
        shared_step: ``shared_step(state, shared, cfg[, params]) -> (state, metrics)``, the same metrics as
            ``step`` (sequential stages).
        shared_evaluate: ``shared_evaluate(shared, cfg[, params]) -> metrics``, the same as ``evaluate``.
            The engine takes this path when the grid sweeps a cheap key and the subgroups average at least two
            configs (``SweepResult.stats["shared_block"]``); the result must not depend on the path (tested per
            stage), only the float roundings of a metric may (so the path is part of the resume fingerprint).
    """

    name: str
    config: eqx.Module
    evaluate: Callable | None = None
    init: Callable | None = None
    step: Callable | None = None
    choices: Mapping[str, Sequence] = field(default_factory=dict)
    check: Callable | None = None
    prepare: Callable | None = None
    prepare_uses: tuple = ()
    keyed: bool = False
    params: Any = None
    cheap_keys: tuple = ()
    shared: Callable | None = None
    shared_step: Callable | None = None
    shared_evaluate: Callable | None = None

    def __post_init__(self):
        if (self.evaluate is None) == (self.step is None):
            raise ValueError(f"stage {self.name!r}: give either evaluate or init+step, not both or neither")
        if self.step is not None and self.init is None:
            raise ValueError(f"stage {self.name!r}: a sequential stage needs init as well as step")
        if self.keyed and self.prepare is None:
            raise ValueError(f"stage {self.name!r}: keyed=True hands the frame's key to prepare; give prepare")
        if self.shared is not None:
            rest = self.shared_step if self.step is not None else self.shared_evaluate
            if rest is None or not self.cheap_keys:
                want = "shared_step" if self.step is not None else "shared_evaluate"
                raise ValueError(f"stage {self.name!r}: shared needs cheap_keys and {want}")

    @property
    def sequential(self) -> bool:
        return self.step is not None


class Dataset:
    """Frames to sweep over: unique string ids and a loader ``load(i) -> pytree of numpy arrays`` (one frame).

    Every frame must have the same pytree structure, shapes and dtypes (the first readable frame sets them). A
    loader that raises an ``Exception`` marks that frame unreadable: it is reported and skipped.
    """

    def __init__(self, ids: Sequence[str], load: Callable[[int], Any]):
        ids = [str(i) for i in ids]
        if not ids:
            raise ValueError("dataset: expected at least one frame, got none")
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"dataset: frame ids must be unique, got duplicates {dup[:5]}")
        self.ids = ids
        self.load = load

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def from_arrays(cls, frames, ids: Sequence[str] | None = None) -> "Dataset":
        """An in-memory batch: ``frames`` is a pytree of arrays with a leading frame axis."""
        leaves = jax.tree_util.tree_leaves(frames)
        if not leaves:
            raise ValueError("frames: expected a pytree of arrays with a leading frame axis, got no arrays")
        n = int(np.shape(leaves[0])[0]) if np.ndim(leaves[0]) else 0
        if any(np.ndim(x) == 0 or np.shape(x)[0] != n for x in leaves):
            raise ValueError(f"frames: every leaf needs the same leading frame axis, got shapes "
                             f"{[np.shape(x) for x in leaves]}")
        host = jax.tree_util.tree_map(np.asarray, frames)
        ids = [f"{i:06d}" for i in range(n)] if ids is None else list(ids)
        if len(ids) != n:
            raise ValueError(f"ids: expected {n} ids, got {len(ids)}")
        return cls(ids, lambda i: jax.tree_util.tree_map(lambda x: x[i], host))

    @classmethod
    def from_files(cls, paths: Sequence, loader: Callable[[Any], Any], ids: Sequence[str] | None = None
                   ) -> "Dataset":
        """Frames read lazily by ``loader(path)``; ids default to the paths as given."""
        paths = list(paths)
        return cls([str(p) for p in paths] if ids is None else ids, lambda i: loader(paths[i]))


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns.

    Attributes:
        table: the tidy table (every row of the sweep, including rows a resumed run found done).
        grid: the expanded grid (``grid.points[i]`` is config ``i``).
        skipped_frames: ``[(frame id, reason)]`` of unreadable frames.
        stats: timings and sizes for logs (never written into the table): ``traces``, ``chunks_computed``,
            ``chunks_skipped``, ``items_computed``, ``seconds``, ``items_per_s``, ``frames_per_chunk``,
            ``configs_per_chunk`` (per group), ``chunk_bytes`` (per device, per group), ``devices``,
            ``processes``, ``trace_s`` (tracing + lowering the chunk functions) and ``compile_s`` (XLA
            compilation, or loading from the persistent compilation cache; 0 when this process had them);
            two fallbacks: ``over_memory_budget`` (True when one micro-batch per device did not fit
            ``memory_budget`` and ran anyway, with a warning) and ``memory_source`` (``"backend"``: XLA's
            ``memory_analysis()`` sized the chunks; ``"estimate"``: the backend did not report it for at least one
            compile and 4x the argument sizes stood in).
        path: the table file, or None.
    """

    grid: Grid
    skipped_frames: list
    stats: dict
    path: Any = None
    _journal: Any = None
    _table: Any = None

    @property
    def table(self) -> Table:
        """The tidy table (built on first access: 1e5 rows take about a second)."""
        if self._table is None:
            self._table = self._journal.table()
        return self._table

    def best(self, metric: str, *, maximize: bool = True) -> dict:
        from floorjax.sweep.plots import best_configs

        return best_configs(self.table, metric=metric, maximize=maximize)[metric]


# ----------------------------------------------------------------------------------------------------------------
# loading in the background


class _Kill:
    """Sentinel wrapper for a BaseException raised in the loader thread (re-raised in the caller's thread)."""

    def __init__(self, exc):
        self.exc = exc


@dataclass
class _Block:
    index: int
    frames: Any            # device pytree (F, ...) (global: F frames of every process when frames are split)
    mask: Any              # device bool (F,)
    positions: Any         # device int32 (F,): each frame's position in the dataset (padding repeats the last)
    ids: list              # ids of the valid frames, in order (this process's)
    first_source: int      # dataset position of the first source this block consumed
    next_source: int       # dataset position after the last source it consumed
    hashes: list = field(default_factory=list)  # content sha256 of each valid frame (aligned with ids)
    local_pos: Any = None  # positional blocks: (F_local,) int32 dataset positions, -1 = padding
    local_ok: Any = None   # positional blocks: (F_local,) bool, loaded and valid


def _spec(tree):
    return jax.tree_util.tree_map(lambda x: (np.shape(x), np.asarray(x).dtype), tree)


def _load_one(dataset: Dataset, i: int, spec_tree, skipped: list):
    fid = dataset.ids[i]
    try:
        frame = dataset.load(i)
        frame = jax.tree_util.tree_map(np.asarray, frame)
    except Exception as e:  # noqa: BLE001 - an unreadable frame is reported and skipped, never fatal
        reason = f"{type(e).__name__}: {e}"
        skipped.append((fid, reason))
        warnings.warn(f"sweep: skipping unreadable frame {fid!r} ({reason})", stacklevel=3)
        log.info("skipping unreadable frame %s (%s)", fid, reason)
        return None
    if spec_tree is not None:
        got = jax.tree_util.tree_structure(frame), _spec(frame)
        want = jax.tree_util.tree_structure(spec_tree[0]), spec_tree[1]
        if got != want:
            reason = f"shape/dtype {got[1]} differs from the first frame's {want[1]}"
            skipped.append((fid, reason))
            warnings.warn(f"sweep: skipping frame {fid!r} ({reason})", stacklevel=3)
            log.info("skipping frame %s (%s)", fid, reason)
            return None
    return frame


class _Loader:
    """Assembles blocks of frames in a thread, ``prefetch`` blocks ahead, and puts them on the devices.

    Compact mode (one process, or every process loading every frame): blocks of ``F`` readable frames,
    replicated. Positional mode (``positions`` given: this process's share of a frame-split multi-host sweep):
    block ``k`` holds ``positions[k F : (k + 1) F]`` as they are (an unreadable frame is masked and filled with
    the first frame), ``num_blocks`` blocks on every process, assembled into global arrays over the hosts."""

    def __init__(self, dataset, start: int, first_frame, spec_tree, frames_per_chunk: int, prefetch: int,
                 sharding, skipped: list, *, positions=None, num_blocks: int = 0, global_frames: int = 0):
        self.q: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self.stop = threading.Event()
        self.args = (dataset, start, first_frame, spec_tree, frames_per_chunk, sharding, skipped)
        self.positional = (positions, num_blocks, global_frames)
        target = self._run if positions is None else self._run_positional
        self.thread = threading.Thread(target=target, name="floorjax-sweep-loader", daemon=True)
        self.thread.start()

    def _put(self, item) -> bool:
        while not self.stop.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self):
        from floorjax.sweep.distributed import put
        from floorjax.sweep.fingerprint import frame_hash

        dataset, start, first, spec_tree, F, sharding, skipped = self.args
        try:
            pending = [] if first is None else [(start - 1, first)]
            block_first = start - 1 if first is not None else start
            b = 0
            i = start
            n = len(dataset)
            while True:
                while len(pending) < F and i < n:
                    fr = _load_one(dataset, i, spec_tree, skipped)
                    i += 1
                    if fr is not None:
                        pending.append((i - 1, fr))
                if not pending:
                    break
                ids = [dataset.ids[p[0]] for p in pending]
                frames = [p[1] for p in pending]
                hashes = [frame_hash(f) for f in frames]
                mask = np.zeros(F, bool)
                mask[: len(frames)] = True
                pos = np.asarray([p[0] for p in pending] + [pending[-1][0]] * (F - len(frames)), np.int32)
                frames = frames + [frames[-1]] * (F - len(frames))
                stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *frames)
                dev = put(stacked, sharding)
                devm = put(mask, sharding)
                devp = put(pos, sharding)
                if not self._put(_Block(b, dev, devm, devp, ids, block_first, i, hashes)):
                    return
                b += 1
                block_first = i
                pending = []
                if i >= n:
                    break
            self._put(None)
        except BaseException as e:  # noqa: BLE001 - forwarded to the caller's thread and re-raised there
            self._put(_Kill(e))

    def _run_positional(self):
        from floorjax.sweep.distributed import put_local
        from floorjax.sweep.fingerprint import frame_hash

        dataset, _, first, spec_tree, F, sharding, skipped = self.args
        positions, num_blocks, FG = self.positional
        try:
            for b in range(num_blocks):
                sel = list(positions[b * F: (b + 1) * F])
                frames, ok, ids, hashes = [], np.zeros(F, bool), [], []
                lpos = np.full(F, -1, np.int32)
                for j, i in enumerate(sel):
                    fr = _load_one(dataset, i, spec_tree, skipped)
                    lpos[j] = i
                    if fr is not None:
                        ok[j] = True
                        ids.append(dataset.ids[i])
                        hashes.append(frame_hash(fr))
                    frames.append(first if fr is None else fr)
                frames += [first] * (F - len(frames))
                fill = int(sel[-1]) if sel else 0
                pos = np.where(lpos >= 0, lpos, fill).astype(np.int32)
                stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *frames)
                blk = _Block(b, put_local(stacked, sharding, FG), put_local(ok, sharding, FG),
                             put_local(pos, sharding, FG), ids, 0, 0, hashes, lpos, ok)
                if not self._put(blk):
                    return
            self._put(None)
        except BaseException as e:  # noqa: BLE001 - forwarded to the caller's thread and re-raised there
            self._put(_Kill(e))

    def __iter__(self):
        while True:
            item = self.q.get()
            if item is None:
                return
            if isinstance(item, _Kill):
                raise item.exc
            yield item

    def close(self):
        self.stop.set()


# ----------------------------------------------------------------------------------------------------------------
# compiled chunk functions


@dataclass
class _Group:
    index: int
    static: dict
    config_idx: list          # config indices (into grid.points)
    cfg: Any                  # base config with the static values in place
    C: int = 0                # configs per chunk (global, a multiple of the device count)
    blocks: list = field(default_factory=list)   # per config block: (indices, traced device arrays)
    compiled: Any = None
    init_compiled: Any = None
    cfg_dev: Any = None
    chunk_bytes: int = 0
    shared: int = 0           # configs per subgroup micro-batch on the shared path (0: the per-config path)


def _chunk_function(stage: Stage, traced_keys, counter: dict, mesh, b: int, fb: int, fused: bool, key_impl,
                    specs=None, shared: bool = False):
    """``f(tv, state, frames, fmask, fpos, key_data, cfg, params) -> (metrics {name: (C, F)}, state)`` for one
    static group (``cfg`` is the group's base config: its static values are part of the compiled function, its
    leaves arguments; ``fpos (F,)`` the frames' dataset positions; ``key_data`` the sweep key's raw data, of
    ``key_impl``; ``params`` the stage's params or ``()``).

    ``fused``: run ``prepare`` per config (a swept traced key is in ``stage.prepare_uses``) instead of once per
    frame. Each device (``shard_map`` over the config axis) loops (``lax.map``) over micro-batches of ``b``
    configs and ``fb`` frames and vmaps only inside one micro-batch, so the compiled arithmetic of every item is
    the same whatever the chunk size or the device count: the table does not depend on them (XLA picks different
    fusions, hence different float roundings, for different batch shapes).

    ``specs``: ``(config spec, frame spec, metrics spec)`` over the mesh (default: configs over ``"configs"``,
    frames replicated); a frame-split multi-host sweep shards frames over ``"hosts"``.

    ``shared``: every micro-batch of ``b`` configs is one subgroup (equal traced values outside
    ``stage.cheap_keys``): ``stage.shared`` runs once per frame on its first config (unbatched, ``lax.map`` over
    a stateless micro-batch's frames) and ``stage.shared_step`` / ``shared_evaluate`` is vmapped over the ``b``.
    """
    has_params = stage.params is not None

    def prep(fr, pos, key, cfg):
        if stage.prepare is None:
            return fr
        if stage.keyed:
            return stage.prepare(fr, cfg, jax.random.fold_in(key, pos))
        return stage.prepare(fr, cfg)

    def split(x, n):
        return x.reshape((x.shape[0] // n, n) + x.shape[1:])

    def local(tv, state, frames, fmask, fpos, key_data, cfg_g, params):
        key = jax.random.wrap_key_data(key_data, impl=key_impl)
        extra = (params,) if has_params else ()

        def cfg_of(t):
            return with_traced(cfg_g, {k: t[k] for k in traced_keys})

        def features(x, cfg):  # x = (frame, position): the frame's features for one config
            return prep(x[0], x[1], key, cfg) if fused else x

        F = fmask.shape[0]
        pad = -F % fb  # a sequential chunk's frames need not fill whole micro-batches: the last one is padded
        # (repeating the last frame) for prepare only, and the scan runs over the F frames alone
        xs = jax.tree_util.tree_map(
            lambda x: split(jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x, fb), (frames, fpos))
        if fused:
            feats = xs
        else:
            feats = jax.lax.map(lambda fm: jax.vmap(lambda fr, p: prep(fr, p, key, cfg_g))(*fm), xs)  # (F/fb, fb, ...)
        tv_mb = jax.tree_util.tree_map(lambda x: split(x, b), tv)

        def first_cfg(tvb):  # a subgroup's shared part reads only its non-cheap values, equal over the block
            return cfg_of(jax.tree_util.tree_map(lambda x: x[0], tvb))

        if not stage.sequential:
            def cfg_block(tvb):
                def frame_block(fe):
                    if shared:
                        c0 = first_cfg(tvb)
                        sh = jax.lax.map(lambda f: stage.shared(f, c0, *extra), fe)
                        return jax.vmap(lambda t: jax.vmap(lambda s: stage.shared_evaluate(s, cfg_of(t), *extra))(
                            sh))(tvb)

                    def one(t, f):
                        c = cfg_of(t)
                        return stage.evaluate(features(f, c), c, *extra)

                    return jax.vmap(lambda t: jax.vmap(lambda f: one(t, f))(fe))(tvb)

                out = jax.lax.map(frame_block, feats)  # (F/fb, b, fb)
                return jax.tree_util.tree_map(lambda o: jnp.swapaxes(o, 0, 1).reshape((b, F)), out)

            mets = jax.lax.map(cfg_block, tv_mb)  # (C/b, b, F)
            return jax.tree_util.tree_map(lambda o: o.reshape((-1, F)), mets), state

        flat = jax.tree_util.tree_map(lambda x: x.reshape((F + pad,) + x.shape[2:])[:F], feats)
        st_mb = jax.tree_util.tree_map(lambda x: split(x, b), state)

        def cfg_block(args):
            tvb, stb = args
            c0 = first_cfg(tvb) if shared else None

            def body(st, xs):
                fe, m = xs
                if shared:
                    sh = stage.shared(fe, c0, *extra)

                    def one(t, si):
                        return stage.shared_step(si, sh, cfg_of(t), *extra)
                else:
                    def one(t, si):
                        c = cfg_of(t)
                        return stage.step(si, features(fe, c), c, *extra)

                st2, met = jax.vmap(one)(tvb, st)
                st2 = jax.tree_util.tree_map(lambda a, c: jnp.where(m, a, c), st2, st)
                return st2, met

            st_end, mets = jax.lax.scan(body, stb, (flat, fmask))  # mets (F, b)
            return jax.tree_util.tree_map(lambda o: jnp.swapaxes(o, 0, 1), mets), st_end

        mets, st = jax.lax.map(cfg_block, (tv_mb, st_mb))
        merge = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
        return jax.tree_util.tree_map(merge, mets), jax.tree_util.tree_map(merge, st)

    rep = PartitionSpec()
    cfg_spec, frame_spec, met_spec = specs or (PartitionSpec(AXIS), rep, PartitionSpec(AXIS))
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(cfg_spec, cfg_spec, frame_spec, frame_spec, frame_spec,
                                                         rep, rep, rep),
                            out_specs=(met_spec, cfg_spec), check_vma=False)

    def chunk(tv, state, frames, fmask, fpos, key_data, cfg, params):
        counter["traces"] += 1
        return sharded(tv, state, frames, fmask, fpos, key_data, cfg, params)

    return chunk


def _subgroups(stage: Stage, grid: Grid, idx: list, fused: bool, b: int) -> tuple[list, int, int]:
    """``(slots, micro-batch, shared)`` of a static group's configs ``idx``: on the shared path (the stage has
    ``shared``, the grid sweeps one of its ``cheap_keys``, ``prepare`` is not fused, and the subgroups average at
    least two configs) the slots are the subgroups, each padded to the largest (``shared`` configs, the
    micro-batch) by repeating its last config; otherwise ``(idx, b, 0)``."""
    cheap = set(stage.cheap_keys)
    if stage.shared is None or fused or not (set(grid.traced_keys) & cheap):
        return idx, b, 0
    outer = [k for k in grid.traced_keys if k not in cheap]
    subs: dict = {}
    for i in idx:  # exact values (bytes), not their printed form
        key = tuple(np.asarray(grid.points[i][k], dtype=grid.fields[k].dtype).tobytes() for k in outer)
        subs.setdefault(key, []).append(i)
    if len(idx) < 2 * len(subs):
        return idx, b, 0
    size = max(len(v) for v in subs.values())
    slots = [i for v in subs.values() for i in v + [v[-1]] * (size - len(v))]
    return slots, size, size


_COMPILED: dict = {}  # compiled chunk functions, reused by later sweeps in this process (same stage and shapes)
_INITS: dict = {}
_CACHE_SIZE = 64


def _key_parts(stage: Stage, key):
    """``(raw key data, impl, journal meta)`` of the sweep key (a placeholder for a stage that draws none)."""
    if not stage.keyed:
        key = jax.random.key(0)  # unused: keeps one chunk signature for every stage
    elif key is None:
        raise ValueError(f"key: stage {stage.name!r} is random (keyed); pass key=jax.random.key(seed)")
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if not jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if key.dtype != jnp.uint32 or key.ndim != 1:
            raise ValueError(f"key: expected a jax PRNG key (jax.random.key(seed)), got dtype {key.dtype} shape "
                             f"{key.shape}")
        key = jax.random.wrap_key_data(key)
    if key.shape != ():
        raise ValueError(f"key: expected one PRNG key (shape ()), got shape {key.shape}")
    impl = jax.random.key_impl(key)
    data = np.asarray(jax.random.key_data(key))
    meta = {"key": [str(impl), data.tolist()]} if stage.keyed else {}
    return data, impl, meta


def _spec_key(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((tuple(x.shape), np.dtype(x.dtype).str) for x in leaves)


def _nbytes(tree) -> int:
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(tree)))


def _memory_of(compiled, fallback_args, sources: set | None = None) -> int:
    """Bytes of one compiled chunk: XLA's ``memory_analysis()``, or ``4 x`` the argument sizes when the backend
    does not report it; ``sources`` (if given) gets ``"backend"`` or ``"estimate"`` added (the stats'
    ``memory_source``)."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - some backends do not report; fall back to array sizes
        m = None
    if sources is not None:
        sources.add("estimate" if m is None else "backend")
    if m is None:
        return 4 * _nbytes(fallback_args)
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
               - getattr(m, "alias_size_in_bytes", 0))


def _abstract(tree, lead: int | None = None):
    def f(x):
        if not isinstance(x, jax.ShapeDtypeStruct):
            x = np.asarray(x)
        shape = tuple(x.shape) if lead is None else (lead,) + tuple(x.shape)
        return jax.ShapeDtypeStruct(shape, x.dtype)

    return jax.tree_util.tree_map(f, tree)


def _size_by_budget(compile_for, ndev: int, need: int, budget: float, host_bytes: int, unit_bytes,
                    sources: set | None = None):
    """Units (micro-batches of configs per device) that fit ``budget`` (bytes per device).

    First compiles the whole group as one chunk and keeps it if XLA's ``memory_analysis()`` fits the budget.
    Otherwise compiles one unit; every further unit adds only its arguments and
    outputs (``unit_bytes``: the chunk loops over micro-batches, so XLA's temporaries do not grow), which sizes the
    chunk (``unit_bytes(compiled)`` reads them from the one-unit compile); the chosen size is compiled and
    shrunk while its measured memory is over budget. Returns
    ``(units, compiled, bytes per device, over)``; ``over`` is True when even one micro-batch per device is over
    the budget (it runs anyway, with a warning; the stats' ``over_memory_budget``). ``sources``: see
    :func:`_memory_of`."""
    cache: dict[int, tuple] = {}

    def mem(c):
        if c not in cache:
            comp, args = compile_for(c)
            cache[c] = (comp, _memory_of(comp, args, sources) // ndev)
        return cache[c][1]

    avail = budget - host_bytes
    if need > 1 and mem(need) <= avail:  # the whole group in one chunk fits: one compile, done
        return need, cache[need][0], cache[need][1], False
    m1 = mem(1)
    if m1 > avail:
        warnings.warn(f"sweep: one micro-batch per device needs ~{m1 + host_bytes} bytes, over the memory budget "
                      f"of {int(budget)}; running one micro-batch per device anyway (a smaller vmap_block uses "
                      "less)", stacklevel=3)
        return 1, cache[1][0], m1, True
    if need == 1:
        return 1, cache[1][0], m1, False
    c = int(max(1, min(need, 1 + (avail - m1) // max(unit_bytes(cache[1][0]), 1))))
    nblk = math.ceil(need / c)
    c = math.ceil(need / nblk)  # same number of chunks, least padding
    while mem(c) > avail and c > 1:
        c = max(1, int(c * avail / mem(c) * 0.9))
    return c, cache[c][0], cache[c][1], False


# ----------------------------------------------------------------------------------------------------------------
# the sweep


def run_sweep(stage: Stage, dataset: Dataset, grid, *, out=None, resume: bool = False,
              memory_budget: int | float = 2 * 1024**3, configs_per_chunk: int | None = None,
              frames_per_chunk: int | None = None, devices: int | Sequence | None = None, progress: bool = True,
              prefetch: int = 2, flush_seconds: float = 30.0, parquet: bool = False,
              vmap_block: tuple[int, int] = (8, 8), cache: bool = True, key=None) -> SweepResult:
    """Run ``stage`` for every config of ``grid`` on every frame of ``dataset``.

    Args:
        stage: the :class:`Stage` to sweep.
        dataset: a :class:`Dataset` (or a pytree of arrays with a leading frame axis).
        grid: ``{key: [values]}`` (Cartesian product) or ``[{key: value}, ...]`` (explicit points) over the
            stage config's fields; validated before anything runs (``ValueError`` naming a bad key or value).
        out: path of the CSV table (written incrementally and atomically), or None to keep results in memory.
        resume: continue a killed sweep into ``out``: rows already there (or in its part files) are skipped. The
            sweep must be the same as the one that wrote ``out`` (its fingerprint, ``.<out>.sweep.json``: stage,
            grid, every base-config and params leaf, key, ``vmap_block``, frame ids and each frame's content
            hash); otherwise ``ValueError`` says what changed and nothing is written. Without ``resume`` an
            existing table is replaced (by the header, at the start).
        memory_budget: bytes per device for one chunk (arguments, outputs, XLA temporaries) plus the prefetched
            frame blocks; sets the configs per chunk unless ``configs_per_chunk`` is given.
        configs_per_chunk: fixed configs per chunk (rounded up to a multiple of ``vmap_block[0]`` x devices).
        frames_per_chunk: frames per chunk (default: at most 32, blocks as even as possible; for a stateless
            stage rounded up to a multiple of ``vmap_block[1]``; a sequential stage scans exactly these frames and
            pads only its ``prepare`` micro-batches).
        devices: number of devices (the first N of ``jax.devices()``), a list of devices, or None for all (a
            multi-process run always uses every process's devices).
        progress: show a tqdm progress bar (rate and ETA) on stderr.
        prefetch: frame blocks loaded ahead in the background thread.
        flush_seconds: rewrite the table from everything done at most this often while running.
        parquet: also write ``out`` with a ``.parquet`` suffix (needs pyarrow).
        vmap_block: ``(configs, frames)`` vmapped together on a device; chunks loop over such micro-batches.
            The table's float roundings depend on it (and on nothing else of the chunking, the devices or the
            budget), so a resumed sweep must use the same value (checked). Larger blocks suit GPUs.
        cache: reuse chunk functions compiled by an earlier sweep in this process (same stage functions, config
            structure, shapes and devices); a stage whose functions read mutable globals should pass False.
        key: PRNG key of a ``keyed`` stage (required there, ignored otherwise): frame ``i`` of the dataset gets
            ``jax.random.fold_in(key, i)``, whatever the chunking, the devices or a resume (the key's data is
            stored with the journal and checked on resume).

    Returns:
        :class:`SweepResult` with the table, the grid, skipped frames and statistics.

    Raises:
        ValueError: bad grid keys or values, no readable frame, more devices than available, a resumed table
            from another sweep, a keyed stage without ``key``, or the stage's own ``check``.
    """
    t_start = time.perf_counter()
    if not isinstance(stage, Stage):
        raise ValueError(f"stage: expected a floorjax.sweep.Stage, got {type(stage).__name__}")
    if not isinstance(dataset, Dataset):
        dataset = Dataset.from_arrays(dataset)
    grid = make_grid(stage.config, grid, stage.choices)
    fused = stage.prepare is not None and bool(set(grid.traced_keys) & set(stage.prepare_uses))
    key_data, key_impl, key_meta = _key_parts(stage, key)
    if prefetch < 1:
        raise ValueError(f"prefetch: expected >= 1, got {prefetch}")
    if memory_budget <= 0:
        raise ValueError(f"memory_budget: expected a positive number of bytes, got {memory_budget}")

    # devices and mesh: ("hosts", "configs"); one row of devices per process
    from floorjax.sweep import distributed as D

    nproc, pid = jax.process_count(), jax.process_index()
    all_devs = jax.devices()
    if nproc > 1:
        if devices is not None:
            raise ValueError(f"devices: a multi-process sweep ({nproc} processes) uses every process's devices; "
                             f"leave devices unset, got {devices!r}")
        dev_grid = D.host_device_grid(all_devs)
    else:
        if devices is None:
            devs = list(all_devs)
        elif isinstance(devices, int):
            if not 1 <= devices <= len(all_devs):
                raise ValueError(f"devices: expected 1..{len(all_devs)} (available: {len(all_devs)}), got {devices}")
            devs = list(all_devs[:devices])
        else:
            devs = list(devices)
        dev_grid = np.array(devs, dtype=object)[None, :]
    devs = list(dev_grid.ravel())
    ndev = len(devs)
    nlocal = dev_grid.shape[1]
    mesh = Mesh(dev_grid, ("hosts", AXIS))
    split_frames = not stage.sequential  # frames over hosts (stateless); else configs over every device
    cfg_spec = PartitionSpec(AXIS) if split_frames else PartitionSpec(("hosts", AXIS))
    frame_spec = PartitionSpec("hosts") if split_frames else PartitionSpec()
    met_spec = PartitionSpec(AXIS, "hosts") if split_frames else cfg_spec
    ndev_cfg = nlocal if split_frames else ndev  # devices the config axis spans
    shard_c = NamedSharding(mesh, cfg_spec)
    frame_sh = NamedSharding(mesh, frame_spec)
    met_sh = NamedSharding(mesh, met_spec)
    replicated = NamedSharding(mesh, PartitionSpec())
    positional = nproc > 1 and split_frames
    if positional:  # this process's contiguous share of the dataset
        per = math.ceil(len(dataset) / nproc)
        share = list(range(pid * per, min(len(dataset), (pid + 1) * per)))
    else:
        share = list(range(len(dataset)))

    # first readable frame: sets the frame spec
    skipped: list = []
    first = None
    start = 0
    while first is None and start < len(dataset):
        first = _load_one(dataset, start, None, skipped)
        start += 1
    if first is None:
        raise ValueError(f"dataset: no readable frame among {len(dataset)} ({skipped[:3]} ...)")
    if positional:
        skipped.clear()  # each process reports the frames of its own share (loaded again there)
    spec_tree = (first, _spec(first))
    try:
        b, fb = (int(v) for v in vmap_block)
    except (TypeError, ValueError):
        raise ValueError(f"vmap_block: expected (configs, frames), got {vmap_block!r}") from None
    if b < 1 or fb < 1:
        raise ValueError(f"vmap_block: expected positive sizes, got {vmap_block!r}")
    n_local = math.ceil(len(dataset) / nproc) if positional else len(dataset)
    fb = min(fb, n_local)
    if frames_per_chunk is None:  # at most 32 frames per chunk, the blocks as even as possible (least padding)
        nblk = math.ceil(n_local / 32)
        F = math.ceil(n_local / nblk)
    else:
        F = int(frames_per_chunk)
    if F < 1:
        raise ValueError(f"frames_per_chunk: expected >= 1, got {F}")
    if not stage.sequential:  # a stateless chunk vmaps whole micro-batches of fb frames
        F = math.ceil(F / fb) * fb  # frames per chunk on this process
    FG = F * nproc if positional else F  # frames per chunk, all processes
    num_blocks = math.ceil(n_local / F) if positional else 0

    params = () if stage.params is None else stage.params
    params_abs = _abstract(params)
    params_dev = D.put(params, replicated)
    key_dev = D.put(key_data, replicated)
    base_groups = grid.static_groups()

    traced_keys = grid.traced_keys
    fmt_cfg = [tuple(format_value(p[k]) for k in grid.keys) for p in grid.points]
    config_index = {c: i for i, c in enumerate(fmt_cfg)}
    if len(config_index) != len(fmt_cfg):
        raise ValueError("grid: two configs print the same; values must differ")
    frame_pos = {fid: i for i, fid in enumerate(dataset.ids)}

    # groups: compile once each, sized by the budget
    counter = {"traces": 0}
    timing = {"compile_s": 0.0, "trace_s": 0.0}
    frame_block_bytes = _nbytes(_abstract(first, F))
    mem_sources: set = set()  # "backend" / "estimate": where the chunk memory figures came from (_memory_of)
    over_budget = False  # a group ran one micro-batch per device although that is over memory_budget
    groups: list[_Group] = []
    for gi, (static_vals, idx) in enumerate(base_groups):
        cfg_g = with_static(stage.config, static_vals)
        if stage.check is not None:
            stage.check(cfg_g, first)
        g = _Group(gi, static_vals, idx, cfg_g)
        slots, bg, g.shared = _subgroups(stage, grid, idx, fused, b)
        fn = _chunk_function(stage, traced_keys, counter, mesh, bg, fb, fused, key_impl,
                             (cfg_spec, frame_spec, met_spec), shared=g.shared > 0)
        g.cfg_dev = D.put(cfg_g, replicated)
        tv_proto = {k: np.asarray(grid.points[idx[0]][k], dtype=grid.fields[k].dtype) for k in traced_keys}
        tv_proto["__config__"] = np.asarray(0, np.int32)
        st_proto = jax.eval_shape(stage.init, cfg_g) if stage.sequential else ()
        jitted = jax.jit(fn, in_shardings=(shard_c, shard_c, frame_sh, frame_sh, frame_sh) + (replicated,) * 3,
                         out_shardings=(met_sh, shard_c))
        frame_abs_block = _abstract(first, FG)

        def compile_for(C, jitted=jitted, tv_proto=tv_proto, st_proto=st_proto, cfg_g=cfg_g,
                        frame_abs_block=frame_abs_block, bg=bg, shared_on=g.shared > 0):
            args = (_abstract(tv_proto, C), _abstract(st_proto, C) if stage.sequential else (),
                    frame_abs_block, jax.ShapeDtypeStruct((FG,), np.bool_), jax.ShapeDtypeStruct((FG,), np.int32),
                    _abstract(key_data), _abstract(cfg_g), params_abs)
            key = None
            if cache:
                key = (stage.evaluate, stage.step, stage.init, stage.prepare, stage.keyed, fused, str(key_impl),
                       traced_keys, bg, fb, tuple(d.id for d in devs), split_frames, _spec_key(args),
                       (stage.shared, stage.shared_step, stage.shared_evaluate) if shared_on else None)
                if key in _COMPILED:
                    return _COMPILED[key], args
            t0 = time.perf_counter()
            lowered = jitted.lower(*args)
            t1 = time.perf_counter()
            comp = lowered.compile()  # served by the persistent compilation cache when it is on and warm
            timing["trace_s"] += t1 - t0
            timing["compile_s"] += time.perf_counter() - t1
            if key is not None:
                _COMPILED[key] = comp
                while len(_COMPILED) > _CACHE_SIZE:
                    _COMPILED.pop(next(iter(_COMPILED)))
            return comp, args

        unit = bg * ndev_cfg  # configs per chunk come in micro-batches of bg per device
        need = math.ceil(len(slots) / unit)  # units to take the whole group in one chunk
        if configs_per_chunk is not None:
            units = max(1, min(math.ceil(int(configs_per_chunk) / unit), need))
            compiled, args = compile_for(units * unit)
            g.chunk_bytes = _memory_of(compiled, args, mem_sources) // ndev
        else:
            def per_unit(comp, _tv=tv_proto, _b=bg):  # per device: one micro-batch's config leaves, states, metrics
                return _nbytes(_abstract(_tv, _b)) + _nbytes(comp.out_info) // ndev

            units, compiled, g.chunk_bytes, over = _size_by_budget(lambda u: compile_for(u * unit), ndev, need,
                                                                   memory_budget, prefetch * frame_block_bytes,
                                                                   per_unit, mem_sources)
            over_budget |= over
            if nproc > 1:  # every process must run the same chunk shape
                u0 = int(D.broadcast(np.asarray(units, np.int64)))
                if u0 != units:
                    units = u0
                    compiled, args = compile_for(units * unit)
                    g.chunk_bytes = _memory_of(compiled, args, mem_sources) // ndev
        g.C = units * unit
        g.compiled = compiled
        # config blocks, padded by repeating the last config (shared: the last subgroup's micro-batch)
        for s in range(0, len(slots), g.C):
            blk = slots[s: s + g.C]
            if g.shared:
                padded = blk + blk[-bg:] * ((g.C - len(blk)) // bg)
                first_row: dict = {}
                for r, ci in enumerate(blk):
                    first_row.setdefault(ci, r)
                cfgs, rows = list(first_row), list(first_row.values())
            else:
                padded = blk + [blk[-1]] * (g.C - len(blk))
                cfgs, rows = blk, None  # rows None: the block's configs are the chunk's first rows
            tv = {k: np.stack([np.asarray(grid.points[i][k], dtype=grid.fields[k].dtype) for i in padded])
                  for k in traced_keys}
            tv["__config__"] = np.asarray(padded, np.int32)
            g.blocks.append((cfgs, rows, D.put(tv, shard_c)))
        if stage.sequential:
            ikey = (stage.init, traced_keys, tuple(d.id for d in devs), split_frames)
            if ikey not in _INITS:
                _INITS[ikey] = jax.jit(jax.vmap(lambda tv, cfg: stage.init(
                    with_traced(cfg, {k: tv[k] for k in traced_keys})), in_axes=(0, None)),
                    in_shardings=(shard_c, replicated), out_shardings=shard_c)
            g.init_compiled = _INITS[ikey]
        groups.append(g)
        log.info("group %d %s: %d configs, %d per chunk, ~%d bytes per device per chunk", gi, static_vals,
                 len(idx), g.C, g.chunk_bytes)
    traces_after_compile = counter["traces"]

    # metrics: names and order from the compiled output (no extra trace of the stage)
    metrics = None
    for g in groups:
        met_abs = g.compiled.out_info[0]
        if not isinstance(met_abs, Mapping) or not met_abs:
            raise ValueError(f"stage {stage.name!r}: evaluate/step must return a non-empty dict of scalar metrics")
        bad = {k: v.shape[2:] for k, v in met_abs.items() if v.shape != (g.C, FG)}
        if bad:
            raise ValueError(f"stage {stage.name!r}: metrics must be scalars per frame and config, got shapes {bad}")
        names = [str(k) for k in met_abs]
        if metrics is not None and names != metrics:
            raise ValueError(f"stage {stage.name!r}: static group {g.static} returns metrics {names}, "
                             f"others {metrics}")
        metrics = names
    int_metrics = [str(k) for k, v in groups[0].compiled.out_info[0].items() if np.dtype(v.dtype).kind in "biu"]

    # the journal (process 0 only) and the fingerprint check of a resumed sweep
    from floorjax.sweep.fingerprint import frame_hash, make_fingerprint

    settings = {"vmap_block": [b, fb]}
    shared_blocks = [g.shared for g in groups]
    if any(shared_blocks):  # the shared path's micro-batches (subgroups) set its roundings: part of the sweep
        from floorjax.sweep.fingerprint import _fn

        settings["shared"] = {"block": shared_blocks, "shared": _fn(stage.shared),
                              "rest": _fn(stage.shared_step if stage.sequential else stage.shared_evaluate)}
    fp = make_fingerprint(stage, grid, fmt_cfg, dataset.ids, key_meta=key_meta, settings=settings)
    err = None
    journal = None
    try:
        journal = Journal(out if pid == 0 else None, grid.keys, fmt_cfg, dataset.ids, metrics,
                          resume=resume and pid == 0, fingerprint=fp, int_metrics=int_metrics)
    except ValueError as e:
        err = str(e)
    if nproc > 1:
        err = D.broadcast_text(err)
    if err is not None:
        raise ValueError(err)
    full_mat = np.zeros((len(grid.points), len(dataset)), bool)  # (config, frame position) done, all metrics
    if pid == 0:
        full_mat = journal.have.all(axis=2)
    stored = json.dumps(journal.stored_hashes) if pid == 0 else None
    if nproc > 1:
        full_mat = D.broadcast(full_mat)
        stored = D.broadcast_text(stored, size=max(1 << 16, 80 * len(dataset) + 64))
    stored = json.loads(stored)
    resumed = bool(full_mat.any()) or bool(stored)
    if stored:  # a resumed sweep: the frames recorded must be the same (before anything runs or is written)
        mine = set(share) if positional else set(range(len(dataset)))
        bad = np.zeros(len(dataset), bool)
        notes = {}
        for i, fid in enumerate(dataset.ids):
            if fid in stored and i in mine:
                try:
                    h = frame_hash(jax.tree_util.tree_map(np.asarray, dataset.load(i)))
                except Exception as e:  # noqa: BLE001 - an unreadable frame differs from the recorded one
                    h = f"unreadable ({type(e).__name__})"
                if h != stored[fid]:
                    bad[i] = True
                    notes[i] = h
        if nproc > 1:
            bad = D.allgather_host(bad).any(axis=0)
        if bad.any():
            msg = [f"frame {dataset.ids[i]!r} content: sha256 {stored[dataset.ids[i]][:12]} -> "
                   f"{notes[i][:12] if i in notes else '(another value, on another process)'}"
                   for i in np.flatnonzero(bad)[:5]]
            if bad.sum() > 5:
                msg.append(f"... and {int(bad.sum()) - 5} more frames' content")
            raise ValueError(f"resume: {out} holds another sweep, refusing to mix them (nothing was written); "
                             f"what changed: {'; '.join(msg)}. Resume with the same frames, or write to another "
                             "output path")
    full: list[set] = [set(np.flatnonzero(r).tolist()) for r in full_mat]

    # states of sequential stages, per (group, config block)
    states = {}
    if stage.sequential:
        for g in groups:
            for j, (_, _, tv) in enumerate(g.blocks):
                states[(g.index, j)] = g.init_compiled(tv, g.cfg_dev)

    total = len(grid.points) * len(dataset)
    n_done0 = sum(len(s) for s in full)
    from tqdm.auto import tqdm

    bar = tqdm(total=total, initial=n_done0, unit="item", desc=f"sweep {stage.name}",
               disable=not progress or pid != 0, smoothing=0.1, dynamic_ncols=True)
    bar.set_postfix_str(f"trace {timing['trace_s']:.1f}s + compile {timing['compile_s']:.1f}s", refresh=False)
    stats = {"chunks_computed": 0, "chunks_skipped": 0, "items_computed": 0, "frames_per_chunk": F,
             "device_wait_s": 0.0, "compile_s": timing["compile_s"], "trace_s": timing["trace_s"],
             "configs_per_chunk": [g.C for g in groups], "chunk_bytes": [g.chunk_bytes for g in groups],
             "devices": ndev, "processes": nproc, "groups": len(groups), "vmap_block": [b, fb],
             "shared_block": shared_blocks,
             "over_memory_budget": bool(over_budget),
             "memory_source": "estimate" if "estimate" in mem_sources else "backend"}
    last_flush = time.perf_counter()

    pending: list = []

    def drain(keep: int) -> None:
        nonlocal last_flush
        while len(pending) > keep:
            blk_cfgs, rows, cols, pos, mets, hashes = pending.pop(0)
            na, nf = len(blk_cfgs), len(pos)
            t_wait = time.perf_counter()
            host = D.gather(mets)  # collective in a multi-process sweep
            stats["device_wait_s"] += time.perf_counter() - t_wait
            for ci in blk_cfgs:
                full[ci].update(pos)
            bar.update(na * nf)
            if pid != 0:
                continue
            contiguous = cols == list(range(nf))
            vals = np.stack([_pick(host[m], na, rows, nf, None if contiguous else cols) for m in metrics],
                            axis=-1)  # (configs, frames, metrics)
            check = resumed and any(fi in done_before[ci] for ci in blk_cfgs for fi in pos)
            journal.add_block(blk_cfgs, pos, vals, hashes, only_new=check)
            if out is not None and time.perf_counter() - last_flush > flush_seconds:
                journal.flush()
                last_flush = time.perf_counter()

    done_before = [set(s) for s in full]
    if positional:
        loader = _Loader(dataset, start, first, spec_tree, F, prefetch, frame_sh, skipped, positions=share,
                         num_blocks=num_blocks, global_frames=FG)
    else:
        loader = _Loader(dataset, start, first, spec_tree, F, prefetch, frame_sh, skipped)
    n_skipped_seen = 0
    remote_skipped: list = []
    try:
        for block in loader:
            if positional:  # every process learns the block's global frames (a collective)
                info = D.allgather_host({"pos": block.local_pos, "ok": block.local_ok,
                                         "hash": np.frombuffer(b"".join(bytes.fromhex(h) if ok else b"\0" * 32
                                                                        for h, ok in zip(_aligned(block), block.local_ok)),
                                                               np.uint8).reshape(F, 32)})
                gpos, gok = info["pos"].reshape(-1), info["ok"].reshape(-1)
                cols = [int(c) for c in np.flatnonzero(gok)]
                pos = [int(gpos[c]) for c in cols]
                ghash = info["hash"].reshape(-1, 32)
                hashes = {dataset.ids[int(gpos[c])]: ghash[c].tobytes().hex() for c in cols}
                for c in np.flatnonzero((gpos >= 0) & ~gok):
                    q = int(c) // F
                    if q != pid:
                        remote_skipped.append((dataset.ids[int(gpos[c])], f"unreadable (reported by process {q})"))
                must = [int(gpos[c]) for c in np.flatnonzero(gpos >= 0)]  # unreadable ones too: never skip them
            else:
                pos = [frame_pos[fid] for fid in block.ids]
                cols = list(range(len(pos)))
                hashes = dict(zip(block.ids, block.hashes))
                must = pos
            for g in groups:
                for j, (blk_cfgs, rows, tv) in enumerate(g.blocks):
                    all_done = all(fi in full[ci] for ci in blk_cfgs for fi in must)
                    if all_done and stage.sequential:
                        bad = {frame_pos[s[0]] for s in skipped}
                        remaining = [fi for fi in range(block.first_source, len(dataset)) if fi not in bad]
                        all_done = all(fi in full[ci] for ci in blk_cfgs for fi in remaining)
                    if all_done:
                        stats["chunks_skipped"] += 1
                        continue
                    st = states.get((g.index, j), ())
                    mets, st = g.compiled(tv, st, block.frames, block.mask, block.positions, key_dev, g.cfg_dev,
                                          params_dev)
                    if stage.sequential:
                        states[(g.index, j)] = st
                    pending.append((blk_cfgs, rows, cols, pos, mets, hashes))
                    stats["chunks_computed"] += 1
                    stats["items_computed"] += len(blk_cfgs) * len(pos)
                    drain(keep=1)
            if len(skipped) > n_skipped_seen:
                bar.update((len(skipped) - n_skipped_seen) * len(grid.points))
                n_skipped_seen = len(skipped)
        drain(keep=0)
    finally:
        loader.close()
        bar.close()

    skipped_all = list(skipped) + remote_skipped
    if pid == 0:
        journal.flush()
        journal.close()
    result = SweepResult(grid=grid, skipped_frames=skipped_all, stats=stats, path=out if pid == 0 else None,
                         _journal=journal)
    if pid != 0:
        result._table = Table(journal.header, [])  # the rows live on process 0
    if parquet and out is not None and pid == 0:
        from pathlib import Path

        from floorjax.sweep.table import write_parquet

        write_parquet(result.table, Path(out).with_suffix(".parquet"))
    secs = time.perf_counter() - t_start
    stats.update(traces=counter["traces"], traces_compile=traces_after_compile, seconds=secs,
                 items_per_s=stats["items_computed"] / secs if secs > 0 else float("nan"))
    log.info("sweep %s: %s", stage.name, stats)
    return result


def _pick(a, na: int, rows, nf: int, cols) -> np.ndarray:
    """A chunk's ``(configs, frames)`` metric values of the block's configs (the first ``na`` rows, or ``rows``)
    and frames (the first ``nf`` columns, or ``cols``)."""
    a = np.asarray(a)
    a = a[:na] if rows is None else a[rows]
    return a[:, :nf] if cols is None else a[:, cols]


def _aligned(block: _Block) -> list:
    """A positional block's hashes aligned with its slots (empty text where a slot holds no valid frame)."""
    it = iter(block.hashes)
    return [next(it) if ok else "" for ok in block.local_ok]


__all__ = ["Stage", "Dataset", "SweepResult", "run_sweep"]
