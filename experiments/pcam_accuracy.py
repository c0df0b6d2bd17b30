"""PCAM cell accuracy across datasets, the default chosen leave-one-dataset-out (paper 000 claims 92 %).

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
  * candidates: a grid over the default method's knobs (consensus sample, grey + faded chroma PCAM, region growing;
    ``GRID``; one vmapped call), at a fixed threshold (one frame each, no carried state);
  * choice rule (``RULE``): among the candidates at least as good as the paper's method on every choosing dataset,
    the one with the best worst choosing dataset (mean as tie-break); if none is, the best worst dataset (the
    target's two conditions: never below the paper, every dataset high). The rule itself was picked after all three
    rules had been tried on scratch grids, so it is not held out; the other two (best mean; best worst dataset) are
    reported beside it (``search.lodo_by_rule``);
  * **leave-one-dataset-out**: choose on five datasets, score on the sixth, rotate: the headline is the mean of the
    six held-out scores. The shipped default ``PcamConfig()`` is the rule's choice on all six (its per-dataset
    figures are in-sample, labelled so); the earlier default (``PcamConfig.fixed_sample()``, tuned on the PCL frames)
    and the paper's method (``PcamConfig.paper()``: t = 40, single bottom-middle sample cell, grey only) are reported
    beside it on every dataset, the paper's fixed threshold chosen leave-one-dataset-out too;
  * ablation: the same grid and rule without the connectivity / region growing (``connect=False``), held out.

    .venv/bin/python experiments/pcam_accuracy.py [--data ../shared/data] [--smoke] [--no-synth]

Writes ``results/pcam_accuracy.json`` (``experiments/_results.py``). Exits 1 when a check fails (accuracies out of
[0, 1]; outside ``--smoke``: the shipped default is not the rule's all-datasets choice).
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

import jax
import jax.numpy as jnp

from floorjax.pcam import detector as pcam

#: the knobs searched (float leaves of PcamConfig) and their grids; the static fields stay at the default's
#: (sample_mode="consensus", sample_rows=8, connect=True)
KNOBS = ("threshold", "chroma_weight", "chroma_dark", "agree_threshold", "local_threshold", "core_fraction",
         "centre_penalty", "min_sample")
GRID = {
    "threshold": [40.0, 60.0, 80.0],
    "chroma_weight": [0.0, 2.0, 6.0],
    "chroma_dark": [0.0, 60.0, 120.0],
    "agree_threshold": [10.0, 20.0],
    "local_threshold": [10.0, 20.0, 1e9],
    "core_fraction": [0.0, 0.3, 0.5],
    "centre_penalty": [0.0, 1.0],
    "min_sample": [1.0, 25.0],
}
SMOKE = {"threshold": [60.0, 80.0], "chroma_weight": [2.0], "chroma_dark": [120.0], "agree_threshold": [20.0],
         "local_threshold": [10.0], "core_fraction": [0.3], "centre_penalty": [1.0], "min_sample": [25.0]}
RULE = "paper_then_worst"
RULES = ("paper_then_worst", "worst", "mean")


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
            cfg = dataclasses.replace(base, **{k: c[i] for i, k in enumerate(KNOBS)})
            return jax.vmap(pcam.detect_means, in_axes=(0, None, None))(cm, cfg.threshold, cfg).filtered
        return jax.lax.map(one, combos, batch_size=64)
    return search


def dataset_means(acc_frames: np.ndarray, datasets: list[str], order: list[str]) -> np.ndarray:
    """``(..., D)`` per-dataset means of ``(..., F)`` per-frame accuracies."""
    ds = np.asarray(datasets)
    return np.stack([acc_frames[..., ds == d].mean(-1) for d in order], -1)


def choose(table: np.ndarray, paper: np.ndarray, rule: str = RULE) -> int:
    """Row of a ``(K, D)`` table of per-dataset accuracies chosen by ``rule`` (``paper`` ``(D,)``: the paper's method
    on the same datasets): ``"mean"`` the best mean; ``"worst"`` the best worst dataset (mean breaks ties);
    ``"paper_then_worst"`` the best worst dataset among the rows at least as good as the paper on every dataset
    (all rows when none is)."""
    mean, worst = table.mean(1), table.min(1)
    if rule == "mean":
        return int(np.argmax(mean))
    score = worst + 1e-3 * mean
    if rule == "paper_then_worst":
        feasible = np.all(table >= paper[None] - 1e-9, axis=1)
        if feasible.any():
            score = np.where(feasible, score, -np.inf)
    elif rule != "worst":
        raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")
    return int(np.argmax(score))


def lodo(table: np.ndarray, paper: np.ndarray, order: list[str], rule: str = RULE) -> dict:
    """Leave-one-dataset-out over a ``(K, D)`` table: choose a row by ``rule`` on the other datasets, score it on the
    held-out one."""
    rows = {}
    for i, d in enumerate(order):
        others = [j for j in range(len(order)) if j != i]
        k = choose(table[:, others], paper[others], rule)
        rows[d] = {"chosen_row": k, "accuracy": float(table[k, i])}
    return {"per_dataset": rows, "mean": float(np.mean([r["accuracy"] for r in rows.values()])),
            "min": float(min(r["accuracy"] for r in rows.values()))}


def _leaves(cfg) -> dict:
    return {k: (np.asarray(v).item() if hasattr(v, "shape") else v) for k, v in dataclasses.asdict(cfg).items()}


def main(argv=None):
    from _results import write

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--smoke", action="store_true", help="a two-config grid, no synthetic corridors (seconds)")
    ap.add_argument("--quick", action="store_true", help="same as --smoke (kept for old command lines)")
    ap.add_argument("--no-synth", action="store_true")
    args = ap.parse_args(argv)
    smoke = args.smoke or args.quick
    t0 = time.time()
    frames = load(args.data)
    datasets = [f[0] for f in frames]
    order = list(dict.fromkeys(datasets))
    truths = [f[3] for f in frames]
    default = pcam.PcamConfig()
    cm = jax.jit(pcam.colour_grid_means)(np.stack([f[2] for f in frames]), default)

    def accs(fm, tr=truths):
        return np.array([accuracy(f, t, s) for f, (t, s) in zip(np.asarray(fm), tr)])

    def per_dataset(acc):
        return dataset_means(acc, datasets, order)

    out = {"protocol": __doc__.split("Protocol:")[1].split("    .venv")[0].strip(), "smoke": smoke,
           "frames": [f"{d}/{n}" for d, n, *_ in frames], "datasets": order,
           "scored_cells": [int(s.sum()) for _, s in truths], "floor_cells": [int((t & s).sum()) for t, s in truths]}

    # the paper's method (t = 40) and its fixed thresholds; LODO over the threshold (best mean)
    paper = pcam.PcamConfig.paper()
    pt = [20.0, 30.0, 40.0, 50.0, 60.0]
    ptab = np.array([accs(_DETECT(cm, t, pcam.PcamConfig.paper(rule="fixed")).filtered) for t in pt])
    pds = dataset_means(ptab, datasets, order)
    paper_acc = accs(_DETECT(cm, paper.threshold, paper).filtered)
    paper_ds = per_dataset(paper_acc)
    pl = lodo(pds, paper_ds, order, "mean")
    out["paper"] = {"per_frame": paper_acc.tolist(), "per_dataset": dict(zip(order, paper_ds.tolist())),
                    "mean": float(paper_ds.mean()),
                    "fixed_thresholds": {str(t): dict(zip(order, r.tolist())) for t, r in zip(pt, pds)},
                    "lodo_threshold": {d: {"threshold": pt[r["chosen_row"]], "accuracy": r["accuracy"]}
                                       for d, r in pl["per_dataset"].items()},
                    "lodo_threshold_mean": pl["mean"]}

    def scored(cfg):
        acc = accs(_DETECT(cm, cfg.threshold, cfg).filtered)
        ds = per_dataset(acc)
        return {"config": _leaves(cfg), "per_frame": acc.tolist(),
                "per_dataset_in_sample": dict(zip(order, ds.tolist())),
                "mean_in_sample": float(ds.mean()), "min_in_sample": float(ds.min()),
                "below_paper": [d for d, a, p in zip(order, ds, paper_ds) if a < p - 1e-9]}

    # the shipped default (in-sample: it is the rule's choice on all six) and the earlier ones
    out["default"] = scored(default)
    out["fixed_sample"] = scored(pcam.PcamConfig.fixed_sample())  # the earlier default, tuned on the PCL frames
    out["consensus_grey"] = scored(pcam.PcamConfig.consensus())
    out["default_no_connect"] = scored(dataclasses.replace(default, connect=False))

    # grid search + leave-one-dataset-out, with and without connectivity
    grid = SMOKE if smoke else GRID
    combos = np.array(list(itertools.product(*(grid[k] for k in KNOBS))), np.float32)
    labels = [dict(zip(KNOBS, map(float, c))) for c in combos]
    base = dataclasses.replace(default, rule="fixed")
    tables = {}
    for name, b in (("connect", base), ("no_connect", dataclasses.replace(base, connect=False))):
        fms = np.asarray(_search_fn(b)(cm, jnp.asarray(combos)))  # (K, F, R, C)
        tables[name] = per_dataset(np.array([accs(f) for f in fms]))  # (K, D)
    table = tables["connect"]
    by_rule = {r: lodo(table, paper_ds, order, r) for r in RULES}
    res = by_rule[RULE]
    best = choose(table, paper_ds, RULE)
    out["search"] = {
        "knobs": list(KNOBS), "grid": grid, "configs": len(labels), "rule": RULE,
        "lodo": {d: {"chosen": labels[r["chosen_row"]], "accuracy": r["accuracy"],
                     "paper": out["paper"]["per_dataset"][d]} for d, r in res["per_dataset"].items()},
        "lodo_mean": res["mean"], "lodo_min": res["min"],
        "lodo_by_rule": {r: {"mean": v["mean"], "min": v["min"],
                             "per_dataset": {d: x["accuracy"] for d, x in v["per_dataset"].items()}}
                         for r, v in by_rule.items()},
        "all_datasets_choice": labels[best], "all_datasets_choice_in_sample": dict(zip(order, table[best].tolist())),
        "all_datasets_choice_in_sample_mean": float(table[best].mean()),
    }
    nc = lodo(tables["no_connect"], paper_ds, order, RULE)
    out["search"]["no_connect_lodo_mean"] = nc["mean"]
    out["search"]["no_connect_lodo"] = {d: x["accuracy"] for d, x in nc["per_dataset"].items()}
    shipped = {k: float(np.asarray(getattr(default, k))) for k in KNOBS}
    out["default_is_all_datasets_choice"] = bool(all(np.isclose(shipped[k], labels[best][k]) for k in KNOBS))
    out["headline"] = {"pcam_lodo_mean_cell_accuracy": res["mean"], "pcam_lodo_min_dataset": res["min"],
                       "paper_mean_cell_accuracy": out["paper"]["mean"],
                       "default_mean_in_sample": out["default"]["mean_in_sample"]}

    if not (args.no_synth or smoke):
        syn = synth_corridors()
        scm = jax.jit(pcam.colour_grid_means)(np.stack([s[1] for s in syn]), default)
        st = [s[2] for s in syn]
        names = [s[0] for s in syn]
        out["synthetic"] = {n: dict(zip(names, accs(_DETECT(scm, c.threshold, c).filtered, st).tolist()))
                            for n, c in (("default", default), ("fixed_sample", pcam.PcamConfig.fixed_sample()),
                                         ("paper", paper))}
    out["seconds"] = time.time() - t0
    write("pcam_accuracy", out)

    print(f"{'dataset':<14} {'paper':>6} {'earlier(in)':>11} {'default(in)':>11} {'LODO':>6}  chosen when held out")
    for d in order:
        r = out["search"]["lodo"][d]
        print(f"{d:<14} {out['paper']['per_dataset'][d]:6.3f} {out['fixed_sample']['per_dataset_in_sample'][d]:11.3f} "
              f"{out['default']['per_dataset_in_sample'][d]:11.3f} {r['accuracy']:6.3f}  {r['chosen']}")
    print(f"{'mean':<14} {out['paper']['mean']:6.3f} {out['fixed_sample']['mean_in_sample']:11.3f} "
          f"{out['default']['mean_in_sample']:11.3f} {res['mean']:6.3f}")
    print("LODO by rule:", {r: round(v["mean"], 3) for r, v in by_rule.items()},
          "| no connectivity:", round(nc["mean"], 3))
    print(f"paper, threshold chosen LODO: mean {pl['mean']:.3f}")
    print(f"all-datasets choice ({RULE}): {labels[best]}; "
          f"shipped default is it: {out['default_is_all_datasets_choice']}")
    if "synthetic" in out:
        print("synthetic (apart):", out["synthetic"])
    failed = []
    every = [*table.ravel(), *out["default"]["per_frame"], *paper_acc]
    if not all(0.0 <= a <= 1.0 for a in every):
        failed.append("an accuracy outside [0, 1]")
    if not smoke and not out["default_is_all_datasets_choice"]:
        failed.append("the shipped default is not the rule's all-datasets choice")
    for f in failed:
        print("CHECK FAILED:", f, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
