"""Colour floor segmentation across datasets (seed 001; issue 13): leave-one-dataset-out defaults, frozen truth.

Protocol:

* Frames: every real frame of ``pcl_seq``, ``five_people``, ``office1``, ``home``, ``tum_fr2_desk``,
  ``nyu_basement`` (``experiments/_floor_truth.py`` :func:`real_frames`), the synthetic corridors apart.
* The method sees only the RGB-D frame: floorjax's own planes (:func:`floorjax.depth.planes.detect_planes`), its
  training pixels, ROI and colour model (:func:`floorjax.colour.segment.segment_frame`; the distance map is compared
  with every threshold of the grid, so one segmentation per frame and space).
* Truth: the frozen files ``tests/data/truth/<dataset>/<frame>.png`` (made once from depth by
  ``experiments/make_floor_truth.py`` with rules floorjax does not use, overlays looked at and corrected); scored
  on the pixels the truth knows (floor or not floor, never unknown), **all** of them (``f_all``), those **not
  used to train** the floor colour model (``f_untrained``: the floor the paper wants colour to add) and those
  used to teach neither the floor nor the obstacle colour model (``f_unseen``: the obstacle model is taught by
  the depth pixels standing 5 cm off the floor, which the truth calls not floor, so on those pixels a stronger
  obstacle model scores partly by depth's word; ``f_unseen`` is the figure that cannot).
* Defaults by leave-one-dataset-out (LODO): for each held-out dataset the threshold (per space, and jointly the
  space and threshold) is the one with the best mean F over the *other* datasets (a dataset's F = the mean over its
  frames, so the three PCL sequence frames weigh as one dataset); the held-out dataset is scored at it. The
  headline is the mean over datasets of those held-out F; the in-sample figure (threshold chosen on all six) is
  shown beside it, labelled as such.
* Variants: the configurations of the fixes, each scored with the same protocol (before/after table).
* Knob families (:data:`FAMILIES`, LAB): the new knobs are chosen leave-one-dataset-out *jointly with the
  threshold* (for each held-out dataset the best (setting, threshold) on the other five): ``selection.no_veto``
  (``luminance_scale`` x ``smooth`` x ``row_bands`` x ``ratio_smooth``: 24 settings, 12 before this session's
  ``ratio_smooth``; ``bridge_radius`` 2: colour's own figure, the headline) and
  ``selection.veto`` (a depth veto ``veto_height`` >= 10 cm on top of the shipped colour model: the pixel's own
  depth then vetoes floor labels, which depth-made truth rewards by construction, so it is reported apart and
  never as colour's figure); ``selection.texture`` (issue 13: a texture feature, the local std of L, as a fourth
  dimension of both Gaussian models, :func:`floorjax.colour.segment.texture_feature`: ``texture`` none / std /
  logstd x ``texture_radius`` 2 / 3 x ``texture_scale`` 1 / 4, 9 settings, the other knobs at the shipped config;
  tried and not shipped). The
  shipped defaults are the in-sample choice of ``selection.no_veto`` (veto off; one exception, a tie: with
  ``ratio_smooth`` in the grid the in-sample best has ``smooth`` 0, F 0.92889 against 0.92879 for the shipped
  ``smooth`` 1, which is kept); its held-out mean is the figure.

Writes ``results/colour_spaces.json`` (:func:`_results.write`) and overlays ``<--out>/overlays/`` (default
``results/colour_spaces/overlays/``). Usage: ``python experiments/colour_spaces.py [--data DIR] [--variants a,b]
[--spaces a,b] [--families a,b] [--synth] [--overlays] [--out DIR] [--smoke]``. ``--smoke`` (two datasets, LAB,
the shipped variant, :data:`SMOKE_FAMILIES`, one synthetic corridor; a segmentation its grids repeat is computed
once, :func:`_memo_seg`) writes ``results/colour_spaces_smoke.json``.
Every run exits 1 when its own checks fail (:func:`check_results`, :func:`check_f_table`, :func:`check_family`, the
synthetic corridors' F >= ``SYNTH_F_MIN``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import jax
import jax.numpy as jnp

from floorjax.colour import segment as S
from floorjax.colour.floormap import FloorMapConfig
from floorjax.core.camera import RGBDFrame
from floorjax.depth import planes as P

OUT = ROOT / "results" / "colour_spaces"
SPACES = ("rgb", "hsv", "lab")
DATASETS = ("pcl_seq", "five_people", "office1", "home", "tum_fr2_desk", "nyu_basement")
#: thresholds in Mahalanobis units (HSV reported x10, the paper's units: :func:`segment.distance_scale`)
THRESHOLDS = np.round(np.arange(1.5, 12.01, 0.25), 3)
SMALL_MAP = FloorMapConfig(rows=8, cols=8, resolution=0.5)  # the map is not scored here


def _base() -> S.SegmentConfig:
    return dataclasses.replace(S.SegmentConfig(), map=SMALL_MAP)


def variants() -> dict:
    """Named configurations: ``shipped`` is :class:`SegmentConfig` as shipped; each other variant undoes (or adds)
    one fix, so the table shows what each fix helped and hurt."""
    base = _base()
    r = dataclasses.replace
    return {
        "shipped": base,
        # the shipped config of the last session: plain Gaussians (no luminance tolerance), plain connectivity
        "previous_shipped": r(base, luminance_scale=1.0, bridge_radius=0, smooth=0, row_bands=0),
        # the shipped config of the last session (SegmentConfig.unsmoothed): raw features, unbalanced training pixels
        "unsmoothed": r(base, smooth=0, row_bands=0, luminance_scale=3.0),
        "no_smoothing": r(base, smooth=0),
        "no_row_balance": r(base, row_bands=0),
        # the trainer's rule of the last session, next to the frozen truth's (1.5 cm + 3 sigma): its untrained pixels
        # are a different (smaller) set, so compare its F-untrained with care
        "train_1.5cm_3sigma": r(base, floor_tolerance=0.015, noise_sigmas=3.0),
        "train_1cm_1sigma": r(base, floor_tolerance=0.010, noise_sigmas=1.0),
        "train_1.5cm": r(base, floor_tolerance=0.015, noise_sigmas=0.0),
        # obstacle teachers only clearly above the plane (5 cm + 3 sigma, nothing under it)
        "obstacles_clear": r(base, obstacle_sigmas=3.0, obstacle_below=False),
        "before_fixes": r(base, connected=False, obstacle_erode=0),
        "no_connectivity": r(base, connected=False),
        "no_obstacle_erode": r(base, obstacle_erode=0),
        "no_obstacle_model": r(base, obstacle_k=0),
        # the shipped config of the last session: the floor/obstacle decision per pixel, not over a 5x5 window
        "no_ratio_smooth": r(base, ratio_smooth=0),
        # tried this session, not shipped: no connectivity path through colour edges > 8 LAB units per pixel
        "edge_barrier_8": r(base, edge_barrier=8.0),
        # tried this session, not shipped: whole-mixture likelihoods (Gaussians weighted by mass) in the comparison
        "mixture_compare": r(base, compare="mixture"),
        # issue 13, tried and not shipped: the local std of L (7x7, log-compressed, variance weight 4) as a fourth
        # dimension of both models (the family selection.texture chooses these knobs held out)
        "texture_logstd": r(base, texture="logstd", texture_radius=3, texture_scale=4.0),
        # the same feature in the floor/obstacle comparison only (the threshold sees the colour marginal's distance)
        "texture_ratio_only": r(base, texture="logstd", texture_radius=3, texture_scale=4.0, texture_distance=False),
        # fine-grain share of the window's contrast (segment.GRAIN_UNITS) instead of its std
        "texture_grain": r(base, texture="grain", texture_radius=3, texture_scale=4.0),
    }


#: knobs chosen leave-one-dataset-out jointly with the threshold (LAB): family -> {field: values} (their product
#: is the grid; the other fields at the shipped config). ``no_veto`` is colour's own figure (the pixel's depth never
#: labels it); ``veto`` lets depth veto a label where the pixel's point stands more than ``veto_height`` above the
#: plane (values >= 10 cm, far from the truth's 1.5 cm + 3 sigma rule): depth-made truth rewards it by construction,
#: so it is reported apart, never as colour's figure.
FAMILIES = {
    "no_veto": {"luminance_scale": (2.0, 3.0, 4.0), "smooth": (0, 1), "row_bands": (0, 8), "ratio_smooth": (0, 2)},
    "veto": {"veto_height": (0.10, 0.15, 0.20, 0.30)},
    # issue 13: a texture feature as a fourth dimension of both Gaussian models (segment.texture_feature), its
    # window and variance weight; the other knobs at the shipped config; "none" (the other two unused) once
    "texture": {"texture": ("none", "std", "logstd"), "texture_radius": (2, 3), "texture_scale": (1.0, 4.0)},
}
SMOKE_FAMILIES = {"no_veto": {"ratio_smooth": (0, 2)}, "veto": {"veto_height": (0.10,)},
                  "texture": {"texture": ("none", "logstd")}}


def family_grid(fields: dict) -> list[dict]:
    """The product of a family's field values as override dicts, in a fixed order; settings that differ only in
    knobs their other fields switch off (``texture_radius``, ``texture_scale`` with ``texture`` ``"none"``) appear
    once (at the first value of each)."""
    import itertools

    names = list(fields)
    out = []
    for vals in itertools.product(*(fields[n] for n in names)):
        o = dict(zip(names, vals))
        if o.get("texture") == "none" and any(o[k] != fields[k][0] for k in ("texture_radius", "texture_scale")
                                              if k in o):
            continue
        out.append(o)
    return out


def lodo_family(res_by_setting: list, spaces=("lab",)) -> dict:
    """Leave-one-dataset-out over a family's settings and the threshold jointly: for each held-out dataset the
    (setting, threshold) with the best mean F (all truth pixels) over the other datasets, the held-out dataset
    scored there. ``res_by_setting``: [(override dict, :func:`score_variant` result)]. Also the in-sample choice
    (on all datasets), labelled as such."""
    sp = spaces[0]
    per = [per_dataset(r, sp) for _, r in res_by_setting]
    dss = [d for d in DATASETS if d in per[0]]
    grid = [(i, j) for i in range(len(per)) for j in range(len(THRESHOLDS))]

    def setting(i):
        return {k: (v if isinstance(v, str) else float(v)) for k, v in res_by_setting[i][0].items()}

    rows = {}
    for d in dss:
        i, j = max(grid, key=lambda p: np.mean([per[p[0]][o][0, p[1]] for o in dss if o != d]))
        rows[d] = {"setting": setting(i), "threshold": float(THRESHOLDS[j]), "f_all": float(per[i][d][0, j]),
                   "f_untrained": float(per[i][d][1, j]), "f_unseen": float(per[i][d][2, j])}
    i, j = max(grid, key=lambda p: np.mean([per[p[0]][o][0, p[1]] for o in dss]))
    return {"lodo": rows, "lodo_mean_f_all": float(np.mean([r["f_all"] for r in rows.values()])),
            "lodo_mean_f_untrained": float(np.mean([r["f_untrained"] for r in rows.values()])),
            "lodo_mean_f_unseen": float(np.mean([r["f_unseen"] for r in rows.values()])),
            "in_sample_setting": setting(i), "in_sample_threshold": float(THRESHOLDS[j]),
            "in_sample": {d: {"f_all": float(per[i][d][0, j]), "f_untrained": float(per[i][d][1, j]),
                              "f_unseen": float(per[i][d][2, j])} for d in dss},
            "in_sample_mean_f_all": float(np.mean([per[i][d][0, j] for d in dss])),
            "in_sample_mean_f_untrained": float(np.mean([per[i][d][1, j] for d in dss])),
            "in_sample_mean_f_unseen": float(np.mean([per[i][d][2, j] for d in dss])),
            "per_setting_in_sample_best": [
                {"setting": setting(k), "mean_f_all": float(np.max(np.mean([per[k][d][0] for d in dss], 0)))}
                for k in range(len(per))]}


SEG = jax.jit(S.segment_frame)
OBSTACLES = jax.jit(S.obstacle_pixels)
DETECT = jax.jit(P.detect_planes)


def f_table(dist, truth_floor, known, train, taught=None):
    """``(3, T)`` F at every threshold of THRESHOLDS on (0) all known truth pixels, (1) the known pixels not used to
    train the floor model (``untrained``), (2) those also not used to teach the obstacle model (``taught``, the
    depth obstacle pixels, :func:`floorjax.colour.segment.obstacle_pixels`; None: row 2 = row 1) -- the pixels
    neither colour model saw, so depth's obstacle teachers cannot score there; plus ``(3, T, 2)`` (precision,
    recall)."""
    d = np.asarray(dist)[known]
    t = truth_floor[known]
    unt = ~np.asarray(train)[known]
    uns = unt if taught is None else unt & ~np.asarray(taught)[known]
    out, pr = np.zeros((3, len(THRESHOLDS))), np.zeros((3, len(THRESHOLDS), 2))
    for j, m in enumerate((np.ones_like(t), unt, uns)):
        dd, tt = d[m], t[m]
        for i, th in enumerate(THRESHOLDS):
            lab = dd < th
            tp = np.sum(lab & tt)
            p = tp / max(np.sum(lab), 1)
            r = tp / max(np.sum(tt), 1)
            out[j, i] = 0.0 if tp == 0 else 2 * p * r / (p + r)
            pr[j, i] = p, r
    return out, pr


def load(data_dir, datasets=DATASETS):
    from _floor_truth import load_truth, real_frames

    frames = []
    for i, rf in enumerate(real_frames(data_dir, datasets)):
        tr = load_truth(rf.dataset, rf.name)
        fr = RGBDFrame(jnp.asarray(rf.rgb), jnp.asarray(rf.depth), rf.intr)
        fp = DETECT(jax.random.fold_in(jax.random.key(0), i), fr)
        frames.append((rf.dataset, rf.name, fr, fp, tr.floor, tr.known))
    return frames


def score_variant(frames, cfg, key, overlays_dir=None, spaces=SPACES):
    """Per frame and space: F tables (2, T) and the training pixel count."""
    res = {}
    for i, (ds, name, fr, fp, floor, known) in enumerate(frames):
        for sp in spaces:
            c = dataclasses.replace(cfg, space=sp)
            seg = SEG(jax.random.fold_in(key, i), fr, fp.floor, fp.walls, c, floor_ok=fp.floor_ok)
            taught = OBSTACLES(fr.depth, fr.intrinsics, fp.floor, seg.roi.mask, c) if c.obstacle_k > 0 else None
            f, pr = f_table(seg.distance, floor, known, seg.train, taught)
            res[(ds, name, sp)] = {"f": f, "pr": pr, "train": int(seg.num_train), "status": int(seg.status),
                                   "train_in_truth_floor": float(np.mean(floor[np.asarray(seg.train) & known]))
                                   if np.any(np.asarray(seg.train) & known) else float("nan")}
            if overlays_dir is not None and sp == "lab":
                _overlay(overlays_dir / f"{ds}_{name}.png", fr, seg, floor, known, c.threshold)
    return res


def _overlay(path, fr, seg, floor, known, th):
    import cv2

    rgb = np.asarray(fr.rgb)
    o = (rgb // 2).astype(np.uint8)
    lab = np.asarray(seg.distance) < th
    o[lab & floor & known] = [0, 200, 0]
    o[lab & ~floor & known] = [255, 0, 0]
    o[~lab & floor & known] = [0, 0, 255]
    o[np.asarray(seg.train)] = o[np.asarray(seg.train)] // 2 + [0, 100, 100]
    r = np.asarray(seg.roi.mask)
    o[~r] = o[~r] // 2
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate([rgb, o], 1)[..., ::-1])


def per_dataset(res, sp, what="f"):
    """``{dataset: (2, T)}`` mean F (``what="pr"``: (2, T, 2) precision, recall) over the dataset's frames."""
    out = {}
    for ds in DATASETS:
        fs = [v[what] for (d, _, s), v in res.items() if d == ds and s == sp]
        if fs:
            out[ds] = np.mean(fs, axis=0)
    return out


