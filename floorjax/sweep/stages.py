"""Sweep adapters for floorjax's stages: PCAM floor detection, colour floor segmentation, particle-filter
localization.

Each ``*_stage()`` returns a :class:`~floorjax.sweep.engine.Stage`; grid keys are the stage config's fields
(:class:`floorjax.pcam.detector.PcamConfig`, :class:`floorjax.colour.segment.SegmentConfig`). The config-independent part of each
stage (PCAM's cell means, the colour model's distance image) is the stage's ``prepare``: it runs once per frame
and static group, and only the cheap decision runs per config. Swept leaves that the prepared part reads (for
colour: the model-fitting knobs such as ``reg``) make the engine run it per config instead (``prepare_uses``).

Frame pytrees (what a :class:`~floorjax.sweep.engine.Dataset` loader returns, numpy):

* PCAM (:func:`pcam_frame`): ``rgb (H, W, 3) uint8`` RGB order; ``floor (H, W) bool`` per-pixel floor truth and
  ``known (H, W) bool`` pixels with depth (all False without truth); ``has_truth () bool``.
* colour (:func:`colour_frame`): the fields of :class:`floorjax.colour.segment.SweepInputs` (rgb, train, roi, truth,
  known, obstacle).
* localize (:func:`localize_frame`): one step of a trajectory: ``odom (3,)``, edge points ``xy (e, 2)`` /
  ``valid (e,)`` in the robot frame, ``truth (3,)`` pose.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from floorjax.localize import particle_filter as _pf
from floorjax.localize.distance_field import DistanceField
from floorjax.sweep.engine import Stage

# ------------------------------------------------------------------------------------------------------- PCAM

PCAM_METRICS = ("floor_fraction", "threshold", "cell_accuracy", "precision", "recall", "f", "speed_mps",
                "steer_rad")


def pcam_frame(rgb, floor=None, depth=None) -> dict:
    """One PCAM sweep frame from an RGB uint8 image and optional per-pixel floor truth and depth (metres, NaN or
    0 = no reading). Without truth the accuracy metrics are NaN."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb: expected shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected dtype uint8, got {rgb.dtype}")
    h, w = rgb.shape[:2]
    if floor is None:
        return {"rgb": rgb, "floor": np.zeros((h, w), bool), "known": np.zeros((h, w), bool),
                "has_truth": np.asarray(False)}
    floor = np.asarray(floor, bool)
    if floor.shape != (h, w):
        raise ValueError(f"floor: expected shape {(h, w)}, got {floor.shape}")
    if depth is None:
        known = np.ones((h, w), bool)
    else:
        depth = np.asarray(depth, np.float32)
        known = np.isfinite(depth) & (np.nan_to_num(depth) > 0)
    return {"rgb": rgb, "floor": floor, "known": known, "has_truth": np.asarray(True)}


def _pcam_prepare(frame, cfg):
    from floorjax.pcam import detector as pcam

    means = pcam.cell_inputs(frame["rgb"], cfg)
    h, w = frame["rgb"].shape[:2]
    my, mx, h0, h1 = pcam.fused_weights((h, w), tuple(cfg.size), tuple(cfg.grid))
    my = jnp.asarray(my, jnp.float32)
    mx = jnp.asarray(mx, jnp.float32)
    known = frame["known"][h0:h1].astype(jnp.float32)
    floor = (frame["floor"] & frame["known"])[h0:h1].astype(jnp.float32)
    hi = jax.lax.Precision.HIGHEST
    kf = jnp.matmul(jnp.matmul(my, known, precision=hi), mx.T, precision=hi)
    ff = jnp.matmul(jnp.matmul(my, floor, precision=hi), mx.T, precision=hi)
    # experiments/pcam_accuracy.py's cell truth: floor when >= half of the known pixels are floor; cells with
    # fewer than half of their pixels known are not scored
    truth = ff >= 0.5 * jnp.maximum(kf, 1e-12)
    scored = (kf >= 0.5) & frame["has_truth"]
    return {"means": means, "truth": truth, "scored": scored}


