"""PCAM cell accuracy on the five real RGB-D frames (paper 000 claims 92 %).

Ground truth: ``_floor_truth`` (helper D: plane fit on the depth, per-pixel floor mask). A grid cell's truth is
"floor" when at least half of its *known* pixels (pixels with depth) are floor, using exactly the area weights of
the PCAM pipeline (resize + bottom half + cell, :func:`floorjax.pcam.detector.fused_weights`); cells with fewer than half
of their pixels known (no depth: the Kinect's blind bottom rows of office1, windows) are not scored.

Reported:
  * the paper's method (``PcamConfig.paper()``) at fixed thresholds 20, 30, 40, 50 (Fig. 6), and its comparison
    baselines (cells filtered by pixel variance / standard deviation, Fig. 3);
  * the default configuration (``PcamConfig()``);
  * a grid search over the improved method's knobs (initial/global threshold, local region-growing threshold,
    chroma weight, core fraction; one vmapped call over the leaves) with leave-one-out: the knobs are chosen on four frames and
    scored on the fifth, so the number is not tuned on the frame it reports;
  * the adaptive rules on sequences: the three consecutive tiff frames, and each frame repeated 8 times (a robot
    standing still), from the initial threshold, mean accuracy over the sequence.

    .venv/bin/python experiments/pcam_accuracy.py [--json] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from floorjax.pcam import detector as pcam  # noqa: E402


def cell_truth(mask, depth, cfg: pcam.PcamConfig):
    """``(truth (R, C) bool, scored (R, C) bool)`` from a per-pixel floor mask and the depth (NaN = unknown)."""
    my, mx, h0, h1 = pcam.fused_weights(mask.shape, cfg.size, cfg.grid)
    known = np.isfinite(depth) & (np.nan_to_num(depth) > 0)
    kf = my @ known[h0:h1].astype(np.float64) @ mx.T
    ff = my @ (mask & known)[h0:h1].astype(np.float64) @ mx.T
    return ff >= 0.5 * np.maximum(kf, 1e-12), kf >= 0.5


def load(data_dir):
    from _floor_truth import floor_truth, real_frames

    out = []
    for name, rgb, depth, intr in real_frames(data_dir):
        _, mask = floor_truth(name, rgb, depth, intr)
        out.append((name, np.asarray(rgb), np.asarray(depth), np.asarray(mask, bool)))
    return out


def accuracy(filtered, truth, scored) -> float:
    """Fraction of scored cells where FM == 0 (floor) agrees with the truth."""
    return float(np.mean(((np.asarray(filtered) == 0) == truth)[scored]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    frames = load(args.data)
    names = [f[0] for f in frames]
    default = pcam.PcamConfig()
    truths = [cell_truth(m, d, default) for _, _, d, m in frames]
    stack = np.stack([f[1] for f in frames])  # (5, 480, 640, 3) RGB
    cm = jax.jit(pcam.colour_grid_means)(stack, default)  # same size/grid for every config here

    def accs(fm):  # fm (5, R, C)
        return [accuracy(f, t, s) for f, (t, s) in zip(np.asarray(fm), truths)]

    detect_frames = jax.jit(jax.vmap(pcam.detect_means, in_axes=(0, None, None)))
    out = {"frames": names, "scored_cells": [int(s.sum()) for _, s in truths],
           "floor_cells": [int((t & s).sum()) for t, s in truths]}

    # 1. the paper's method at fixed thresholds
    paper = pcam.PcamConfig.paper(rule="fixed")
    out["paper"] = {str(t): accs(detect_frames(cm, float(t), paper).filtered) for t in (20, 30, 40, 50, 60)}

    # 1b. the paper's comparison baselines (Fig. 3 b, c): the same rule on each cell's pixel variance / std
    base_fn = jax.jit(jax.vmap(lambda im, t, stat_is_var: jnp.where(
        stat_is_var, pcam.baseline_filter(im, t, paper, statistic="variance"),
        pcam.baseline_filter(im, t, paper, statistic="std")), in_axes=(0, None, None)))
    out["baselines"] = {f"{stat} t={t}": accs(base_fn(stack, float(t), stat == "variance"))
                        for stat in ("variance", "std") for t in (40, 50)}

    # 2. the default configuration, first frame of a sequence = its initial threshold
    out["default"] = {"config": {k: (np.asarray(v).item() if hasattr(v, "shape") else v)
                                 for k, v in dataclasses.asdict(default).items()},
                      "accuracy": accs(detect_frames(cm, default.threshold, default).filtered)}

    # 3. grid search over the leaves of the improved method, one vmapped call, and leave-one-out
    t_g = [40.0, 50.0, 60.0, 70.0, 80.0]
    t_l = [10.0, 15.0, 20.0, 25.0, 30.0, 1e9]
    c_w = [0.0, 2.0, 3.0, 4.0, 6.0, 8.0]
    c_f = [0.0, 0.4, 0.5, 0.6]
    combos = np.array(list(itertools.product(t_g, t_l, c_w, c_f)), np.float32)
    base = pcam.PcamConfig(connect=True, rule="fixed")

    @jax.jit
    def search(cm, combos):
        def one(c):
            cfg = dataclasses.replace(base, local_threshold=c[1], chroma_weight=c[2], core_fraction=c[3])
            return jax.vmap(pcam.detect_means, in_axes=(0, None, None))(cm, c[0], cfg).filtered
        return jax.vmap(one)(combos)

    fms = np.asarray(search(cm, jnp.asarray(combos)))  # (K, 5, R, C)
    table = np.array([accs(f) for f in fms])  # (K, 5)
    best = int(np.argmax(table.mean(1)))
    loo = []
    for i in range(len(names)):
        others = [j for j in range(len(names)) if j != i]
        k = int(np.argmax(table[:, others].mean(1)))
        loo.append({"held_out": names[i], "chosen": combos[k].tolist(), "accuracy": float(table[k, i])})
    d = np.array([float(default.threshold), float(default.local_threshold), float(default.chroma_weight),
                  float(default.core_fraction)], np.float32)
    # robustness of the default: its neighbours (local threshold 15..25, same other knobs)
    nb = [k for k, c in enumerate(combos) if c[0] == d[0] and c[2] == d[2] and c[3] == d[3] and 15 <= c[1] <= 25]
    out["search"] = {"knobs": ["threshold", "local_threshold", "chroma_weight", "core_fraction"],
                     "default_neighbourhood_mean": float(table[nb].mean()),
                     "default_neighbourhood_per_frame": table[nb].mean(0).tolist(), "best": combos[best].tolist(),
                     "best_accuracy": table[best].tolist(), "best_mean": float(table[best].mean()),
                     "leave_one_out": loo, "leave_one_out_mean": float(np.mean([r["accuracy"] for r in loo])),
                     "no_connect_best_mean": None}

    # 4. adaptive rules on sequences (the tiffs in order; every frame repeated: a robot standing still)
    seqs = {"tiff_sequence": [0, 1, 2], **{f"static_{n}": [i] * 8 for i, n in enumerate(names)}}
    rules = {}
    for rule in pcam.RULES:
        for label, cfg0 in (("paper", pcam.PcamConfig.paper(rule=rule)), ("default", dataclasses.replace(default, rule=rule))):
            res = {}
            for sname, idx in seqs.items():
                _, info = jax.jit(pcam.run_means)(pcam.init(cfg0), cm[jnp.asarray(idx)], cfg0)
                a = [accuracy(f, *truths[i]) for f, i in zip(np.asarray(info.filtered), idx)]
                res[sname] = {"mean_accuracy": float(np.mean(a)), "final_threshold": float(info.next_threshold[-1])}
            res["mean_over_sequences"] = float(np.mean([r["mean_accuracy"] for r in res.values()]))
            rules[f"{label}/{rule}"] = res
    out["rules"] = rules

    if args.json:
        print(json.dumps(out))
        return 0
    w = max(len(n) for n in names)
    print(f"{'frame':<{w}}  scored floor  " + "  ".join(f"paper t={t}" for t in out["paper"]) + "  default")
    for i, n in enumerate(names):
        print(f"{n:<{w}}  {out['scored_cells'][i]:6d} {out['floor_cells'][i]:5d}  "
              + "  ".join(f"{out['paper'][t][i]:11.3f}" for t in out["paper"])
              + f"  {out['default']['accuracy'][i]:7.3f}")
    print(f"{'mean':<{w}}  {'':12s}  " + "  ".join(f"{np.mean(out['paper'][t]):11.3f}" for t in out["paper"])
          + f"  {np.mean(out['default']['accuracy']):7.3f}")
    for k, v in out["baselines"].items():
        print(f"baseline {k:<14} " + " ".join(f"{a:.3f}" for a in v) + f"  mean {np.mean(v):.3f}")
    s = out["search"]
    print(f"\ngrid search ({len(combos)} configs, one vmapped call): best {s['best']} mean {s['best_mean']:.3f} "
          f"per frame {np.round(s['best_accuracy'], 3).tolist()}")
    for r in s["leave_one_out"]:
        print(f"  leave-one-out: held out {r['held_out']:<{w}} chosen {r['chosen']} -> {r['accuracy']:.3f}")
    print(f"  leave-one-out mean {s['leave_one_out_mean']:.3f}")
    print(f"  default's neighbourhood (local threshold 15..25): mean {s['default_neighbourhood_mean']:.3f} "
          f"per frame {np.round(s['default_neighbourhood_per_frame'], 3).tolist()}")
    print("\nadaptive rules (mean accuracy over each sequence):")
    for k, r in rules.items():
        print(f"  {k:<18} " + " ".join(f"{sn}={v['mean_accuracy']:.3f}" for sn, v in r.items() if sn != "mean_over_sequences")
              + f"  | mean {r['mean_over_sequences']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