def lodo(res, spaces=SPACES):
    """Leave-one-dataset-out: per space and joint (space, threshold). Returns a JSON-ready dict."""
    per = {sp: per_dataset(res, sp) for sp in spaces}
    prs = {sp: per_dataset(res, sp, "pr") for sp in spaces}
    dss = [d for d in DATASETS if d in per[spaces[0]]]
    out = {"per_space": {}, "joint": {}}
    for sp in spaces:
        rows = {}
        for d in dss:
            others = np.mean([per[sp][o][0] for o in dss if o != d], axis=0)
            j = int(np.argmax(others))
            rows[d] = {"threshold": float(THRESHOLDS[j]), "f_all": float(per[sp][d][0, j]),
                       "f_untrained": float(per[sp][d][1, j]), "f_unseen": float(per[sp][d][2, j]),
                       "precision_recall_all": np.round(prs[sp][d][0, j], 4).tolist(),
                       "precision_recall_untrained": np.round(prs[sp][d][1, j], 4).tolist()}
        ins = int(np.argmax(np.mean([per[sp][d][0] for d in dss], axis=0)))
        out["per_space"][sp] = {
            "lodo": rows,
            "lodo_mean_f_all": float(np.mean([r["f_all"] for r in rows.values()])),
            "lodo_mean_f_untrained": float(np.mean([r["f_untrained"] for r in rows.values()])),
            "lodo_mean_f_unseen": float(np.mean([r["f_unseen"] for r in rows.values()])),
            "in_sample_threshold": float(THRESHOLDS[ins]),
            "in_sample": {d: {"f_all": float(per[sp][d][0, ins]), "f_untrained": float(per[sp][d][1, ins])}
                          for d in dss},
            "in_sample_mean_f_all": float(np.mean([per[sp][d][0, ins] for d in dss])),
            "in_sample_mean_f_untrained": float(np.mean([per[sp][d][1, ins] for d in dss])),
        }
    rows = {}
    for d in dss:
        best = max(((sp, j) for sp in spaces for j in range(len(THRESHOLDS))),
                   key=lambda p: np.mean([per[p[0]][o][0, p[1]] for o in dss if o != d]))
        rows[d] = {"space": best[0], "threshold": float(THRESHOLDS[best[1]]),
                   "f_all": float(per[best[0]][d][0, best[1]]), "f_untrained": float(per[best[0]][d][1, best[1]]),
                   "f_unseen": float(per[best[0]][d][2, best[1]])}
    out["joint"] = {"lodo": rows, "lodo_mean_f_all": float(np.mean([r["f_all"] for r in rows.values()])),
                    "lodo_mean_f_untrained": float(np.mean([r["f_untrained"] for r in rows.values()])),
                    "lodo_mean_f_unseen": float(np.mean([r["f_unseen"] for r in rows.values()]))}
    return out