def _pcam_metrics(filtered, t, feats, avoid_cfg):
    from floorjax.pcam import avoidance

    floor = filtered == 0
    truth, scored = feats["truth"], feats["scored"]
    n = jnp.sum(scored)
    ok = n > 0
    nan = jnp.float32(jnp.nan)
    f32 = jnp.float32
    acc = jnp.sum((floor == truth) & scored, dtype=f32) / jnp.maximum(n, 1)
    tp = jnp.sum(floor & truth & scored, dtype=f32)
    fp = jnp.sum(floor & ~truth & scored, dtype=f32)
    fn = jnp.sum(~floor & truth & scored, dtype=f32)
    prec = jnp.where(tp + fp > 0, tp / jnp.maximum(tp + fp, 1), 0.0)
    rec = jnp.where(tp + fn > 0, tp / jnp.maximum(tp + fn, 1), 0.0)
    f = jnp.where(2 * tp + fp + fn > 0, 2 * tp / jnp.maximum(2 * tp + fp + fn, 1), 0.0)
    cmd = avoidance.command(filtered, avoid_cfg)
    return {
        "floor_fraction": jnp.mean(floor.astype(f32)),
        "threshold": jnp.asarray(t, f32),
        "cell_accuracy": jnp.where(ok, acc, nan),
        "precision": jnp.where(ok, prec, nan),
        "recall": jnp.where(ok, rec, nan),
        "f": jnp.where(ok, f, nan),
        "speed_mps": cmd.speed_mps.astype(f32),
        "steer_rad": cmd.steer_rad.astype(f32),
    }


# Module-level stage functions (the same objects for every pcam_stage() call, so compiled chunks are reused);
# the avoidance config reaches them as the stage's traced ``params``, never through a closure or a cache.
def _pcam_init(c):
    from floorjax.pcam import detector as pcam

    return pcam.init(c)


def _pcam_step(state, feats, c, avoid_cfg):
    from floorjax.pcam import detector as pcam

    st, info = pcam.step_means(state, feats["means"], c)
    return st, _pcam_metrics(info.filtered, info.threshold, feats, avoid_cfg)


def _pcam_evaluate(feats, c, avoid_cfg):
    from floorjax.pcam import detector as pcam

    det = pcam.detect_means(feats["means"], c.threshold, c)
    return _pcam_metrics(det.filtered, c.threshold, feats, avoid_cfg)


#: PcamConfig leaves the region fill does not read (the threshold and its update): configs that differ only in these
#: share one bottleneck map per frame (:mod:`floorjax.pcam.bottleneck`), and each is one comparison per cell
PCAM_CHEAP_KEYS = ("threshold", "ref_variance", "growth", "step_size", "t_min", "t_max")


def _pcam_shared(feats, c, avoid_cfg):
    from floorjax.pcam import bottleneck

    return {"scores": bottleneck.fill_scores(feats["means"], c), "truth": feats["truth"], "scored": feats["scored"]}


def _pcam_shared_step(state, sh, c, avoid_cfg):
    """:func:`_pcam_step` from the frame's fill scores (the same filtered matrix, bit for bit)."""
    from floorjax.pcam import bottleneck
    from floorjax.pcam import detector as pcam

    det = bottleneck.detect_at(sh["scores"], state.threshold, c)
    new_t, _, _ = pcam.update_threshold(state.threshold, det.filtered, c)
    return pcam.ThresholdState(new_t), _pcam_metrics(det.filtered, state.threshold, sh, avoid_cfg)


def _pcam_shared_evaluate(sh, c, avoid_cfg):
    from floorjax.pcam import bottleneck

    det = bottleneck.detect_at(sh["scores"], c.threshold, c)
    return _pcam_metrics(det.filtered, c.threshold, sh, avoid_cfg)


