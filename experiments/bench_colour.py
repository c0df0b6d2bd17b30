"""Benchmark: colour floor labelling sweeps, floorjax batched vs a numpy/OpenCV/scikit-learn per-frame loop.

Workload (seed 001's experiment): 640x480 frames, k = 3 Gaussians per colour space, 3 spaces (RGB, HSV, LAB) x 10
thresholds, precision / recall / F against a reference floor on the pixels with depth.

* ``label``: the Gaussians given (fitted once, shared by both sides); per frame and space the colour conversion,
  the minimum Mahalanobis distance over the mixture and the 10 threshold comparisons with their counts.
  floorjax: one jitted, vmapped computation over the frame batch (distance computed once per (pixel, space), all
  thresholds compared at once). Peer: a per-frame loop with
  ``cv2.cvtColor`` (float32), a Cholesky factor and a triangular solve per Gaussian (numpy/scipy) and a loop
  over thresholds.
* ``fit+label``, two variants, both sides fitting on the same pixels:
  - ``sampled`` (floorjax's default, ``SegmentConfig.fit_samples = 4096``): k-means on 4,096 of the training
    pixels (every 2nd pixel of the floor mask), then every training pixel assigned to its nearest centre for the
    Gaussians. The peer runs scikit-learn's ``KMeans(n_clusters=3, n_init=1, max_iter=30)`` on *the same 4,096
    pixels* (drawn with floorjax's :func:`floorjax.colour.gaussians.sample_points` and the sweep's per-frame key,
    outside the timed loop), then the same assignment and Gaussians in numpy.
  - ``full`` (``fit_samples = 0``): k-means on every training pixel on both sides.
  floorjax: the sweep engine (:func:`floorjax.sweep.run_sweep` with :func:`floorjax.sweep.stages.colour_stage` over
  the paper's grids, k-means++ and Lloyd in JAX; timed warm, compiled chunks reused), configured as the paper's
  labelling (no obstacle model, ROI or connectivity: ``connected=False``, the work the peer does).
  Outputs compared per variant (on the real frames, each space, the middle threshold 3.5 Mahalanobis units): the
  fraction of pixels with depth where the two models' labels agree and both sides' mean F against the floor truth.
* the paper's whole experiment: 45 frames x 10 thresholds x 3 spaces with floorjax, time and peak memory.

Frames: the five real frames of ../shared/data/pcl (repeated to the batch size) with their floor truth as the
training mask and reference. ``python experiments/bench_colour.py [--frames 8] [--json] [--smoke]``.

``--smoke``: 2 frames, the sampled variant only, a 2-frame whole-experiment row (the sampled variant's shapes and
config, so the sweep engine reuses its compiled chunks), one timed call each; writes
``results/bench_colour_smoke.json``. Every run exits 1 when its own checks fail: floorjax's and the peer's F on the
same models differ by more than ``F_TOL``, :func:`floorjax.colour.segment.threshold_scores` differs from the
per-threshold comparison (:func:`floorjax.core.metrics.scores_by_threshold`), or the fitted models' labels agree on
less than ``AGREE_MIN`` of the pixels (LAB, RGB).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import cv2
import jax
import jax.numpy as jnp
from _bench import Row, parser, peak_rss_mb, report, start_row, timeit
from scipy.linalg import solve_triangular
from sklearn.cluster import KMeans

from floorjax import sweep
from floorjax.colour import gaussians as G
from floorjax.colour import segment as S
from floorjax.colour import spaces as colour
from floorjax.core import metrics
from floorjax.sweep import stages

SPACES = ("rgb", "hsv", "lab")
CV_CODES = {"hsv": cv2.COLOR_RGB2HSV, "lab": cv2.COLOR_RGB2Lab}
SCALE = {"rgb": np.array([255.0, 255, 255], np.float32), "hsv": np.array([0.5, 255, 255], np.float32),
         "lab": np.array([2.55, 1, 1], np.float32)}
OFFSET = {"rgb": np.zeros(3, np.float32), "hsv": np.zeros(3, np.float32), "lab": np.array([0, 128, 128], np.float32)}


F_TOL = 0.01  # |F_floorjax - F_peer| on the same models: OpenCV's float Lab/HSV tables differ from the formulas
AGREE_MIN = 0.98  # label agreement of the two fitted models (LAB, RGB; HSV's hue wrap makes k-means less stable)


def np_features(rgb_u8, space):
    x = rgb_u8.astype(np.float32) / 255.0
    if space != "rgb":
        x = cv2.cvtColor(x, CV_CODES[space])
    return x * SCALE[space] + OFFSET[space]


def np_min_mahalanobis(x, means, covs):
    flat = x.reshape(-1, 3).astype(np.float64)
    best = np.full(len(flat), np.inf)
    for mu, cov in zip(means, covs):
        L = np.linalg.cholesky(cov)
        y = solve_triangular(L, (flat - mu).T, lower=True)
        best = np.minimum(best, np.einsum("ij,ij->j", y, y))
    return np.sqrt(best).reshape(x.shape[:2])


def np_scores(dist, thresholds, truth, known):
    out = []
    for th in thresholds:
        pred = dist < th
        tp = np.sum(pred & truth & known)
        fp = np.sum(pred & ~truth & known)
        fn = np.sum(~pred & truth & known)
        p = tp / max(tp + fp, 1)
        r = tp / max(tp + fn, 1)
        out.append((p, r, 2 * tp / max(2 * tp + fp + fn, 1)))
    return out


def np_gaussians(pts, labels, k=3, reg=1.0):
    means, covs = [], []
    for i in range(k):
        p = pts[labels == i]
        means.append(p.mean(0))
        covs.append(np.cov(p.T, bias=True) + reg * np.eye(3))
    return means, covs


def np_fit(feats, train, seed, sample=None):
    """scikit-learn k-means on the training pixels (every 2nd pixel; ``sample``: indices into the stride-2 grid,
    k-means on those only), every training pixel to its nearest centre -> Gaussians."""
    flat = feats[::2, ::2].reshape(-1, 3).astype(np.float64)
    pts = flat[train[::2, ::2].reshape(-1)]
    km = KMeans(3, n_init=1, max_iter=30, tol=1e-4, random_state=seed).fit(pts if sample is None else flat[sample])
    return np_gaussians(pts, km.labels_ if sample is None else km.predict(pts))


def peer_label(frames, models, thresholds):
    res = []
    for (rgb, train, truth, known), mdl in zip(frames, models):
        for i, sp in enumerate(SPACES):
            d = np_min_mahalanobis(np_features(rgb, sp), *mdl[sp])
            res.append(np_scores(d, thresholds[i], truth, known))
    return res


def peer_fit_label(frames, thresholds, samples=None):
    res = []
    for j, (rgb, train, truth, known) in enumerate(frames):
        for i, sp in enumerate(SPACES):
            f = np_features(rgb, sp)
            means, covs = np_fit(f, train, j, None if samples is None else samples[j])
            res.append(np_scores(np_min_mahalanobis(f, means, covs), thresholds[i], truth, known))
    return res


def floorjax_samples(key, trains, m=4096):
    """The stride-2 pixel indices floorjax's sweep fits k-means on for frame ``i`` (key ``fold_in(key, i)`` ->
    ``split`` -> floor key -> ``split`` -> sample key, as in ``colour_stage`` / ``fit_sampled``)."""
    out = []
    for i, train in enumerate(trains):
        k_floor = jax.random.split(jax.random.fold_in(key, i))[0]
        k_sample = jax.random.split(k_floor)[0]
        w = jnp.asarray(train[::2, ::2].reshape(-1), jnp.float32)
        idx, ok = G.sample_points(k_sample, w, m)
        out.append(np.asarray(idx)[np.asarray(ok)])
    return out


def compare_models(real, key, cfg, fit, samples, th=3.5):
    """floorjax's and the peer's fitted models on the same pixels: label agreement (pixels with depth) and mean F
    of each against the truth, per space, at threshold ``th`` (Mahalanobis units, the middle of the paper's grids)."""
    out = {}
    for i, sp in enumerate(SPACES):
        agree, f_fj, f_np = [], [], []
        c = dataclasses_replace(cfg, sp)
        for j, (rgb, train, truth, known) in enumerate(real):
            feats = np_features(rgb, sp)
            k_floor = jax.random.split(jax.random.fold_in(key, j))[0]
            g = fit(k_floor, colour.features(jnp.asarray(rgb), sp), jnp.asarray(train), c).gaussians
            ok = np.asarray(g.valid)
            d_fj = np_min_mahalanobis(feats, np.asarray(g.mean, np.float64)[ok], np.asarray(g.cov, np.float64)[ok])
            d_np = np_min_mahalanobis(feats, *np_fit(feats, train, j, None if samples is None else samples[j]))
            t = th
            a, b = d_fj < t, d_np < t
            agree.append(float(np.mean(a[known] == b[known])))
            f_fj.append(np_scores(d_fj, [t], truth, known)[0][2])
            f_np.append(np_scores(d_np, [t], truth, known)[0][2])
        out[sp] = {"label_agreement": round(float(np.mean(agree)), 4), "f_floorjax": round(float(np.mean(f_fj)), 4),
                   "f_peer": round(float(np.mean(f_np)), 4)}
    return out


def fj_label(rgb, models: G.Gaussians, thresholds, truth, known):
    """Batched labelling sweep: rgb (b, h, w, 3); models per (b, s) Gaussians; thresholds (s, t). Per space the
    features (planar channels, multiply-only sRGB curve and cube root, unrolled 3x3 product), the minimum
    Mahalanobis distance (whitening maps precomputed per mixture) and every threshold's counts
    (:func:`floorjax.colour.segment.threshold_scores`: one variadic reduction) in one fused pass per space."""

    def one(img, mdl, t, k):
        out = []
        for i, sp in enumerate(SPACES):
            g = jax.tree_util.tree_map(lambda a, i=i: a[i], mdl)
            d = G.min_mahalanobis(colour.features(img, sp), g).distance
            out.append(S.threshold_scores(d, thresholds[i], t, k))
        return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *out)

    return jax.vmap(one)(rgb, models, truth, known)