def _print(name, summ):
    print(f"== {name}")
    for sp, v in summ["per_space"].items():
        cells = " ".join(f"{d[:8]}={r['f_all']:.3f}/{r['f_untrained']:.3f}@{r['threshold']:g}"
                         for d, r in v["lodo"].items())
        print(f"  {sp}: LODO mean F {v['lodo_mean_f_all']:.3f} (untrained {v['lodo_mean_f_untrained']:.3f}, unseen {v['lodo_mean_f_unseen']:.3f}); "
              f"in-sample {v['in_sample_mean_f_all']:.3f}@{v['in_sample_threshold']:g} | {cells}")
    j = summ["joint"]
    cells = " ".join(f"{d[:8]}={r['f_all']:.3f}/{r['f_untrained']:.3f}@{r['space']}{r['threshold']:g}"
                     for d, r in j["lodo"].items())
    print(f"  joint: LODO mean F {j['lodo_mean_f_all']:.3f} (untrained {j['lodo_mean_f_untrained']:.3f}, unseen "
          f"{j['lodo_mean_f_unseen']:.3f}) | {cells}")


def synth_corridors(cfg, key, seeds=(0, 1, 2)):
    """Synthetic corridors (reported apart; exact truth from the renderer, on every pixel with depth)."""
    from floorjax import synth

    intr = synth.kinect_intrinsics(320, 240)
    out = {}
    for seed in seeds:
        scene = synth.make_scene("corridor", seed)
        seq = synth.make_sequence(jax.random.key(seed), scene, 1, intrinsics=intr, step_m=0.5)
        f = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)[0]), seq.frames)
        fr = RGBDFrame(f.rgb, f.depth, intr)
        fp = DETECT(jax.random.fold_in(key, 1000 + seed), fr)
        truth = np.asarray(f.floor_mask)
        known = np.isfinite(np.asarray(fr.depth))
        seg = SEG(jax.random.fold_in(key, 2000 + seed), fr, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok)
        f_, _ = f_table(seg.distance, truth, known, seg.train)
        j = int(np.argmin(np.abs(THRESHOLDS - float(cfg.threshold))))
        out[f"corridor{seed}"] = {"f_all": float(f_[0, j]), "f_untrained": float(f_[1, j])}
    return out


