"""PCAM cell accuracy across datasets, defaults chosen leave-one-dataset-out (paper 000 claims 92 %).

Protocol:
  * frames: every real RGB-D frame (``_floor_truth.real_frames``: pcl_seq 3, five_people, office1, home 5,
    tum_fr2_desk 2, nyu_basement 1); the synthetic corridors (renderer truth) are reported apart and never used to
    choose anything;
  * truth: the frozen per-pixel truth (``tests/data/truth``, ``load_truth``; 255 floor, 0 not, 128 unknown). A cell's
    known fraction and floor fraction use exactly the PCAM pipeline's area weights (resize + bottom half + cell,
    :func:`floorjax.pcam.detector.fused_weights`); cells less than half known are not scored; a scored cell is floor
    when at least half of its known pixels are;
  * score: per frame, the fraction of scored cells where ``FM == 0`` agrees with the truth; per dataset, the mean
    over its frames; over datasets, the mean of the dataset means (each dataset weighs the same);
  * choice: a grid over the consensus-sample method's knobs (``sample_mode="consensus"``; one vmapped call per
    static setting); **leave-one-dataset-out** (choose on five datasets, score on the sixth, rotate): the headline
    is the LODO mean over the six datasets. ``PcamConfig.consensus()`` is the choice on all six (in-sample);
    the shipped default ``PcamConfig()`` (fixed sample cell, chosen earlier on the PCL frames) is reported
    in-sample too, both labelled as such;
  * the paper's method (``PcamConfig.paper()``: t = 40, single bottom-middle sample cell, grey only) beside it on
    every dataset, and its best fixed threshold chosen leave-one-dataset-out too.

    .venv/bin/python experiments/pcam_accuracy.py [--data ../shared/data] [--quick] [--no-synth]

Writes ``results/pcam_accuracy.json`` (``experiments/_results.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from floorjax.pcam import detector as pcam  # noqa: E402

#: the knobs searched (leaves of PcamConfig) and their grids; static sample_rows searched by a loop
KNOBS = ("threshold", "local_threshold", "chroma_weight", "core_fraction", "min_sample", "agree_threshold",
         "centre_penalty")
GRID = {
    "threshold": [30.0, 40.0, 50.0, 60.0, 80.0],
    "local_threshold": [10.0, 15.0, 20.0, 30.0, 1e9],
    "chroma_weight": [0.0, 2.0, 4.0, 6.0],
    "core_fraction": [0.0, 0.3, 0.5],
    "min_sample": [1.0, 10.0, 25.0],
    "agree_threshold": [10.0, 20.0, 30.0],
    "centre_penalty": [0.0, 1.0, 3.0],
}
QUICK = {"threshold": [40.0, 60.0], "local_threshold": [15.0, 20.0], "chroma_weight": [0.0, 6.0],
         "core_fraction": [0.5], "min_sample": [1.0, 10.0], "agree_threshold": [20.0],
         "centre_penalty": [0.0, 3.0]}
SAMPLE_ROWS = (4, 8, 12)


def cell_truth(labels, cfg: pcam.PcamConfig):
    """``(truth (R, C) bool, scored (R, C) bool)`` from a frozen truth image (255 floor, 0 not, 128 unknown)."""
    my, mx, h0, h1 = pcam.fused_weights(labels.shape, cfg.size, cfg.grid)
    known = (labels != 128)[h0:h1].astype(np.float64)
    floor = (labels == 255)[h0:h1].astype(np.float64)
    kf = my @ known @ mx.T
    ff = my @ floor @ mx.T
    return ff >= 0.5 * np.maximum(kf, 1e-12), kf >= 0.5


def mask_cell_truth(mask, known, cfg: pcam.PcamConfig):
    """:func:`cell_truth` from a boolean floor mask and a boolean known mask (the synthetic corridors)."""
    lab = np.where(known, np.where(mask, 255, 0), 128).astype(np.uint8)
    return cell_truth(lab, cfg)


def load(data_dir):
    """``[(dataset, name, rgb, (truth, scored))]`` for every real frame."""
    from _floor_truth import load_truth, real_frames

    cfg = pcam.PcamConfig()
    return [(f.dataset, f.name, f.rgb, cell_truth(load_truth(f.dataset, f.name).labels, cfg))
            for f in real_frames(data_dir)]


def synth_corridors(n: int = 3):
    """``[(name, rgb, (truth, scored))]``: rendered corridors (320 x 240), renderer floor labels on pixels with depth."""
    from floorjax import synth

    intr = synth.kinect_intrinsics(320, 240)
    cfg = pcam.PcamConfig()
    out = []
    for seed in range(n):
        scene = synth.make_scene("corridor", seed)
        seq = synth.make_sequence(jax.random.key(seed), scene, 1, intrinsics=intr, step_m=0.5)
        rgb = np.asarray(seq.frames.rgb)[0]
        known = np.isfinite(np.asarray(seq.frames.depth)[0])
        out.append((f"corridor{seed}", rgb, mask_cell_truth(np.asarray(seq.frames.floor_mask)[0], known, cfg)))
    return out


def accuracy(filtered, truth, scored) -> float:
    """Fraction of scored cells where FM == 0 (floor) agrees with the truth."""
    return float(np.mean(((np.asarray(filtered) == 0) == truth)[scored]))


_DETECT = jax.jit(jax.vmap(pcam.detect_means, in_axes=(0, None, None)))


def _search_fn(base: pcam.PcamConfig):
    @jax.jit
    def search(cm, combos):
        def one(c):
            cfg = dataclasses.replace(base, **{k: c[i] for i, k in enumerate(KNOBS) if k != "threshold"})
            return jax.vmap(pcam.detect_means, in_axes=(0, None, None))(cm, c[0], cfg).filtered
        return jax.lax.map(one, combos, batch_size=64)
    return search


def dataset_means(acc_frames: np.ndarray, datasets: list[str], order: list[str]) -> np.ndarray:
    """``(..., D)`` per-dataset means of ``(..., F)`` per-frame accuracies."""
    ds = np.asarray(datasets)
    return np.stack([acc_frames[..., ds == d].mean(-1) for d in order], -1)


def lodo(table: np.ndarray, order: list[str]) -> dict:
    """Leave-one-dataset-out over a ``(K, D)`` table of per-dataset accuracies: choose the row with the best
    mean over the other datasets, score it on the held-out one."""
    rows = {}
    for i, d in enumerate(order):
        others = [j for j in range(len(order)) if j != i]
        k = int(np.argmax(table[:, others].mean(1)))
        rows[d] = {"chosen_row": k, "accuracy": float(table[k, i])}
    return {"per_dataset": rows, "mean": float(np.mean([r["accuracy"] for r in rows.values()]))}


def main(argv=None):
    from _results import write

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--quick", action="store_true", help="a small grid (a smoke run)")
    ap.add_argument("--no-synth", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.time()
    frames = load(args.data)
    datasets = [f[0] for f in frames]
    order = list(dict.fromkeys(datasets))
    truths = [f[3] for f in frames]
    default = pcam.PcamConfig()
    cm = jax.jit(pcam.colour_grid_means)(np.stack([f[2] for f in frames]), default)

    def accs(fm, tr=truths):
        return np.array([accuracy(f, t, s) for f, (t, s) in zip(np.asarray(fm), tr)])

    out = {"protocol": __doc__.split("Protocol:")[1].split("    .venv")[0].strip(),
           "frames": [f"{d}/{n}" for d, n, *_ in frames], "datasets": order,
           "scored_cells": [int(s.sum()) for _, s in truths], "floor_cells": [int((t & s).sum()) for t, s in truths]}

    # the paper's method (t = 40) and its fixed thresholds; LODO over the threshold
    paper = pcam.PcamConfig.paper()
    pt = [20.0, 30.0, 40.0, 50.0, 60.0]
    ptab = np.array([accs(_DETECT(cm, t, pcam.PcamConfig.paper(rule="fixed")).filtered) for t in pt])
    pds = dataset_means(ptab, datasets, order)
    paper_acc = accs(_DETECT(cm, paper.threshold, paper).filtered)
    pl = lodo(pds, order)
    out["paper"] = {"per_frame": paper_acc.tolist(),
                    "per_dataset": dict(zip(order, dataset_means(paper_acc, datasets, order).tolist())),
                    "mean": float(dataset_means(paper_acc, datasets, order).mean()),
                    "fixed_thresholds": {str(t): dict(zip(order, r.tolist())) for t, r in zip(pt, pds)},
                    "lodo_threshold": {d: {"threshold": pt[r["chosen_row"]], "accuracy": r["accuracy"]}
                                       for d, r in pl["per_dataset"].items()},
                    "lodo_threshold_mean": pl["mean"]}

    # the shipped default (chosen on the PCL frames before this protocol: in-sample on pcl_seq/five_people/office1)
    d_acc = accs(_DETECT(cm, default.threshold, default).filtered)
    out["default"] = {"config": {k: (np.asarray(v).item() if hasattr(v, "shape") else v)
                                 for k, v in dataclasses.asdict(default).items()},
                      "per_frame": d_acc.tolist(),
                      "per_dataset_in_sample": dict(zip(order, dataset_means(d_acc, datasets, order).tolist())),
                      "mean_in_sample": float(dataset_means(d_acc, datasets, order).mean())}

    # grid search + leave-one-dataset-out (each static sample_rows value is one compiled search)
    grid = QUICK if args.quick else GRID
    combos = np.array(list(itertools.product(*(grid[k] for k in KNOBS))), np.float32)
    rows, labels = [], []
    for sr in SAMPLE_ROWS:
        base = dataclasses.replace(default, sample_mode="consensus", sample_rows=sr, rule="fixed")
        fms = np.asarray(_search_fn(base)(cm, jnp.asarray(combos)))  # (K, F, R, C)
        tab = np.array([accs(f) for f in fms])
        rows.append(dataset_means(tab, datasets, order))
        labels += [dict(sample_rows=sr, **dict(zip(KNOBS, map(float, c)))) for c in combos]
    table = np.concatenate(rows)  # (K * len(SAMPLE_ROWS), D)
    res = lodo(table, order)
    best = int(np.argmax(table.mean(1)))
    out["search"] = {
        "knobs": ["sample_rows", *KNOBS], "grid": grid, "sample_rows": list(SAMPLE_ROWS), "configs": len(labels),
        "lodo": {d: {"chosen": labels[r["chosen_row"]], "accuracy": r["accuracy"],
                     "paper": out["paper"]["per_dataset"][d]} for d, r in res["per_dataset"].items()},
        "lodo_mean": res["mean"],
        "all_datasets_choice": labels[best], "all_datasets_choice_in_sample": dict(zip(order, table[best].tolist())),
        "all_datasets_choice_in_sample_mean": float(table[best].mean()),
    }
    cons = pcam.PcamConfig.consensus()
    c_acc = accs(_DETECT(cm, cons.threshold, cons).filtered)
    out["consensus"] = {"per_dataset_in_sample": dict(zip(order, dataset_means(c_acc, datasets, order).tolist())),
                        "mean_in_sample": float(dataset_means(c_acc, datasets, order).mean())}
    out["headline"] = {"pcam_lodo_mean_cell_accuracy": res["mean"],
                       "pcam_lodo_min_dataset": min(r["accuracy"] for r in res["per_dataset"].values()),
                       "paper_mean_cell_accuracy": out["paper"]["mean"]}

    if not args.no_synth:
        syn = synth_corridors()
        scm = jax.jit(pcam.colour_grid_means)(np.stack([s[1] for s in syn]), default)
        st = [s[2] for s in syn]
        out["synthetic"] = {"default": dict(zip([s[0] for s in syn], accs(_DETECT(scm, default.threshold, default).filtered, st).tolist())),
                            "paper": dict(zip([s[0] for s in syn], accs(_DETECT(scm, paper.threshold, paper).filtered, st).tolist()))}
    out["seconds"] = time.time() - t0
    write("pcam_accuracy", out)

    print(f"{'dataset':<14} {'paper':>6} {'default(in)':>11} {'LODO':>6}  chosen when held out")
    for d in order:
        r = out["search"]["lodo"][d]
        print(f"{d:<14} {out['paper']['per_dataset'][d]:6.3f} {out['default']['per_dataset_in_sample'][d]:11.3f} "
              f"{r['accuracy']:6.3f}  {r['chosen']}")
    print(f"{'mean':<14} {out['paper']['mean']:6.3f} {out['default']['mean_in_sample']:11.3f} {res['mean']:6.3f}")
    print(f"paper, threshold chosen LODO: mean {pl['mean']:.3f}")
    print(f"all-datasets choice: {labels[best]} in-sample mean {table[best].mean():.3f}")
    if "synthetic" in out:
        print("synthetic (apart):", out["synthetic"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
