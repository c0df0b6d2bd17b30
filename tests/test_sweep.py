"""Sweep engine: values vs a numpy loop, compile once across chunks, kill-and-resume byte equality, bad grids,
unreadable frames, budget sizing, summaries. Tiny stages and frames: the whole file runs in a few seconds."""

from __future__ import annotations

import csv
import itertools
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from floorjax import sweep
from floorjax.sweep.grid import format_value

# ---------------------------------------------------------------------------------------------------------------
# tiny stages (also imported by test_sweep_multidevice.py's subprocess)


class ThresholdConfig(eqx.Module):
    threshold: jax.Array = eqx.field(converter=jnp.asarray, default=0.5)
    gain: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    mode: str = eqx.field(static=True, default="gt")
    pool: int = eqx.field(static=True, default=1)


def threshold_evaluate(frame, cfg):
    x = frame["img"] * cfg.gain
    if cfg.pool > 1:
        h, w = x.shape
        x = x.reshape(h // cfg.pool, cfg.pool, w // cfg.pool, cfg.pool).mean((1, 3))
    m = x > cfg.threshold if cfg.mode == "gt" else x < cfg.threshold
    truth = frame["truth"] if cfg.pool == 1 else m  # pooled: compare with itself (precision = recall = 1)
    tp = jnp.sum(m & truth)
    precision = tp / jnp.maximum(jnp.sum(m), 1)
    recall = tp / jnp.maximum(jnp.sum(truth), 1)
    return {"frac": m.mean(), "mean_above": jnp.sum(jnp.where(m, x, 0.0)) / jnp.maximum(jnp.sum(m), 1),
            "precision": precision, "recall": recall}


def threshold_numpy(img, truth, threshold, gain, mode, pool):
    x = img.astype(np.float32) * np.float32(gain)
    if pool > 1:
        h, w = x.shape
        x = x.reshape(h // pool, pool, w // pool, pool).mean((1, 3))
    m = x > np.float32(threshold) if mode == "gt" else x < np.float32(threshold)
    t = truth if pool == 1 else m
    tp = (m & t).sum()
    return {"frac": m.mean(), "mean_above": np.where(m, x, 0).sum() / max(m.sum(), 1),
            "precision": tp / max(m.sum(), 1), "recall": tp / max(t.sum(), 1)}


def threshold_stage():
    return sweep.Stage("threshold", ThresholdConfig(), evaluate=threshold_evaluate,
                       choices={"mode": ("gt", "lt")})


class AdaptConfig(eqx.Module):
    """A sequential toy: a threshold that grows by ``rate`` whenever more than ``target`` of the pixels pass."""

    threshold: jax.Array = eqx.field(converter=jnp.asarray, default=0.3)
    rate: jax.Array = eqx.field(converter=jnp.asarray, default=1.1)
    target: float = eqx.field(static=True, default=0.5)


def adapt_init(cfg):
    return {"t": jnp.asarray(cfg.threshold, jnp.float32)}


def adapt_step(state, frame, cfg):
    frac = jnp.mean(frame["img"] > state["t"])
    t = jnp.where(frac > cfg.target, state["t"] * cfg.rate, state["t"] / cfg.rate)
    return {"t": t}, {"frac": frac, "t": state["t"]}


def adapt_stage():
    return sweep.Stage("adapt", AdaptConfig(), init=adapt_init, step=adapt_step)


def tiny_frames(n=10, size=8, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.random((n, size, size), dtype=np.float32)
    truth = rng.random((n, size, size)) > 0.4
    return {"img": img, "truth": truth}


GRID = {"threshold": [0.2, 0.45, 0.7], "gain": [1.0, 1.5], "mode": ["gt", "lt"], "pool": [1, 2]}
GRID2 = {"threshold": [0.2, 0.45, 0.7], "gain": [1.0, 1.5], "mode": ["gt", "lt"]}  # 2 static groups: cheaper


# ---------------------------------------------------------------------------------------------------------------


def _rows(table):
    return {(r[0], r[1], r[-2]): r for r in table.rows}


def test_values_match_numpy_loop(tmp_path):
    frames = tiny_frames()
    res = sweep.run_sweep(threshold_stage(), frames, GRID, out=tmp_path / "t.csv", configs_per_chunk=5,
                          frames_per_chunk=4, progress=False)
    pts = list(itertools.product(*GRID.values()))
    assert len(res.grid) == len(pts) == 24
    assert len(res.table) == 24 * 10 * 4
    assert res.table.columns == ("config", "frame", "threshold", "gain", "mode", "pool", "metric", "value")
    rows = _rows(res.table)
    for ci, (t, g, mode, pool) in enumerate(pts):
        for f in range(10):
            ref = threshold_numpy(frames["img"][f], frames["truth"][f], t, g, mode, pool)
            for m, v in ref.items():
                r = rows[(ci, f"{f:06d}", m)]
                assert r[2:6] == (t, g, mode, pool)
                np.testing.assert_allclose(r[-1], v, rtol=1e-6, atol=1e-7, err_msg=f"{ci} {f} {m}")
    # the file is the table
    assert sweep.Table.read_csv(tmp_path / "t.csv").rows == res.table.rows
    assert not (tmp_path / ".t.csv.parts").exists()


def test_compiles_once_per_static_group_across_padded_chunks():
    # 3 thresholds x 2 gains = 6 configs in chunks of 4 (last padded), 10 frames in chunks of 4 (last padded)
    grid = {"threshold": [0.2, 0.45, 0.7], "gain": [1.0, 1.5], "pool": [1, 2]}
    res = sweep.run_sweep(threshold_stage(), tiny_frames(), grid, configs_per_chunk=4, frames_per_chunk=4,
                          vmap_block=(2, 2), progress=False, cache=False)
    assert res.stats["groups"] == 2
    assert res.stats["chunks_computed"] == 2 * 2 * 3
    assert res.stats["traces"] == 2, "each static group must trace (compile) exactly once"
    assert len(res.table) == 12 * 10 * 4


def test_compile_once_with_equinox_guard():
    # the same property checked with equinox's own retrace guard around the stage function
    calls = eqx.debug.assert_max_traces(threshold_evaluate, max_traces=1)
    stage = sweep.Stage("guarded", ThresholdConfig(), evaluate=calls)
    sweep.run_sweep(stage, tiny_frames(n=7), {"threshold": [0.1, 0.2, 0.3, 0.4, 0.5]}, configs_per_chunk=2,
                    frames_per_chunk=2, vmap_block=(2, 2), progress=False, cache=False)


def test_in_memory_equals_file_and_runs_are_byte_identical(tmp_path):
    # the table depends on vmap_block only, not on the chunk sizes
    a = sweep.run_sweep(threshold_stage(), tiny_frames(), GRID2, out=tmp_path / "a.csv", configs_per_chunk=2,
                        frames_per_chunk=4, vmap_block=(2, 2), progress=False)
    b = sweep.run_sweep(threshold_stage(), tiny_frames(), GRID2, out=tmp_path / "b.csv", configs_per_chunk=8,
                        frames_per_chunk=10, vmap_block=(2, 2), progress=False)
    c = sweep.run_sweep(threshold_stage(), tiny_frames(), GRID2, progress=False, vmap_block=(2, 2))
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert a.table.rows == b.table.rows == c.table.rows
    text = (tmp_path / "a.csv").read_text()
    assert "time" not in text.splitlines()[0]


class _Kill(BaseException):
    """Stands in for SIGKILL: not an Exception, so the engine does not treat it as an unreadable frame."""


def _killing(frames, after):
    n = len(frames["img"])
    count = {"n": 0}

    def load(i):
        count["n"] += 1
        if count["n"] > after:
            raise _Kill(f"killed while loading frame {i}")
        return {k: v[i] for k, v in frames.items()}

    return sweep.Dataset([f"{i:06d}" for i in range(n)], load)


@pytest.mark.parametrize("stage_fn, grid", [
    (threshold_stage, GRID),
    (adapt_stage, {"threshold": [0.2, 0.5], "rate": [1.05, 1.2, 1.5], "target": [0.4, 0.6]}),
    (lambda: noise_stage(), {"scale": [1.0, 2.0, 3.0]}),
], ids=["stateless", "sequential", "keyed"])
def test_kill_and_resume_gives_the_uninterrupted_table(tmp_path, stage_fn, grid):
    frames = tiny_frames(n=12)
    kw = dict(configs_per_chunk=4, frames_per_chunk=4, vmap_block=(2, 2), progress=False, key=jax.random.key(3))
    full = sweep.run_sweep(stage_fn(), frames, grid, out=tmp_path / "full.csv", **kw)
    out = tmp_path / "killed.csv"
    with pytest.raises(_Kill):
        # frame blocks of 4: dies while loading the third block, with earlier chunks journalled
        sweep.run_sweep(stage_fn(), _killing(frames, after=9), grid, out=out, **kw)
    parts = list((tmp_path / ".killed.csv.parts").glob("part-*"))
    assert parts, "chunks finished before the kill must be journalled"
    if "scale" in grid:  # keyed: resuming with another key would mix two sweeps' random numbers
        with pytest.raises(ValueError, match=r"another sweep.*key: .*\[0, 3\]\] -> .*\[0, 99\]\]"):
            sweep.run_sweep(stage_fn(), frames, grid, out=out, resume=True, **{**kw, "key": jax.random.key(99)})
    res = sweep.run_sweep(stage_fn(), frames, grid, out=out, resume=True, **kw)
    assert out.read_bytes() == (tmp_path / "full.csv").read_bytes()
    if stage_fn is threshold_stage:
        # a stateless stage skips every journalled chunk; a sequential one replays unfinished config blocks from
        # the first frame (to rebuild the carried state) but rewrites no row
        assert res.stats["chunks_skipped"] > 0
        assert res.stats["items_computed"] < full.stats["items_computed"]
    # a second resume finds everything done and changes nothing
    again = sweep.run_sweep(stage_fn(), frames, grid, out=out, resume=True, **kw)
    assert again.stats["chunks_computed"] == 0
    assert out.read_bytes() == (tmp_path / "full.csv").read_bytes()


def test_resume_with_other_chunking_and_partial_parts(tmp_path):
    frames = tiny_frames(n=12)
    full = tmp_path / "full.csv"
    sweep.run_sweep(threshold_stage(), frames, GRID2, out=full, vmap_block=(2, 2), progress=False)
    out = tmp_path / "t.csv"
    with pytest.raises(_Kill):
        sweep.run_sweep(threshold_stage(), _killing(frames, after=5), GRID2, out=out, configs_per_chunk=2,
                        frames_per_chunk=2, vmap_block=(2, 2), progress=False)
    with pytest.raises(ValueError, match=r"another sweep.*settings vmap_block: \[2, 2\] -> \[4, 2\]"):
        sweep.run_sweep(threshold_stage(), frames, GRID2, out=out, resume=True, vmap_block=(4, 2), progress=False)
    sweep.run_sweep(threshold_stage(), frames, GRID2, out=out, resume=True, configs_per_chunk=6,
                    frames_per_chunk=6, vmap_block=(2, 2), progress=False)
    assert out.read_bytes() == full.read_bytes()


def test_resume_refuses_a_table_from_another_sweep(tmp_path):
    out = tmp_path / "t.csv"
    sweep.run_sweep(threshold_stage(), tiny_frames(n=3), {"threshold": [0.2]}, out=out, progress=False)
    before = out.read_bytes()
    with pytest.raises(ValueError, match=r"another sweep.*grid keys: \['threshold'\] -> \['gain'\]"):
        sweep.run_sweep(threshold_stage(), tiny_frames(n=3), {"gain": [1.0]}, out=out, resume=True,
                        progress=False)
    with pytest.raises(ValueError, match="another sweep.*grid: the configs' values differ"):
        sweep.run_sweep(threshold_stage(), tiny_frames(n=3), {"threshold": [0.3]}, out=out, resume=True,
                        progress=False)
    assert out.read_bytes() == before
    # a table without its fingerprint proves nothing: refused too
    from floorjax.sweep.table import fingerprint_path

    fingerprint_path(out).unlink()
    with pytest.raises(ValueError, match="no fingerprint"):
        sweep.run_sweep(threshold_stage(), tiny_frames(n=3), {"threshold": [0.2]}, out=out, resume=True,
                        progress=False)
    assert out.read_bytes() == before


def test_subprocess_sigkill_then_resume(tmp_path):
    """A real kill: a child process is SIGKILLed while sweeping; the resumed table equals the uninterrupted one."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "k.csv"
    code = f"""
import sys, time
sys.path.insert(0, {str(Path(__file__).parent)!r})
import test_sweep as T
from floorjax import sweep
frames = T.tiny_frames(n=12)
def load(i):
    time.sleep(0.15)   # slow loading: the parent kills us part-way
    return {{k: v[i] for k, v in frames.items()}}
ds = sweep.Dataset([f"{{i:06d}}" for i in range(12)], load)
sweep.run_sweep(T.threshold_stage(), ds, T.GRID2, out={str(out)!r}, configs_per_chunk=6, frames_per_chunk=2,
                vmap_block=(2, 2), progress=False, prefetch=1)
print("finished")
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    parts = tmp_path / ".k.csv.parts"
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if parts.is_dir() and len(list(parts.glob("part-*"))) >= 4:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    frames = tiny_frames(n=12)
    res = sweep.run_sweep(threshold_stage(), frames, GRID2, out=out, resume=True, configs_per_chunk=6,
                          frames_per_chunk=2, vmap_block=(2, 2), progress=False)
    assert res.stats["chunks_skipped"] > 0
    full = sweep.run_sweep(threshold_stage(), frames, GRID2, out=tmp_path / "full.csv", vmap_block=(2, 2),
                           progress=False)
    assert out.read_bytes() == (tmp_path / "full.csv").read_bytes()
    assert len(full.table) == 12 * 12 * 4


def test_sequential_stage_matches_python_loop():
    frames = tiny_frames(n=9)
    grid = {"threshold": [0.2, 0.5], "rate": [1.05, 1.3]}
    res = sweep.run_sweep(adapt_stage(), frames, grid, configs_per_chunk=2, frames_per_chunk=4,
                          vmap_block=(1, 2), progress=False)
    rows = _rows(res.table)
    for ci, (t0, rate) in enumerate(itertools.product(*grid.values())):
        t = np.float32(t0)
        for f in range(9):
            frac = np.mean(frames["img"][f] > t)
            np.testing.assert_allclose(rows[(ci, f"{f:06d}", "t")][-1], t, rtol=1e-6)
            np.testing.assert_allclose(rows[(ci, f"{f:06d}", "frac")][-1], frac, rtol=1e-6)
            t = np.float32(t * np.float32(rate)) if frac > 0.5 else np.float32(t / np.float32(rate))


def test_budget_sizes_chunks_and_keeps_the_table(tmp_path):
    frames = tiny_frames()
    grid = {"threshold": sweep.linspace_values(0.0, 1.0, 40)}
    kw = dict(vmap_block=(2, 2), frames_per_chunk=10, progress=False)
    big = sweep.run_sweep(threshold_stage(), frames, grid, memory_budget=2 * 1024**3, **kw)
    budget = 12_000
    small = sweep.run_sweep(threshold_stage(), frames, grid, memory_budget=budget, **kw)
    assert big.stats["configs_per_chunk"] == [40]
    assert 2 <= small.stats["configs_per_chunk"][0] < 40
    frame_block = 10 * 8 * 8 * 5  # float32 image + bool truth
    assert small.stats["chunk_bytes"][0] + 2 * frame_block <= budget
    assert small.table.rows == big.table.rows
    with pytest.warns(UserWarning, match="over the memory budget"):
        sweep.run_sweep(threshold_stage(), frames, {"threshold": [0.1, 0.2]}, memory_budget=100, **kw)


def test_unreadable_and_odd_frames_are_reported_and_skipped():
    frames = tiny_frames(n=6)

    def load(i):
        if i == 2:
            raise OSError("corrupt file")
        if i == 4:
            return {"img": np.zeros((4, 4), np.float32), "truth": np.zeros((4, 4), bool)}  # wrong shape
        return {k: v[i] for k, v in frames.items()}

    ids = [f"f{i}" for i in range(6)]
    with pytest.warns(UserWarning, match="skipping"):
        res = sweep.run_sweep(threshold_stage(), sweep.Dataset(ids, load), {"threshold": [0.3, 0.6]},
                              frames_per_chunk=2, progress=False)
    assert [s[0] for s in res.skipped_frames] == ["f2", "f4"]
    assert "corrupt file" in res.skipped_frames[0][1]
    assert res.table.unique("frame") == ["f0", "f1", "f3", "f5"]
    assert len(res.table) == 2 * 4 * 4
    ref = sweep.run_sweep(threshold_stage(), {k: v[[0, 1, 3, 5]] for k, v in frames.items()},
                          {"threshold": [0.3, 0.6]}, progress=False)
    assert [r[2:] for r in ref.table.rows] == [r[2:] for r in res.table.rows]


def test_no_readable_frame_is_an_error():
    def load(i):
        raise OSError("gone")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match="no readable frame"):
            sweep.run_sweep(threshold_stage(), sweep.Dataset(["a", "b"], load), {}, progress=False)


@pytest.mark.parametrize("grid, match", [
    ({"thresold": [0.1]}, r"unknown key 'thresold'.*threshold \(traced\).*mode \(static\)"),
    ({"threshold": ["high"]}, r"grid\['threshold'\]: traced field expects a number"),
    ({"threshold": [True]}, r"grid\['threshold'\]: traced field expects a number"),
    ({"threshold": [float("nan")]}, r"finite"),
    ({"threshold": [[0.1, 0.2]]}, r"shape"),
    ({"mode": [3]}, r"grid\['mode'\]: static field expects a str"),
    ({"mode": ["between"]}, r"expected one of \('gt', 'lt'\)"),
    ({"pool": [2.5]}, r"grid\['pool'\]: static field expects a int"),
    ({"pool": []}, r"at least one value"),
    ([{"threshold": 0.1}, {"gain": 2.0}], r"every point needs the keys"),
    ("threshold=0.1", r"expected a dict"),
])
def test_bad_grids_are_rejected_before_running(grid, match):
    ran = []

    def load(i):
        ran.append(i)
        return {k: v[i] for k, v in tiny_frames(n=2).items()}

    with pytest.raises(ValueError, match=match):
        sweep.run_sweep(threshold_stage(), sweep.Dataset(["a", "b"], load), grid, progress=False)
    assert not ran, "nothing may run (not even loading) before the grid is validated"


def test_explicit_points_and_nested_and_static_tuple_fields():
    class Inner(eqx.Module):
        k: jax.Array = eqx.field(converter=jnp.asarray, default=2.0)

    class Outer(eqx.Module):
        size: tuple = eqx.field(static=True, default=(4, 4))
        inner: Inner = Inner()

    def ev(frame, cfg):
        x = frame["img"][: cfg.size[0], : cfg.size[1]]
        return {"s": jnp.sum(x) * cfg.inner.k}

    st = sweep.Stage("nested", Outer(), evaluate=ev)
    fields = sweep.config_fields(Outer())
    assert fields["size"].kind == "static" and fields["inner.k"].kind == "traced"
    pts = [{"size": (2, 3), "inner.k": 1.0}, {"size": (4, 4), "inner.k": 3.0}, {"size": (2, 3), "inner.k": 0.5}]
    frames = tiny_frames(n=3)
    res = sweep.run_sweep(st, frames, pts, progress=False)
    assert res.stats["groups"] == 2
    assert res.table.column("size")[:3] == ["2x3"] * 3
    for ci, p in enumerate(pts):
        for f in range(3):
            want = frames["img"][f][: p["size"][0], : p["size"][1]].sum() * p["inner.k"]
            got = res.table.where(config=ci, frame=f"{f:06d}").column("value")[0]
            np.testing.assert_allclose(got, want, rtol=1e-5)
    with pytest.raises(ValueError, match="tuple of 2"):
        sweep.make_grid(Outer(), {"size": [(1, 2, 3)]})


def test_multiple_devices_request_is_checked():
    with pytest.raises(ValueError, match="devices"):
        sweep.run_sweep(threshold_stage(), tiny_frames(n=2), {}, devices=len(jax.devices()) + 1, progress=False)


def test_summaries_best_config_and_figures(tmp_path):
    frames = tiny_frames()
    grid = {"threshold": [0.2, 0.45, 0.7], "mode": ["gt", "lt"]}
    res = sweep.run_sweep(threshold_stage(), frames, grid, progress=False)
    best = sweep.best_configs(res.table)
    # reference: mean over frames per config with numpy, argmax
    for metric in ("frac", "precision", "recall", "mean_above"):
        means = []
        for t, mode in itertools.product(*grid.values()):
            means.append(np.mean([threshold_numpy(frames["img"][f], frames["truth"][f], t, 1.0, mode, 1)[metric]
                                  for f in range(10)]))
        assert best[metric]["config"] == int(np.argmax(means))
        np.testing.assert_allclose(best[metric]["mean"], np.max(means), rtol=1e-5)
    fr_means = [np.mean([threshold_numpy(frames["img"][f], frames["truth"][f], t, 1.0, mode, 1)["frac"]
                         for f in range(10)]) for t, mode in itertools.product(*grid.values())]
    t_min, mode_min = list(itertools.product(*grid.values()))[int(np.argmin(fr_means))]
    assert res.best("frac", maximize=False)["values"] == {"threshold": t_min, "mode": mode_min}
    paths = sweep.summary_figures(res.table, tmp_path / "fig", along="threshold", by=("mode",))
    names = sorted(p.name for p in paths)
    assert "pr_curves.png" in names and "heatmap_frac.png" in names and "frac_vs_threshold.png" in names
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    frames_, configs, mat = sweep.plots.frame_matrix(res.table, "frac")
    assert mat.shape == (10, 6) and np.isfinite(mat).all()


def test_table_format_is_deterministic():
    assert format_value(0.1) == "0.1" and format_value((300, 535)) == "300x535" and format_value(3) == "3"
    assert sweep.linspace_values(2.0, 5.0, 10)[3] == 3.0
    from floorjax.sweep.table import format_metric

    assert format_metric(np.float32(1 / 3)) == "0.333333343"
    # '%.9g' round-trips every float32 exactly (9 significant digits suffice); no fallback condition
    vals = np.random.default_rng(0).standard_normal(2000).astype(np.float32) * np.float32(1e3)
    assert all(np.float32(float(format_metric(v))) == v for v in vals)
    assert format_metric(np.float32("nan")) == "nan" and format_metric(np.int32(7)) == "7"


def test_csv_is_readable_by_the_csv_module(tmp_path):
    out = tmp_path / "t.csv"
    sweep.run_sweep(threshold_stage(), tiny_frames(n=2), {"mode": ["gt", "lt"]}, out=out, progress=False)
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 4 and set(rows[0]) == {"config", "frame", "mode", "metric", "value"}


# ---------------------------------------------------------------------------------------------------------------
# adapters for floorjax's stages


def _pcam_inputs(n=4, h=40, w=60, seed=3):
    from floorjax.sweep import stages

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = np.full((h, w, 3), 120, np.uint8)
        rgb[h // 2:] = rng.integers(100, 140, (h - h // 2, w, 3))  # a floor-ish bottom half
        rgb[h // 2: h // 2 + 6, 10 * i: 10 * i + 15] = 250  # an obstacle moving right
        floor = np.zeros((h, w), bool)
        floor[h // 2:] = True
        floor[h // 2: h // 2 + 6, 10 * i: 10 * i + 15] = False
        depth = np.where(rng.random((h, w)) < 0.1, np.nan, 1.0).astype(np.float32)
        out.append(stages.pcam_frame(rgb, floor, depth))
    return out


def _cell_truth_numpy(mask, known, cfg):
    from floorjax.pcam import detector as pcam

    my, mx, h0, h1 = pcam.fused_weights(mask.shape, cfg.size, cfg.grid)
    kf = my @ known[h0:h1].astype(np.float64) @ mx.T
    ff = my @ (mask & known)[h0:h1].astype(np.float64) @ mx.T
    return ff >= 0.5 * np.maximum(kf, 1e-12), kf >= 0.5


def test_pcam_stage_matches_pcam_functions():
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    frames = _pcam_inputs()
    ds = sweep.Dataset([f"f{i}" for i in range(4)], lambda i: frames[i])
    base = pcam.PcamConfig.paper(size=(20, 30), grid=(5, 3))
    grid = {"threshold": [10.0, 25.0], "rule": ["algorithm", "text"]}
    res = sweep.run_sweep(stages.pcam_stage(base), ds, grid, vmap_block=(2, 2), progress=False)
    assert res.table.unique("metric") == sorted(stages.PCAM_METRICS)
    stack = np.stack([f["rgb"] for f in frames])
    run = jax.jit(lambda c: pcam.run(pcam.init(c), stack, c)[1])
    for ci, p in enumerate(res.grid.points):
        cfg = sweep.grid.with_static(base, {"rule": p["rule"]})
        cfg = pcam.with_threshold(cfg, p["threshold"])
        info = run(cfg)
        got = res.table.where(config=ci)
        for f in range(4):
            rows = {r[-2]: r[-1] for r in got.where(frame=f"f{f}").rows}
            fm = np.asarray(info.filtered[f])
            np.testing.assert_allclose(rows["threshold"], float(info.threshold[f]), rtol=1e-6)
            np.testing.assert_allclose(rows["floor_fraction"], np.mean(fm == 0), rtol=1e-6)
            truth, scored = _cell_truth_numpy(frames[f]["floor"], frames[f]["known"], cfg)
            np.testing.assert_allclose(rows["cell_accuracy"], np.mean(((fm == 0) == truth)[scored]), rtol=1e-6)


def test_pcam_stage_independent_frames_and_bad_grid():
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    frames = _pcam_inputs(n=3)
    ds = sweep.Dataset(["a", "b", "c"], lambda i: frames[i])
    base = pcam.PcamConfig.paper(size=(20, 30), grid=(5, 3))
    res = sweep.run_sweep(stages.pcam_stage(base, sequential=False), ds,
                          {"threshold": [10.0, 30.0], "grid": [(5, 3), (4, 5)]}, vmap_block=(2, 2), progress=False)
    assert res.stats["groups"] == 2
    stack = np.stack([f["rgb"] for f in frames])
    detect = jax.jit(lambda t, c: pcam.detect_stack(stack, t, c).filtered)
    for ci, p in enumerate(res.grid.points):
        cfg = sweep.grid.with_static(base, {"grid": p["grid"]})
        fms = np.asarray(detect(p["threshold"], cfg))
        for f in range(3):
            got = res.table.where(config=ci, frame="abc"[f], metric="floor_fraction").column("value")[0]
            np.testing.assert_allclose(got, np.mean(fms[f] == 0), rtol=1e-6)
    with pytest.raises(ValueError, match="rule"):
        sweep.run_sweep(stages.pcam_stage(base), ds, {"rule": ["sometimes"]}, progress=False)
    with pytest.raises(ValueError, match="grid"):
        sweep.run_sweep(stages.pcam_stage(base), ds, {"grid": [(50, 3)]}, progress=False)


def test_pcam_stage_avoidance_config_is_data_not_a_stale_closure():
    """Two avoidance configs, each created, swept and freed in turn (so the second may reuse the first's id): each
    run's speed and steering follow its own config, and the second run reuses the compiled chunk."""
    import gc

    from floorjax.pcam import avoidance
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    frames = _pcam_inputs(n=2)
    ds = sweep.Dataset(["f0", "f1"], lambda i: frames[i])
    base = pcam.PcamConfig.paper(size=(20, 30), grid=(5, 3))
    grid = {"threshold": [10.0, 25.0]}
    detect = jax.jit(lambda t: pcam.detect_stack(np.stack([f["rgb"] for f in frames]), t, base).filtered)
    command = jax.jit(avoidance.command)
    got = {}
    for max_speed, fov in ((0.25, 1.0), (0.7, 1.4)):
        res = sweep.run_sweep(stages.pcam_stage(base, sequential=False,
                                                avoidance_config=avoidance.AvoidanceConfig(max_speed=max_speed,
                                                                                           fov_rad=fov)),
                              ds, grid, vmap_block=(2, 2), progress=False)
        gc.collect()
        ref_cfg = avoidance.AvoidanceConfig(max_speed=max_speed, fov_rad=fov)
        for ci, t in enumerate(grid["threshold"]):
            fms = detect(t)
            for f in range(2):
                cmd = command(fms[f], ref_cfg)
                rows = {r[-2]: r[-1] for r in res.table.where(config=ci, frame=f"f{f}").rows}
                np.testing.assert_allclose(rows["speed_mps"], float(cmd.speed_mps), rtol=1e-6, atol=1e-7)
                np.testing.assert_allclose(rows["steer_rad"], float(cmd.steer_rad), rtol=1e-6, atol=1e-7)
        got[max_speed] = (res.table.where(metric="speed_mps").column("value"), res.stats["traces"])
    assert got[0.25][0] != got[0.7][0], "the second config's metrics must differ from the first's"
    assert max(got[0.7][0]) > 0.25
    assert got[0.7][1] == 0, "a new avoidance config of the same structure reuses the compiled chunk"


def _colour_frames(n=3, h=24, w=32, seed=5):
    from floorjax.colour import segment as S
    from floorjax.sweep import stages

    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        rgb = rng.integers(0, 255, (h, w, 3)).astype(np.uint8)
        rgb[h // 2:] = (rng.normal(0, 6, (h - h // 2, w, 3)) + [90, 110, 70 + 10 * i]).clip(0, 255).astype(np.uint8)
        truth = np.zeros((h, w), bool)
        truth[h // 2:] = True
        inp = S.SweepInputs(rgb, truth & (rng.random((h, w)) < 0.7), np.ones((h, w), bool), truth,
                            rng.random((h, w)) < 0.9, np.zeros((h, w), bool))
        frames.append(stages.colour_frame(inp))
    return frames


_colour_distance = jax.jit(lambda key, rgb, train, cfg: _colour_distance_impl(key, rgb, train, cfg))


def _colour_distance_impl(key, rgb, train, cfg):
    from floorjax.colour import segment as S
    from floorjax.colour import spaces as colour

    k_floor, _ = jax.random.split(key)
    feats = colour.features(rgb, cfg.space)
    fit = S.fit_model(k_floor, feats, train, cfg)
    return S.floor_distance(feats, fit.gaussians, jnp.ones(train.shape, bool), cfg)


def test_colour_stage_matches_direct_segmentation_and_sklearn():
    from sklearn.metrics import f1_score, jaccard_score, precision_score, recall_score

    from floorjax.colour import segment as S
    from floorjax.sweep import stages

    frames = _colour_frames()
    ds = sweep.Dataset(["a", "b", "c"], lambda i: frames[i])
    cfg = S.SegmentConfig(k=2, stride=1, use_roi=False, obstacle_k=0, space="lab", connected=False, smooth=0,
                          row_bands=0)  # per-pixel reference below
    key = jax.random.key(11)
    # hsv and lab: HSV distances are compared x10 (the paper's grids), LAB as they are
    points = [{"space": "hsv", "threshold": 30.0}, {"space": "lab", "threshold": 1.5},
              {"space": "lab", "threshold": 6.0}]
    with pytest.raises(ValueError, match="key"):  # a random stage needs the caller's key
        sweep.run_sweep(stages.colour_stage(cfg), ds, points, progress=False)
    res = sweep.run_sweep(stages.colour_stage(cfg), ds, points, vmap_block=(3, 2), progress=False, key=key)
    for ci, p in enumerate(points):
        c = sweep.grid.with_static(cfg, {"space": p["space"]})
        for f in range(3):
            # frame f's own key: fold_in(key, position in the dataset)
            dist = np.asarray(_colour_distance(jax.random.fold_in(key, f), frames[f]["rgb"], frames[f]["train"], c))
            pred = (dist < p["threshold"] / (10.0 if p["space"] == "hsv" else 1.0))
            known, truth = frames[f]["known"], frames[f]["truth"]
            y, yp = truth[known], pred[known]
            vals = {r[-2]: r[-1] for r in res.table.where(config=ci, frame="abc"[f]).rows}
            np.testing.assert_allclose(vals["precision"], precision_score(y, yp, zero_division=0), atol=1e-6)
            np.testing.assert_allclose(vals["recall"], recall_score(y, yp, zero_division=0), atol=1e-6)
            np.testing.assert_allclose(vals["f"], f1_score(y, yp, zero_division=0), atol=1e-6)
            np.testing.assert_allclose(vals["iou"], jaccard_score(y, yp, zero_division=0), atol=1e-6)
    # sweeping a fitting knob refits per config (prepare folded in), with the same per-frame keys
    res2 = sweep.run_sweep(stages.colour_stage(cfg), ds, {"reg": [0.5, 4.0], "threshold": [3.0]},
                           vmap_block=(2, 2), progress=False, key=key)
    for ci, reg in enumerate([0.5, 4.0]):
        c = sweep.grid.with_traced(cfg, {"reg": reg})
        dist = np.asarray(_colour_distance(jax.random.fold_in(key, 1), frames[1]["rgb"], frames[1]["train"], c))
        known, truth = frames[1]["known"], frames[1]["truth"]
        got = res2.table.where(config=ci, frame="b", metric="f").column("value")[0]
        np.testing.assert_allclose(got, f1_score(truth[known], (dist < 3.0)[known], zero_division=0), atol=1e-6)


def test_colour_grid_is_the_papers():
    from floorjax.colour import segment as S
    from floorjax.sweep import stages

    pts = stages.colour_grid()
    by = {sp: [p["threshold"] for p in pts if p["space"] == sp] for sp in ("rgb", "hsv", "lab")}
    np.testing.assert_allclose(by["rgb"], np.linspace(2.0, 5.0, 10))
    np.testing.assert_allclose(by["lab"], np.linspace(2.0, 5.0, 10))
    np.testing.assert_allclose(by["hsv"], np.linspace(20.0, 50.0, 10))
    assert S.distance_scale("hsv") == 10.0 and S.distance_scale("lab") == 1.0
    assert [p["threshold"] for p in stages.colour_grid(("hsv",), steps=4)] == [20.0, 30.0, 40.0, 50.0]
    with pytest.raises(ValueError, match="spaces"):
        stages.colour_grid(("xyz",))


# a random toy stage: prepare draws from the frame's key
class NoiseConfig(eqx.Module):
    scale: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)


def noise_prepare(frame, cfg, key):
    return {"u": jax.random.uniform(key), "img": frame["img"]}


def noise_evaluate(feats, cfg):
    return {"u": feats["u"] * cfg.scale, "first": feats["img"][0, 0] * cfg.scale}


def noise_stage():
    return sweep.Stage("noise", NoiseConfig(), evaluate=noise_evaluate, prepare=noise_prepare, keyed=True)


def test_keyed_stage_gets_one_key_per_frame_from_the_caller():
    frames = tiny_frames(n=7)
    frames["img"][3] = frames["img"][2]  # two equal frames still draw different numbers
    key = jax.random.key(4)
    grid = {"scale": [1.0, 2.0]}
    a = sweep.run_sweep(noise_stage(), frames, grid, frames_per_chunk=2, vmap_block=(1, 2), progress=False, key=key)
    b = sweep.run_sweep(noise_stage(), frames, grid, frames_per_chunk=8, vmap_block=(1, 2), progress=False, key=key)
    assert a.table.rows == b.table.rows, "keys must not depend on the chunking"
    u = [a.table.where(config=0, frame=f"{f:06d}", metric="u").column("value")[0] for f in range(7)]
    ref = [float(jax.random.uniform(jax.random.fold_in(key, f))) for f in range(7)]
    np.testing.assert_allclose(u, ref, rtol=1e-6)
    assert len(set(u)) == 7
    other = sweep.run_sweep(noise_stage(), frames, grid, vmap_block=(1, 2), progress=False, key=jax.random.key(5))
    assert other.table.where(metric="u").rows != a.table.where(metric="u").rows
    with pytest.raises(ValueError, match="key"):
        sweep.run_sweep(noise_stage(), frames, grid, progress=False)
    with pytest.raises(ValueError, match="prepare"):
        sweep.Stage("bad", NoiseConfig(), evaluate=noise_evaluate, keyed=True)


def test_best_along_picks_the_best_mean_per_group():
    # hand-made tidy table: space a's single best value (0.95 at th 2) is not its best mean (th 3: 0.8)
    rows = []
    vals = {("a", 1.0): [0.1, 0.2], ("a", 2.0): [0.95, 0.3], ("a", 3.0): [0.8, 0.8],
            ("b", 10.0): [0.5, float("nan")], ("b", 20.0): [0.4, 0.45]}
    ci = 0
    for (sp, th), fs in vals.items():
        for fi, f in enumerate(fs):
            for m, v in (("f", f), ("precision", f / 2), ("recall", 1 - f if np.isfinite(f) else f)):
                rows.append((ci, f"fr{fi}", sp, th, m, v))
        ci += 1
    table = sweep.Table(("config", "frame", "space", "threshold", "metric", "value"), rows)
    best = sweep.best_along(table)
    assert list(best) == ["a", "b"]
    assert best["a"]["threshold"] == 3.0 and best["a"]["f"] == pytest.approx(0.8)
    assert best["a"]["precision"] == pytest.approx(0.4) and best["a"]["recall"] == pytest.approx(0.2)
    assert best["a"]["per_frame_f"] == {"fr0": pytest.approx(0.8), "fr1": pytest.approx(0.8)}
    # NaN values are ignored: b at 10 has mean 0.5 over its one finite frame, above 0.425 at 20
    assert best["b"]["threshold"] == 10.0 and best["b"]["f"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="metric"):
        sweep.best_along(table, metric="accuracy")


def test_localize_stage_matches_particle_filter_steps():
    from floorjax.core.occupancy import OccupancyMap
    from floorjax.localize import particle_filter as pf
    from floorjax.localize.distance_field import DistanceField
    from floorjax.localize.edges import EdgePoints
    from floorjax.sweep import stages

    grid_map = np.zeros((30, 30), np.int8)
    grid_map[0, :] = grid_map[-1, :] = grid_map[:, 0] = grid_map[:, -1] = 1
    field = DistanceField.from_map(OccupancyMap(jnp.asarray(grid_map), 0.1, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(2)
    steps = []
    pose = np.array([1.5, 1.5, 0.0], np.float32)
    for t in range(6):
        odom = np.array([0.1, 0.0, 0.05], np.float32)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        pose = pose + np.array([c * 0.1, s * 0.1, 0.05], np.float32)
        xy = rng.uniform(-1, 1, (12, 2)).astype(np.float32)
        steps.append(stages.localize_frame(odom, xy, rng.random(12) < 0.8, pose))
    ds = sweep.Dataset([f"s{t}" for t in range(6)], lambda i: steps[i])
    base = stages.localize_config(field, num_particles=64, start=(1.5, 1.5, 0.0))
    grid = {"pf.sigma": [0.05, 0.2], "num_particles": [64]}
    res = sweep.run_sweep(stages.localize_stage(base), ds, grid, vmap_block=(2, 2), progress=False)
    # jitted reference, compiled once (eager lax.map / lax.cond recompile on every call)
    stepper = jax.jit(lambda k, s, o, xy, v, c: pf.step(k, s, o, EdgePoints(xy, v), c.field, c.pf))
    for ci, sig in enumerate([0.05, 0.2]):
        cfg = sweep.grid.with_traced(base, {"pf.sigma": sig})
        st = pf.init_gaussian(jax.random.key(0), 64, cfg.start, cfg.start_std)
        for t in range(6):
            key = jax.random.fold_in(jax.random.key(0), t)
            st, info = stepper(key, st, steps[t]["odom"], steps[t]["xy"], steps[t]["valid"], cfg)
            err = np.hypot(*(np.asarray(info.estimate[:2]) - steps[t]["truth"][:2]))
            got = res.table.where(config=ci, frame=f"s{t}", metric="position_error").column("value")[0]
            np.testing.assert_allclose(got, err, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="pf.weight"):
        sweep.make_grid(base, {"pf.weight": ["psychic"]}, {"pf.weight": pf.WEIGHTS})


@pytest.mark.slow
def test_tour_notebook_executes(tmp_path, monkeypatch):
    """experiments/tour.ipynb runs top to bottom (real frames when ../shared/data exists, synthetic otherwise)."""
    nbformat = pytest.importorskip("nbformat", reason="notebook test needs nbformat, nbclient, ipykernel")
    nbclient = pytest.importorskip("nbclient", reason="notebook test needs nbformat, nbclient, ipykernel")
    pytest.importorskip("ipykernel", reason="notebook test needs nbformat, nbclient, ipykernel")
    root = Path(__file__).resolve().parents[1]
    nb = nbformat.read(root / "experiments" / "tour.ipynb", as_version=4)
    monkeypatch.setenv("FLOORJAX_TOUR_OUT", str(tmp_path))
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(root / "experiments")}}).execute()
    for name in ("frames.png", "pcam_fm.png", "colour_pr_f.png", "localization.png", "pcam_sweep.png",
                 "colour_sweep.csv", "pcam_sweep.csv"):
        assert (tmp_path / name).stat().st_size > 0, name
    # the notebook shows (not only writes) the sweeps' figures, and ends on the table read back as a frame
    cells = [c for c in nb.cells if c.cell_type == "code"]
    for fig in ("colour_pr_f.png", "pcam_sweep.png"):
        cell = next(c for c in cells if f'show(OUT / "{fig}")' in c.source)
        assert any("image/png" in o.get("data", {}) for o in cell.outputs), f"{fig} is not displayed"
    table_cell = next(c for c in cells if "sweep.read_table" in c.source)
    shown = [o for o in table_cell.outputs if o.get("output_type") == "execute_result"]
    assert shown and "text/plain" in shown[-1]["data"], "the table cell displays the table"
    table = sweep.Table.read_csv(tmp_path / "pcam_sweep.csv")
    acc = [v for v in table.where(metric="cell_accuracy").column("value") if np.isfinite(v)]
    # chance is ~0.5 and an all-floor answer scores the floor-cell fraction: a working sweep's best is far above
    assert acc and max(acc) > 0.85


def test_cli_pcam_sweep_resume_and_bad_input(tmp_path, capsys):
    import json

    import cv2

    from floorjax.cli import main

    rng = np.random.default_rng(0)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(3):
        im = np.full((40, 60, 3), 120, np.uint8)
        im[20:] = rng.integers(90, 130, (20, 60, 3))
        im[20:26, 15 * i: 15 * i + 15] = 250
        cv2.imwrite(str(imgs / f"f{i}.png"), im)
    (imgs / "broken.png").write_bytes(b"not an image")
    out = tmp_path / "t.csv"
    argv = ["sweep", "--stage", "pcam", str(imgs), "--grid", "threshold=20:40:3", "--grid", "rule=algorithm,text",
            "--grid", "size=20x30", "--grid", "grid=5x3", "--out", str(out), "--json", "--no-progress",
            "--memory-budget", "64M"]
    rc = main(argv)
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 1, "an unreadable image gives a nonzero exit, the others are still swept"
    assert [s[0] for s in summary["skipped_frames"]] == ["broken"]
    assert summary["configs"] == 6 and summary["frames"] == 3
    table = sweep.Table.read_csv(out)
    assert table.columns == ("config", "frame", "threshold", "rule", "size", "grid", "metric", "value")
    # the same sweep from Python gives the same rows
    from floorjax.pcam import detector as pcam
    from floorjax.sweep import stages

    frames = [stages.pcam_frame(cv2.cvtColor(cv2.imread(str(imgs / f"f{i}.png")), cv2.COLOR_BGR2RGB))
              for i in range(3)]
    ref = sweep.run_sweep(stages.pcam_stage(pcam.PcamConfig()), sweep.Dataset(["f0", "f1", "f2"], lambda i: frames[i]),
                          {"threshold": [20.0, 30.0, 40.0], "rule": ["algorithm", "text"], "size": [(20, 30)],
                           "grid": [(5, 3)]}, out=tmp_path / "ref.csv", progress=False)
    assert (tmp_path / "ref.csv").read_bytes() == out.read_bytes()  # (no truth here: accuracy rows are NaN)
    assert len(ref.table) == len(table)
    before = out.read_bytes()
    assert main(argv + ["--resume"]) == 1
    assert out.read_bytes() == before
    capsys.readouterr()
    assert main(["sweep", "--stage", "pcam", str(imgs), "--grid", "treshold=1,2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'treshold'" in err and "threshold" in err
    assert main(["sweep", "--stage", "pcam", str(imgs), "--grid", "rule=3:4:2", "--out", str(out)]) == 2
    assert "expected one of" in capsys.readouterr().err