#: the experiment's own checks (a failure exits 1): the trainer's pixels are floor by the frozen truth, every F is
#: a number in [0, 1], the numpy F table equals the library's histogram scores, the synthetic corridors are found
TRAIN_PRECISION_MIN = 0.98
SYNTH_F_MIN = 0.90


def check_f_table(frames, cfg, key) -> list[str]:
    """The numpy :func:`f_table` against :func:`floorjax.colour.segment.threshold_scores` (an independent
    implementation: one histogram in JAX) on the first frame, every threshold."""
    ds, name, fr, fp, floor, known = frames[0]
    seg = SEG(jax.random.fold_in(key, 0), fr, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok)
    f, _ = f_table(seg.distance, floor, known, seg.train)
    got = np.asarray(S.threshold_scores(seg.distance, jnp.asarray(THRESHOLDS, jnp.float32), jnp.asarray(floor),
                                        jnp.asarray(known)).f)
    err = float(np.max(np.abs(got - f[0])))
    return [] if err <= 1e-6 else [f"f_table differs from segment.threshold_scores on {ds}/{name} by {err:.3g}"]


def check_results(summ, res) -> list[str]:
    bad = []
    for (d, n, sp), v in res.items():
        if not (np.all(np.isfinite(v["f"])) and np.all((v["f"] >= 0) & (v["f"] <= 1))):
            bad.append(f"{d}/{n}/{sp}: F outside [0, 1] or not finite")
        if sp == "lab" and not v["train_in_truth_floor"] >= TRAIN_PRECISION_MIN:
            bad.append(f"{d}/{n}: training pixels on the truth floor {v['train_in_truth_floor']:.3f} < "
                       f"{TRAIN_PRECISION_MIN}")
    for sp, v in summ["per_space"].items():
        for k in ("lodo_mean_f_all", "lodo_mean_f_untrained"):
            if not 0.0 <= v[k] <= 1.0:
                bad.append(f"{sp} {k} = {v[k]}")
    return bad