def pcam_stage(config=None, *, sequential: bool = True, avoidance_config=None) -> Stage:
    """PCAM floor detection (paper 000) as a sweep stage.

    Args:
        config: base :class:`floorjax.pcam.detector.PcamConfig` (default ``PcamConfig()``, the improved method;
            ``PcamConfig.paper()`` for the plain transcription). Grid keys: its fields, e.g. ``threshold``
            (initial), ``size`` (``(300, 535)``), ``grid`` (``(37, 5)``), ``rule``, ``chroma_weight``.
        sequential: frames are a sequence in dataset order and the adaptive threshold is carried from frame to
            frame (``rule`` matters); False detects every frame independently at ``threshold``.
        avoidance_config: :class:`floorjax.pcam.avoidance.AvoidanceConfig` for the speed/steer metrics (the
            stage's ``params``: traced, not swept; one compiled chunk serves every value of it).

    Metrics per frame: ``floor_fraction`` (fraction of floor cells), ``threshold`` (the ``t`` used),
    ``cell_accuracy``, ``precision``, ``recall``, ``f`` of the floor cells against the cell truth (NaN without
    truth), ``speed_mps``, ``steer_rad``.

    Configs that differ only in :data:`PCAM_CHEAP_KEYS` (e.g. a threshold axis) share the frame's region fill:
    its bottleneck map (:func:`floorjax.pcam.bottleneck.fill_scores`) is computed once per frame and such
    subgroup, and each config's floor mask is one comparison, bit-identical to
    :func:`floorjax.pcam.detector.detect_means` (the engine's shared path, ``stats["shared_block"]``).
    """
    from floorjax.pcam import avoidance
    from floorjax.pcam import detector as pcam

    cfg = pcam.PcamConfig() if config is None else config
    avoid_cfg = avoidance.AvoidanceConfig() if avoidance_config is None else avoidance_config
    if not isinstance(avoid_cfg, avoidance.AvoidanceConfig):
        raise ValueError(f"avoidance_config: expected a floorjax.pcam.avoidance.AvoidanceConfig, got "
                         f"{type(avoid_cfg).__name__}")

    def check(c, frame):
        pcam.validate(c)
        h, w = np.shape(frame["rgb"])[:2]
        kept = c.size[0] - c.size[0] // 2
        if c.grid[0] > kept or c.grid[1] > c.size[1]:
            raise ValueError(f"grid: {c.grid} cells do not fit the bottom half of a {c.size} resize")
        if h < 2 or w < 1:
            raise ValueError(f"frames: {h}x{w} images are too small for PCAM")

    choices = {"rule": pcam.RULES, "sample_reduce": ("mean", "median"), "connect": (True, False)}
    if sequential:
        return Stage("pcam", cfg, init=_pcam_init, step=_pcam_step, prepare=_pcam_prepare, choices=choices,
                     check=check, params=avoid_cfg, cheap_keys=PCAM_CHEAP_KEYS, shared=_pcam_shared,
                     shared_step=_pcam_shared_step)
    return Stage("pcam", cfg, evaluate=_pcam_evaluate, prepare=_pcam_prepare, choices=choices, check=check,
                 params=avoid_cfg, cheap_keys=PCAM_CHEAP_KEYS, shared=_pcam_shared,
                 shared_evaluate=_pcam_shared_evaluate)


# ----------------------------------------------------------------------------------------------------- colour

COLOUR_FIT_LEAVES = ("reg", "min_points", "min_mass_fraction", "tol", "floor_tolerance", "obstacle_height",
                     "noise_sigmas", "luminance_scale")


def colour_frame(inputs) -> dict:
    """A colour sweep frame from :class:`floorjax.colour.segment.SweepInputs` (or a dict with its fields), as numpy."""
    from floorjax.colour.segment import SweepInputs

    if isinstance(inputs, SweepInputs):
        inputs = inputs._asdict()
    need = ("rgb", "train", "roi", "truth", "known", "obstacle")
    missing = [k for k in need if k not in inputs]
    if missing:
        raise ValueError(f"inputs: missing fields {missing}; expected {need}")
    out = {k: np.asarray(inputs[k]) for k in need}
    if out["rgb"].ndim != 3 or out["rgb"].shape[-1] != 3 or out["rgb"].dtype != np.uint8:
        raise ValueError(f"inputs.rgb: expected (H, W, 3) uint8, got {out['rgb'].shape} {out['rgb'].dtype}")
    for k in need[1:]:
        if out[k].shape != out["rgb"].shape[:2]:
            raise ValueError(f"inputs.{k}: expected shape {out['rgb'].shape[:2]}, got {out[k].shape}")
        out[k] = out[k].astype(bool)
    return out


def _colour_prepare(frame, cfg, key):
    """The frame's labelling distance (``(h, w)``, HSV already x :data:`~floorjax.colour.segment.HSV_DISTANCE_SCALE`)
    from its own key (k-means++ seeding of the floor and obstacle models)."""
    from floorjax.colour import segment as S

    k_floor, k_obs = jax.random.split(key)
    feats = S.frame_features(frame["rgb"], cfg)
    fit_feats = S.fit_features(frame["rgb"], feats, cfg)  # unsmoothed: converted at the fit's pixels only
    fit = S.fit_model(k_floor, fit_feats, frame["train"], cfg, strided=True)
    obs = S.fit_obstacles(k_obs, fit_feats, frame["obstacle"], cfg, strided=True)
    dist = S.floor_distance(feats, fit.gaussians, frame["roi"], cfg, obs, frame["train"]) * S.distance_scale(cfg.space)
    return {"dist": dist, "truth": frame["truth"], "known": frame["known"],
            "model_ok": fit.ok, "num_train": jnp.sum(frame["train"]).astype(jnp.float32)}