def main(argv=None) -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8, help="frames in the timed batch (default 8)")
    p.add_argument("--paper-frames", type=int, default=45, help="frames of the whole-experiment run (default 45)")
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    p.add_argument("--smoke", action="store_true", help="smallest setting, same code path (a few seconds of work)")
    args = p.parse_args(argv)
    if args.smoke:
        args.frames, args.paper_frames = 2, 2  # the paper row at the timed batch's shape: no further compiles
    repeat = 1 if args.smoke else 3
    from _floor_truth import PCL_DATASETS, floor_truth, real_frames

    real = []
    for _, name, rgb, depth, intr in real_frames(args.data, PCL_DATASETS):
        _, mask = floor_truth(name, rgb, depth, intr)
        real.append((rgb, mask, mask, np.isfinite(depth)))
        if args.smoke and len(real) == 2:
            break
    frames = [real[i % len(real)] for i in range(args.frames)]
    # the paper's grids in Mahalanobis units (HSV's 20..50 / 10): 2..5 in every space
    thresholds = np.stack([np.linspace(*S.PAPER_THRESHOLDS[sp][:2], S.PAPER_THRESHOLDS[sp][2]) / S.distance_scale(sp)
                           for sp in SPACES]).astype(np.float32)
    # the paper's labelling, the work the peer does: no obstacle model, no ROI, no connectivity (floorjax's region
    # growing, ``connected=True`` by default, is extra work the peer does not do)
    cfg = S.SegmentConfig(obstacle_k=0, min_mass_fraction=0.0, erode=0, use_roi=False, compare="mahalanobis",
                          connected=False, smooth=0, row_bands=0)
    failures = []

    # shared models for the labelling benchmark (fitted by floorjax once)
    fit = jax.jit(S.fit_model)
    models, np_models = [], []
    for j, (rgb, train, _, _) in enumerate(frames):
        per, per_np = [], {}
        for sp in SPACES:
            g = fit(jax.random.key(j), colour.features(jnp.asarray(rgb), sp), jnp.asarray(train),
                    dataclasses_replace(cfg, sp)).gaussians
            per.append(g)
            per_np[sp] = ([np.asarray(g.mean[i], np.float64) for i in range(3)],
                          [np.asarray(g.cov[i], np.float64) for i in range(3)])
        models.append(jax.tree_util.tree_map(lambda *a: jnp.stack(a), *per))
        np_models.append(per_np)
    mdl = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *models)
    rgb_b = jnp.asarray(np.stack([f[0] for f in frames]))
    truth_b = jnp.asarray(np.stack([f[2] for f in frames]))
    known_b = jnp.asarray(np.stack([f[3] for f in frames]))
    th = jnp.asarray(thresholds)
    label_fn = jax.jit(fj_label)

    # agreement checks: floorjax and the peer give the same F (same models); the histogram counts are the
    # per-threshold comparison's
    fj = label_fn(rgb_b, mdl, th, truth_b, known_b)
    n_cmp = min(2, len(frames))
    pr = peer_label(frames[:n_cmp], np_models[:n_cmp], thresholds)
    agree = max(abs(float(fj.f[b, i, j]) - pr[b * 3 + i][j][2]) for b in range(n_cmp) for i in range(3)
                for j in range(10))
    if not agree <= F_TOL:
        failures.append(f"label: max |F_floorjax - F_peer| = {agree:.4g} > {F_TOL}")
    d0 = G.min_mahalanobis(colour.features(rgb_b[0], "lab"), jax.tree_util.tree_map(lambda a: a[0, 2], mdl)).distance
    ref = metrics.scores_by_threshold(d0, th[2], truth_b[0], known_b[0])
    hist = S.threshold_scores(d0, th[2], truth_b[0], known_b[0])
    if not (np.array_equal(np.asarray(ref.tp), np.asarray(hist.tp)) and np.array_equal(np.asarray(ref.fp),
                                                                                         np.asarray(hist.fp))):
        failures.append("label: threshold_scores counts differ from metrics.scores_by_threshold")

    start_row()
    t_fj = timeit(label_fn, rgb_b, mdl, th, truth_b, known_b, repeat=max(repeat, 5))
    fj_rss = peak_rss_mb()
    start_row()
    t_np = timeit(lambda: peer_label(frames, np_models, thresholds), repeat=repeat, warmup=0)
    rows = [Row(f"label {args.frames}x640x480, 3 spaces x 10 th", t_fj, "numpy/cv2 loop", t_np,
                {"max |F_floorjax - F_peer|": round(agree, 6), "floorjax_peak_rss_mb": round(fj_rss),
                 "peer_peak_rss_mb": round(peak_rss_mb())})]

    # fit + label: the whole sweep, through the sweep engine (tidy table in memory), both sides on the same pixels
    grid = stages.colour_grid(SPACES)

    def frames_of(rgb, train, truth, known):
        n, h, w = truth.shape
        return {"rgb": np.asarray(rgb), "train": np.asarray(train), "roi": np.ones((n, h, w), bool),
                "truth": np.asarray(truth), "known": np.asarray(known), "obstacle": np.zeros((n, h, w), bool)}

    batch = frames_of(rgb_b, truth_b, truth_b, known_b)
    key = jax.random.key(0)
    trains = [f[1] for f in frames]
    fit_variants = (("sampled 4096 px", 4096),) if args.smoke else (("sampled 4096 px", 4096), ("full", 0))
    for variant, fit_samples in fit_variants:
        vcfg = dataclasses.replace(cfg, fit_samples=fit_samples)
        stage = stages.colour_stage(vcfg)

        def engine_sweep(batch, key, stage=stage):
            ds = sweep.Dataset.from_arrays(batch)
            return sweep.run_sweep(stage, ds, grid, progress=False, key=key).stats["items_computed"]

        samples = floorjax_samples(key, trains, fit_samples) if fit_samples else None
        start_row()
        t_fj2 = timeit(engine_sweep, batch, key, repeat=repeat)
        t_np2 = timeit(lambda s_=samples: peer_fit_label(frames, thresholds, s_), repeat=1, warmup=0)
        kmeans_px = [len(s_) for s_ in samples] if samples else [int(t[::2, ::2].sum()) for t in trains]
        cmp = compare_models(real, key, vcfg, fit, None if samples is None else floorjax_samples(
            key, [r[1] for r in real], fit_samples))
        for sp in ("rgb", "lab"):
            if not cmp[sp]["label_agreement"] >= AGREE_MIN:
                failures.append(f"fit {variant} {sp}: label agreement {cmp[sp]['label_agreement']} < {AGREE_MIN}")
        rows.append(Row(f"fit+label {args.frames}x640x480, 3 spaces x 10 th, k-means {variant}", t_fj2,
                        "sklearn KMeans (same pixels) + numpy loop", t_np2,
                        {"kmeans_pixels_per_frame": int(np.median(kmeans_px)),
                         "outputs_at_3.5 (real frames)": cmp}))
        if fit_samples:
            t_fit_label = t_fj2

    # the paper's whole experiment size with floorjax (time and peak memory of this process)
    n = args.paper_frames
    big = [real[i % len(real)] for i in range(n)]
    batch_b = frames_of(np.stack([f[0] for f in big]), np.stack([f[1] for f in big]), np.stack([f[2] for f in big]),
                        np.stack([f[3] for f in big]))
    start_row()
    rss0 = peak_rss_mb()
    stage = stages.colour_stage(cfg)

    def engine_sweep(batch, key):
        ds = sweep.Dataset.from_arrays(batch)
        return sweep.run_sweep(stage, ds, grid, progress=False, key=key).stats["items_computed"]

    t_paper = timeit(engine_sweep, batch_b, jax.random.key(1), repeat=1)
    rows.append(Row(f"paper experiment {n} frames x 10 th x 3 spaces (fit+label)", t_paper, "-", None,
                    {"peak_rss_mb_before": round(rss0), "peak_rss_mb_after": round(peak_rss_mb())}))
    report(rows, as_json=args.json, extra={"frames_per_second_fit_label": round(args.frames / t_fit_label, 2),
                                           "smoke": args.smoke, "checks_failed": failures},
           name="bench_colour_smoke" if args.smoke else None)
    for f in failures:
        print(f"CHECK FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


def dataclasses_replace(cfg, space):
    return dataclasses.replace(cfg, space=space)


if __name__ == "__main__":
    sys.exit(main())