def check_family(summ) -> list[str]:
    bad = [f"{k} = {summ[k]}" for k in ("lodo_mean_f_all", "lodo_mean_f_untrained", "in_sample_mean_f_all")
           if not 0.0 <= summ[k] <= 1.0]
    return bad + [f"{d}: chosen {k} = {v} not in the grid {summ['fields'][k]}" for d, r in summ["lodo"].items()
                  for k, v in r["setting"].items() if v not in summ["fields"][k]]


def _memo_seg(seg_fn):
    """``--smoke`` only: ``seg_fn`` (:data:`SEG`) memoized on its arguments (the frame's arrays and intrinsics by
    identity, the config's static fields and leaf values, the key's data), so a call the smoke run repeats (the
    shipped config is the shipped variant, ``no_veto``'s ``ratio_smooth`` 2 and ``texture``'s ``"none"``;
    :func:`check_f_table` segments the first frame as the shipped variant does) is computed once and returns the
    same result. The full run calls :data:`SEG` itself."""
    memo = {}

    def seg(key, fr, floor, walls, cfg, *, floor_ok):
        leaves, tree = jax.tree_util.tree_flatten(cfg)
        args = (fr.rgb, fr.depth, fr.intrinsics, floor, walls, floor_ok)
        k = (tuple(map(id, args)), tree, tuple(np.asarray(v).tobytes() for v in leaves),
             np.asarray(jax.random.key_data(key)).tobytes())
        if k not in memo:  # the arguments stay referenced beside the result, so their ids are not reused
            memo[k] = (args, seg_fn(key, fr, floor, walls, cfg, floor_ok=floor_ok))
        return memo[k][1]

    return seg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--variants", default=None, help="comma-separated subset of the variants (default all)")
    ap.add_argument("--spaces", default=None, help=f"comma-separated subset of {', '.join(SPACES)} (default all)")
    ap.add_argument("--families", default=None,
                    help=f"comma-separated subset of the knob families chosen LODO ({', '.join(FAMILIES)}; default all)")
    ap.add_argument("--synth", action="store_true", help="also score the synthetic corridors (reported apart)")
    ap.add_argument("--overlays", action="store_true", help="write LAB overlays of the shipped variant")
    ap.add_argument("--out", default=str(OUT), help="folder of the overlays (default results/colour_spaces)")
    ap.add_argument("--smoke", action="store_true",
                    help="smallest setting, same code path: office1 + five_people, LAB, the shipped variant, one "
                         "synthetic corridor; writes results/colour_spaces_smoke.json")
    args = ap.parse_args(argv)
    from _results import write

    t0 = time.time()
    key = jax.random.key(0)
    datasets, spaces, seeds = DATASETS, SPACES, (0, 1, 2)
    if args.smoke:
        datasets, spaces, seeds = ("five_people", "office1"), ("lab",), (0,)
        args.variants, args.synth = args.variants or "shipped", True
        global SEG
        SEG = _memo_seg(SEG)  # the smoke grids repeat the shipped config: segment each (frame, config, key) once
    if args.spaces:
        spaces = tuple(sp for sp in SPACES if sp in args.spaces.split(","))
    frames = load(args.data, datasets)
    vs = variants()
    if args.variants:
        vs = {k: v for k, v in vs.items() if k in args.variants.split(",")}
    figures = {"protocol": __doc__.split("Protocol:")[1].split("Writes")[0].strip(),
               "thresholds_mahalanobis": THRESHOLDS.tolist(), "hsv_scale": S.distance_scale("hsv"),
               "frames": [f"{d}/{n}" for d, n, *_ in frames], "spaces": list(spaces), "smoke": args.smoke,
               "variants": {}}
    failures = check_f_table(frames, vs.get("shipped", _base()), key)
    out_dir = Path(args.out)
    partial = bool(args.variants or args.spaces or args.families is not None) and not args.smoke
    # a subset run never replaces the full run's figure: it writes colour_spaces_partial.json
    result_name = "colour_spaces_smoke" if args.smoke else ("colour_spaces_partial" if partial else "colour_spaces")

    def save(complete: bool):  # after every stage, so a run cut short by its timeout still leaves its figures
        figures["seconds"] = round(time.time() - t0, 1)
        figures["complete"] = complete
        figures["checks_failed"] = failures
        return write(result_name, figures)

    fams = SMOKE_FAMILIES if args.smoke else FAMILIES
    if args.families is not None:
        fams = {k: v for k, v in fams.items() if k in args.families.split(",")}
    figures["selection"] = {}
    # the shipped variant first, then the knob families (the headline), then the other variants
    order = [n for n in vs if n == "shipped"] + [None] + [n for n in vs if n != "shipped"]
    for name in order:
        if name is None:
            failures += run_families(frames, fams, key, figures)
            save(False)
            continue
        cfg = vs[name]
        res = score_variant(frames, cfg, key, out_dir / "overlays" if (args.overlays and name == "shipped") else None,
                            spaces=spaces)
        summ = lodo(res, spaces)
        summ["per_frame_train_pixels"] = {f"{d}/{n}/{s}": v["train"] for (d, n, s), v in res.items() if s == "lab"}
        summ["per_frame_train_precision"] = {f"{d}/{n}": round(v["train_in_truth_floor"], 4)
                                             for (d, n, s), v in res.items() if s == "lab"}
        summ["per_frame_status"] = {f"{d}/{n}/{s}": v["status"] for (d, n, s), v in res.items()}
        figures["variants"][name] = summ
        failures += [f"{name}: {b}" for b in check_results(summ, res)]
        _print(name, summ)
        save(False)
    if args.synth and "shipped" in vs:
        syn = synth_corridors(dataclasses.replace(vs["shipped"], space="lab"), key, seeds)
        figures["synthetic_corridors_shipped"] = syn
        print("synthetic:", syn)
        failures += [f"synthetic {k}: F {v['f_all']:.3f} < {SYNTH_F_MIN}" for k, v in syn.items()
                     if not v["f_all"] >= SYNTH_F_MIN]
    path = save(True)
    print(f"wrote {path} in {figures['seconds']} s")
    for f in failures:
        print(f"CHECK FAILED: {f}", file=sys.stderr)
    return 1 if failures else 0