def _colour_evaluate(feats, cfg):
    from floorjax.core import metrics

    pred = feats["dist"] < cfg.threshold
    s = metrics.scores(pred, feats["truth"], feats["known"])
    return {"precision": s.precision, "recall": s.recall, "f": s.f, "iou": s.iou,
            "floor_fraction": jnp.mean(pred.astype(jnp.float32))}


def colour_stage(config=None) -> Stage:
    """Learned colour floor segmentation (paper 001) as a sweep stage.

    Args:
        config: base :class:`floorjax.colour.segment.SegmentConfig`. Grid keys: its fields, e.g. ``threshold`` (the
            Mahalanobis threshold ``th``), ``space`` (``rgb | hsv | lab``), ``k``, ``use_roi``.

    HSV distances are multiplied by :data:`~floorjax.colour.segment.HSV_DISTANCE_SCALE` before the comparison (the
    paper's convention: HSV thresholds 20..50, RGB and LAB 2..5; :func:`colour_grid` gives those grids). The stage
    is random (``keyed``): :func:`~floorjax.sweep.engine.run_sweep` needs ``key=``, and frame ``i`` fits its
    model (k-means++) from ``fold_in(key, i)``. Per frame the colour model is fitted and the distance image
    computed once per static group; each threshold is then one comparison. Sweeping a fitting knob (``reg``,
    ``min_points``, ...) refits per config. Metrics: ``precision``, ``recall``, ``f``, ``iou`` against the
    depth-labelled floor on pixels with depth (the paper's protocol), ``floor_fraction`` of labelled pixels.
    """
    from floorjax.colour import segment as S
    from floorjax.colour import spaces as colour

    cfg = S.SegmentConfig() if config is None else config

    def check(c, frame):
        S.validate(c)

    return Stage("colour", cfg, evaluate=_colour_evaluate, prepare=_colour_prepare,
                 prepare_uses=COLOUR_FIT_LEAVES, check=check, keyed=True,
                 choices={"space": colour.SPACES, "compare": ("mahalanobis", "likelihood")})


def colour_grid(spaces=None, *, thresholds=None, steps: int | None = None) -> list[dict]:
    """The colour sweep's explicit grid points ``[{"space": s, "threshold": t}, ...]``: every space with its
    threshold grid.

    Args:
        spaces: colour spaces (default all of :data:`floorjax.colour.spaces.SPACES`).
        thresholds: ``{space: (lo, hi, steps)}`` overriding :data:`floorjax.colour.segment.PAPER_THRESHOLDS`
            (the paper's grids: 2:5:10 for RGB and LAB, 20:50:10 for HSV, in x10 HSV units).
        steps: override the number of thresholds of every grid.
    """
    from floorjax.colour import segment as S
    from floorjax.colour import spaces as colour
    from floorjax.sweep.grid import linspace_values

    spaces = tuple(colour.SPACES if spaces is None else spaces)
    bad = [s for s in spaces if s not in colour.SPACES]
    if bad or not spaces:
        raise ValueError(f"spaces: expected names from {colour.SPACES}, got {spaces}")
    grids = {**S.PAPER_THRESHOLDS, **(thresholds or {})}
    out = []
    for sp in spaces:
        lo, hi, n = grids[sp]
        out += [{"space": sp, "threshold": t} for t in linspace_values(lo, hi, int(n if steps is None else steps))]
    return out


# --------------------------------------------------------------------------------------------------- localize

LOCALIZE_METRICS = ("position_error", "heading_error", "spread", "ess_fraction", "best_cost", "within_0_5m", "lost",
                    "false_confidence")
#: metres: an estimate within this distance of the truth counts in ``within_0_5m``
WITHIN_M = 0.5
#: metres: an estimate farther than this from the truth is ``lost``
LOST_M = 2.0
#: metres: the filter "claims" to be localized when its weighted RMS spread is below this (the particle filter
#: exposes no localized flag; this is :data:`floorjax.localize.carmen.CONVERGED_SPREAD_M`, issue 6's criterion)
CONFIDENT_SPREAD_M = 0.5