def run_families(frames, fams, key, figures) -> list[str]:
    """Score every family of :data:`FAMILIES` (LAB) and choose it leave-one-dataset-out (:func:`lodo_family`) into
    ``figures["selection"]``; returns the failed checks."""
    failures = []
    scored = {}
    for fam, fields in fams.items():
        rv = [(o, score_variant(frames, dataclasses.replace(_base(), **o), key, spaces=("lab",)))
              for o in family_grid(fields)]
        scored[fam] = rv
        failures += _select(fam, fields, rv, figures)
    # the colour selection's grid extended by the texture settings (its "none" is the shipped config, already in
    # no_veto's grid): both knob sets chosen jointly held out
    if "no_veto" in scored and "texture" in scored:
        rv = scored["no_veto"] + [(o, r) for o, r in scored["texture"] if o["texture"] != "none"]
        failures += _select("no_veto_texture", {**fams["no_veto"], **fams["texture"]}, rv, figures)
    return failures


def _select(fam, fields, rv, figures) -> list[str]:
    """:func:`lodo_family` of the scored settings ``rv`` into ``figures["selection"][fam]``, printed; the failed
    checks."""
    summ = lodo_family(rv)
    summ["fields"] = {k: list(v) for k, v in fields.items()}
    summ["num_settings"] = len(rv)
    figures["selection"][fam] = summ
    failures = [f"selection {fam}: {b}" for b in check_family(summ)]

    def fmt(o):
        return ",".join(v if isinstance(v, str) else f"{v:g}" for v in o.values())

    cells = " ".join(f"{d[:8]}={r['f_all']:.3f}/{r['f_untrained']:.3f}@{fmt(r['setting'])};{r['threshold']:g}"
                     for d, r in summ["lodo"].items())
    print(f"== selection {fam} ({'x'.join(fields)} x threshold, {len(rv)} settings, LAB): LODO mean F "
          f"{summ['lodo_mean_f_all']:.3f} "
          f"(untrained {summ['lodo_mean_f_untrained']:.3f}, unseen {summ['lodo_mean_f_unseen']:.3f}); "
          f"in-sample {summ['in_sample_mean_f_all']:.3f}/"
          f"{summ['in_sample_mean_f_untrained']:.3f} at {fmt(summ['in_sample_setting'])};"
          f"{summ['in_sample_threshold']:g} | {cells}")
    return failures


if __name__ == "__main__":
    sys.exit(main())