class LocalizeConfig(eqx.Module):
    """Sweep config of the particle filter (paper 002).

    Fields: ``field`` (the map's :class:`floorjax.localize.distance_field.DistanceField`, not meant to be swept), ``pf``
    (:class:`floorjax.localize.particle_filter.PFConfig`; grid keys ``pf.sigma``, ``pf.weight``, ``pf.predict_noise``
    (3 values), ...), ``num_particles`` (static), ``start`` ``(3,)`` and ``start_std`` ``(3,)`` of the Gaussian
    initial particles (metres, metres, radians), ``seed`` (static: step keys are ``fold_in(key(seed), step)``).
    """

    field: DistanceField
    pf: _pf.PFConfig = _pf.PFConfig()
    num_particles: int = eqx.field(static=True, default=500)
    start: jax.Array = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=(0.0, 0.0, 0.0))
    start_std: jax.Array = eqx.field(converter=lambda v: jnp.asarray(v, jnp.float32), default=(0.2, 0.2, 0.1))
    seed: int = eqx.field(static=True, default=0)


def localize_config(field, **kw) -> LocalizeConfig:
    """A :class:`LocalizeConfig` for the map's distance field (keyword arguments set its other fields)."""
    return LocalizeConfig(field=field, **kw)


def localize_frame(odom, xy, valid, truth=None) -> dict:
    """One step of a localization sweep: ``odom (3,)`` relative motion, ``xy (e, 2)`` / ``valid (e,)`` edge
    points in the robot frame (metres), ``truth (3,)`` the true pose (NaN metrics without it)."""
    xy = np.asarray(xy, np.float32)
    valid = np.asarray(valid, bool)
    if xy.ndim != 2 or xy.shape[1] != 2 or valid.shape != xy.shape[:1]:
        raise ValueError(f"xy/valid: expected (e, 2) and (e,), got {xy.shape} and {valid.shape}")
    t = np.full(3, np.nan, np.float32) if truth is None else np.asarray(truth, np.float32)
    return {"odom": np.asarray(odom, np.float32).reshape(3), "xy": np.where(valid[:, None], xy, 0.0),
            "valid": valid, "truth": t}


def _loc_init(cfg):
    from floorjax.localize import particle_filter as pf

    st = pf.init_gaussian(jax.random.key(cfg.seed), cfg.num_particles, cfg.start, cfg.start_std)
    return {"pf": st, "t": jnp.int32(0)}


def _loc_step(state, frame, cfg):
    from floorjax.core.pose import wrap_angle
    from floorjax.localize import particle_filter as pf
    from floorjax.localize.edges import EdgePoints

    key = jax.random.fold_in(jax.random.key(cfg.seed), state["t"])
    st, info = pf.step(key, state["pf"], frame["odom"], EdgePoints(frame["xy"], frame["valid"]), cfg.field, cfg.pf)
    err = info.estimate - frame["truth"]
    pos_err = jnp.sqrt(err[0] ** 2 + err[1] ** 2)
    within = pos_err < WITHIN_M
    known = jnp.all(jnp.isfinite(frame["truth"]))

    def rate(flag):  # 1.0 / 0.0 per step, NaN without truth
        return jnp.where(known, flag.astype(jnp.float32), jnp.nan)
    return {"pf": st, "t": state["t"] + 1}, {
        "position_error": pos_err,
        "heading_error": jnp.abs(wrap_angle(err[2])),
        "spread": info.spread,
        "ess_fraction": info.ess / cfg.num_particles,
        "best_cost": info.best_cost,
        "within_0_5m": rate(within),
        "lost": rate(pos_err > LOST_M),
        "false_confidence": rate((info.spread < CONFIDENT_SPREAD_M) & ~within),
    }


def localize_stage(config) -> Stage:
    """The particle filter (paper 002) as a sequential sweep stage: frames are the steps of one trajectory
    (:func:`localize_frame`), in order; ``config`` from :func:`localize_config`. Metrics per step:
    ``position_error`` (m) and ``heading_error`` (rad) of the weighted-mean estimate against the truth,
    ``spread`` (m), ``ess_fraction``, ``best_cost``, and (1.0 / 0.0 per step; their mean over frames is a rate)
    ``within_0_5m`` (position error < :data:`WITHIN_M`), ``lost`` (position error > :data:`LOST_M`),
    ``false_confidence`` (the filter looks localized, spread < :data:`CONFIDENT_SPREAD_M`, while the estimate
    is not within :data:`WITHIN_M`: the particle filter has no "localized" flag, so its spread stands in for
    one). Steps without truth (NaN) give NaN for all of these."""
    from floorjax.localize import particle_filter as pf

    def check(c, frame):
        pf.validate(c.pf)
        if c.num_particles < 1:
            raise ValueError(f"num_particles: expected >= 1, got {c.num_particles}")

    return Stage("localize", config, init=_loc_init, step=_loc_step, check=check,
                 choices={"pf.weight": pf.WEIGHTS})
