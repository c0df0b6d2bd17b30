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
    ``GRID``; one vmapped call per structure) times the sub-column count ``SUBCOLS`` (1 = the paper's 37 x 5 cells;
    static, so one search each), at a fixed threshold (one frame each, no carried state); plus the link grid
    ``LINK_GRID`` (the link knobs ``LINK_KNOBS`` over a subset of GRID's values; GRID has them off): the two grids'
    candidates form one table, chosen from by one rule (LINK_GRID's ``link_gate`` 4, ``GATE_ADDED``, joined in the
    second pass of issue 13; the protocol without it: ``search.gate2_lodo``; ``search.fold_ties``: per fold, the
    candidates tied with the chosen one on the choosing datasets and the range of their held-out scores);
  * choice rule (``RULE = "paper_then_mean"``, fixed before the held-out scores of this grid were seen): among the
    candidates at least as good as the paper's method on every choosing dataset, the best mean over the choosing
    datasets (worst dataset as tie-break); if none is, the best worst dataset. The other rules (the earlier
    ``paper_then_worst``; best mean; best worst dataset) are reported beside it (``search.lodo_by_rule``) and were
    not used to choose anything;
  * **leave-one-dataset-out**: choose on five datasets, score on the sixth, rotate: the headline is the mean of the
    six held-out scores (the sub-column count is chosen per fold like every knob). The structure searched carries
    the link guard ``LINK_GUARD`` (fixed beforehand on the demo's synthetic scene). The rule's choice on all six is
    the shipped ``PcamConfig()`` (``default``; its per-dataset figures are in-sample, labelled so); the previous
    default (``PcamConfig.link_gated()``, ``link_gated``: ``link_gate`` 2; held out: ``search.gate2_lodo``), the one
    before (``PcamConfig.texture_guarded()``, ``texture_guarded``; held out: the same rule over GRID alone,
    ``search.no_link_lodo``), the one before at the paper's cells (``PcamConfig.paper_cells()``,
    ``previous_default``), the unguarded choice (``PcamConfig.subcolumns()``), the earlier
    PCL-tuned one
    (``PcamConfig.fixed_sample()``) and the paper's method (``PcamConfig.paper()``: t = 40, single bottom-middle
    sample cell, grey only) are reported beside it on every dataset, the paper's fixed threshold chosen
    leave-one-dataset-out too;
  * ablations, held out: the same grid and rule at the paper's cells only (``search.subcols1_lodo_mean``), without
    the connectivity / region growing (``connect=False``), the texture cue (``texture_ablation``: a 2-value
    subset of the grid with and without the texture knobs ``TEXTURE_KNOBS``), and the edge-orientation cue
    (``edge_ablation``: the grid ``EDGE_GRID`` of the edge knobs ``EDGE_KNOBS`` at stride ``EDGE_STRIDE`` joined to
    the table, the same rule; it lowered the held-out mean, so its candidates do not choose the default);
  * the mono corridor (``../shared/data/mono/corridor``, 84 images, no truth): each method run as one sequence,
    the fraction of frames whose bottom-centre cells (bottom 3 rows, middle column) are floor; PNG overlays of a
    few frames under ``--out`` (default ``<results>/pcam_accuracy/``).

    .venv/bin/python experiments/pcam_accuracy.py [--data ../shared/data] [--smoke] [--no-synth] [--out DIR]

Writes ``results/pcam_accuracy.json`` (``experiments/_results.py``). Exits 1 when a check fails (accuracies out of
[0, 1]; outside ``--smoke``: the shipped ``PcamConfig()`` is not the rule's all-datasets choice with the link guard).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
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
#: the static structure searched beside the knobs: sub-columns per output cell column (1 = the paper's cells)
SUBCOLS = [1, 3, 5, 7]
#: the link guard of the searched structure, fixed before this search on the demo's synthetic approach (a light grey
#: box on a pink floor: the sub-column fill climbs its blurred edge, nearest-frame accuracy 0.757 unguarded, 0.996
#: at 0.2): a growing link is cut where the cells' gradient energy jumps (the texture cue on links only)
LINK_GUARD = {"texture": True, "texture_link": 0.2, "texture_weight": 0.0, "spread_weight": 0.0}
#: the texture ablation: a 2-value subset of the grid, searched with and without the texture knobs
TEXTURE_BASE = {"threshold": [60.0, 80.0], "chroma_weight": [2.0, 6.0], "chroma_dark": [120.0],
                "agree_threshold": [10.0, 20.0], "local_threshold": [10.0, 20.0], "core_fraction": [0.3, 0.5],
                "centre_penalty": [0.0, 1.0], "min_sample": [25.0]}
TEXTURE_KNOBS = {"texture_weight": [0.0, 0.5, 1.0], "texture_link": [0.0, 0.1]}
#: the link knobs (issue 13, home's carpet: a lighting gradient of 15 -> 75 grey levels along the floor, noisy dark
#: sub-cells): ``link_gate`` widens the grey gate of cells entered through a link, ``link_min`` floors the link's
#: grey denominator, ``link_smooth`` compares 3-cell segments across the move; off (1, 0, 0) in GRID
LINK_KNOBS = ("link_gate", "link_min", "link_smooth")
LINK_OFF = {"link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
#: the second grid searched beside GRID (its candidates join GRID's in one table, chosen by the same rule): the
#: link knobs over a subset of GRID's values (fixed before this grid's held-out scores were seen; the link knob
#: values were tried in-sample on all six datasets first: see the report of issue 13)
LINK_GRID = {"threshold": [60.0, 80.0], "chroma_weight": [2.0], "chroma_dark": [60.0, 120.0],
             "agree_threshold": [10.0], "local_threshold": [10.0, 15.0], "core_fraction": [0.3, 0.5],
             "centre_penalty": [0.0, 1.0], "min_sample": [25.0],
             "link_gate": [1.0, 2.0, 4.0], "link_min": [0.0, 60.0], "link_smooth": [0.0, 1.0]}
#: the link_gate value LINK_GRID gained in the second pass of issue 13 (home frames 3-5: the far carpet, 3-5 x the
#: near carpet's grey, is cut off at 2 t; measured in-sample on all six datasets first, 2 and 4 are equal on the
#: other five at every threshold tried): the protocol without it is reported as ``search.gate2_lodo``
GATE_ADDED = 4.0
#: the edge-orientation knobs (issue 13, home frames 3-5: a dark sideboard and chair of the dark carpet's grey and
#: colour, where the chroma term has faded out; their fronts / shadowed sides carry vertical edges, the carpet's
#: texture is isotropic): ``edge_weight`` the cell test on the stride-``EDGE_STRIDE`` edge anisotropy against the
#: sample's, ``edge_dark`` the grey level above which it fades (the complement of ``chroma_dark``), ``edge_smooth``
#: the anisotropy blended with its 3-cell vertical segment; off (0, 0, 0, stride 0) in GRID and LINK_GRID
EDGE_KNOBS = ("edge_weight", "edge_dark", "edge_smooth")
EDGE_OFF = {"edge_weight": 0.0, "edge_dark": 0.0, "edge_smooth": 0.0}
EDGE_STRIDE = 3
#: the edge ablation's grid (its candidates joined to the table, the same rule, held out: ``edge_ablation``): the
#: edge knobs over the link default's neighbourhood, 96 values x SUBCOLS = 384 candidates (fixed after in-sample
#: tries of the edge knobs on all six datasets, before this grid's held-out scores were seen)
EDGE_GRID = {"threshold": [60.0, 80.0], "chroma_weight": [2.0], "chroma_dark": [60.0, 120.0],
             "agree_threshold": [10.0], "local_threshold": [10.0], "core_fraction": [0.3, 0.5],
             "centre_penalty": [0.0], "min_sample": [25.0],
             "link_gate": [4.0], "link_min": [60.0], "link_smooth": [0.0],
             "edge_weight": [3.0, 5.0, 8.0], "edge_dark": [60.0, 120.0], "edge_smooth": [0.0, 1.0]}
SMOKE_EDGE = {"threshold": [60.0], "chroma_weight": [2.0], "chroma_dark": [60.0], "agree_threshold": [10.0],
              "local_threshold": [10.0], "core_fraction": [0.5], "centre_penalty": [0.0], "min_sample": [25.0],
              "link_gate": [4.0], "link_min": [60.0], "link_smooth": [0.0],
              "edge_weight": [5.0], "edge_dark": [60.0], "edge_smooth": [1.0]}
SMOKE = {"threshold": [60.0], "chroma_weight": [2.0], "chroma_dark": [60.0], "agree_threshold": [10.0],
         "local_threshold": [10.0], "core_fraction": [0.5], "centre_penalty": [1.0], "min_sample": [25.0],
         "link_gate": [1.0, 4.0], "link_min": [0.0, 60.0], "link_smooth": [0.0]}
SMOKE_SUBCOLS = [5]
#: fixed before the texture grid's held-out scores were seen: the best mean over the choosing datasets among the
#: candidates at least as good as the paper's method on every one of them (best worst dataset when none is)
RULE = "paper_then_mean"
#: the default before the sub-columns (issue 13's starting point: LODO 0.759, in-sample 0.850), reported beside
PREVIOUS_DEFAULT = {"subcols": 1, "texture": False, "texture_link": 0.0, "threshold": 80.0, "chroma_weight": 2.0, "chroma_dark": 120.0,
                    "agree_threshold": 20.0, "local_threshold": 10.0, "core_fraction": 0.3, "centre_penalty": 1.0,
                    "min_sample": 25.0, "link_gate": 1.0, "link_min": 0.0, "link_smooth": 0.0}
RULES = ("paper_then_mean", "paper_then_worst", "worst", "mean")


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
_INPUTS = jax.jit(pcam.cell_inputs)


def _search_fn(base: pcam.PcamConfig, knobs=KNOBS):
    @jax.jit
    def search(cm, combos):
        def one(c):
            cfg = dataclasses.replace(base, **{k: c[i] for i, k in enumerate(knobs)})
            return jax.vmap(pcam.detect_means, in_axes=(0, None, None))(cm, cfg.threshold, cfg).filtered
        return jax.lax.map(one, combos, batch_size=64)
    return search


def search_table(frames_rgb, base: pcam.PcamConfig, grid: dict, subcols, accs, per_dataset):
    """``(labels, (K, D) table)``: every ``grid`` combination (its keys are the knobs) at every sub-column count,
    scored per dataset (one vmapped search per sub-column count: it is static)."""
    knobs = tuple(grid)
    combos = np.array(list(itertools.product(*(grid[k] for k in knobs))), np.float32)
    labels, tables = [], []
    for k in subcols:
        b = dataclasses.replace(base, subcols=k)
        cm = _INPUTS(frames_rgb, b)
        fms = np.asarray(_search_fn(b, knobs)(cm, jnp.asarray(combos)))  # (K, F, R, C)
        tables.append(per_dataset(np.array([accs(f) for f in fms])))
        labels += [{"subcols": k, "edge_stride": base.edge_stride, **LINK_OFF, **EDGE_OFF,
                    **dict(zip(knobs, map(float, c)))} for c in combos]
    return labels, np.concatenate(tables)


def mono_check(paths, cfgs: dict, out_dir: Path | None, n_overlays: int = 4) -> dict:
    """The corridor images (no truth): each config run as one sequence (``run``: the threshold carried), the fraction
    of frames whose bottom-centre cells (bottom 3 rows of the middle column) are all floor, the mean floor fraction,
    and, with ``out_dir``, PNG overlays of ``n_overlays`` evenly spaced frames (green floor, red not)."""
    import cv2

    imgs = np.stack([cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1] for p in paths])
    res = {"images": len(paths)}
    for name, cfg in cfgs.items():
        _, info = jax.jit(pcam.run)(pcam.init(cfg), imgs, cfg)
        fm = np.asarray(info.filtered)
        rows, cols = fm.shape[1:]
        centre = fm[:, rows - 3:, cols // 2]
        res[name] = {"bottom_centre_floor_fraction": float(np.mean(np.all(centre == 0, axis=1))),
                     "floor_cell_fraction": float(np.mean(fm == 0)),
                     "no_sample_frames": int(np.sum((np.asarray(info.status) & pcam.NO_SAMPLE) != 0))}
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            for i in np.linspace(0, len(paths) - 1, n_overlays).astype(int):
                img = imgs[i].astype(np.float32)
                h, w = img.shape[:2]
                ys = h // 2 + pcam.cell_edges(h - h // 2, rows)
                xs = pcam.cell_edges(w, cols)
                for r in range(rows):
                    for c in range(cols):
                        col = np.array([0, 255, 0] if fm[i, r, c] == 0 else [255, 0, 0], np.float32)
                        img[ys[r]:ys[r + 1], xs[c]:xs[c + 1]] = 0.6 * img[ys[r]:ys[r + 1], xs[c]:xs[c + 1]] + 0.4 * col
                cv2.imwrite(str(out_dir / f"{name}_{Path(paths[i]).stem}.png"), img.astype(np.uint8)[..., ::-1])
    return res


def dataset_means(acc_frames: np.ndarray, datasets: list[str], order: list[str]) -> np.ndarray:
    """``(..., D)`` per-dataset means of ``(..., F)`` per-frame accuracies."""
    ds = np.asarray(datasets)
    return np.stack([acc_frames[..., ds == d].mean(-1) for d in order], -1)


def choice_scores(table: np.ndarray, paper: np.ndarray, rule: str = RULE) -> np.ndarray:
    """``(K,)`` score of every row of a ``(K, D)`` table of per-dataset accuracies under ``rule`` (``paper`` ``(D,)``:
    the paper's method on the same datasets); :func:`choose` takes the first row of the highest score: ``"mean"``
    the best mean; ``"worst"`` the best worst dataset (mean breaks ties); ``"paper_then_worst"`` the best worst
    dataset among the rows at least as good as the paper on every dataset (all rows when none is);
    ``"paper_then_mean"`` the best mean among them (worst breaks ties)."""
    mean, worst = table.mean(1), table.min(1)
    if rule == "mean":
        return mean
    score = worst + 1e-3 * mean
    if rule in ("paper_then_worst", "paper_then_mean"):
        feasible = np.all(table >= paper[None] - 1e-9, axis=1)
        if feasible.any():
            score = np.where(feasible, mean + 1e-3 * worst if rule == "paper_then_mean" else score, -np.inf)
    elif rule != "worst":
        raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")
    return score


def choose(table: np.ndarray, paper: np.ndarray, rule: str = RULE) -> int:
    """Row of a ``(K, D)`` table chosen by ``rule`` (:func:`choice_scores`; ties: the first listed)."""
    return int(np.argmax(choice_scores(table, paper, rule)))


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


def fold_ties(table: np.ndarray, paper: np.ndarray, order: list[str], res: dict, rule: str = RULE) -> dict:
    """Per held-out dataset of a :func:`lodo` result ``res`` (made with ``rule``): how many rows tie with the chosen
    one on the choosing datasets' score (:func:`choice_scores`; :func:`choose` keeps the first listed) and the
    range of the held-out accuracy among them: how much of a held-out figure the tie-break decides."""
    out = {}
    for i, d in enumerate(order):
        others = [j for j in range(len(order)) if j != i]
        score = choice_scores(table[:, others], paper[others], rule)
        k = res["per_dataset"][d]["chosen_row"]
        tied = np.nonzero(score >= score[k] - 1e-12)[0]
        out[d] = {"tied_rows": len(tied), "held_out_min": float(table[tied, i].min()),
                  "held_out_max": float(table[tied, i].max())}
    return out


def _leaves(cfg) -> dict:
    return {k: (np.asarray(v).item() if hasattr(v, "shape") else v) for k, v in dataclasses.asdict(cfg).items()}


def main(argv=None):
    from _results import write

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--smoke", action="store_true", help="a two-config grid, no synthetic corridors (seconds)")
    ap.add_argument("--quick", action="store_true", help="same as --smoke (kept for old command lines)")
    ap.add_argument("--no-synth", action="store_true")
    ap.add_argument("--out", default=None, help="folder for the corridor overlays (default: <results>/pcam_accuracy)")
    args = ap.parse_args(argv)
    smoke = args.smoke or args.quick
    t0 = time.time()
    frames = load(args.data)
    datasets = [f[0] for f in frames]
    order = list(dict.fromkeys(datasets))
    truths = [f[3] for f in frames]
    default = pcam.PcamConfig()
    rgb_stack = np.stack([f[2] for f in frames])

    def fm_of(cfg, t=None, rgb=rgb_stack):
        """FM of every frame at threshold ``t`` (default ``cfg.threshold``), the cell inputs made for ``cfg``."""
        return _DETECT(_INPUTS(rgb, cfg), cfg.threshold if t is None else t, cfg).filtered

    def accs(fm, tr=truths):
        return np.array([accuracy(f, t, s) for f, (t, s) in zip(np.asarray(fm), tr)])

    def per_dataset(acc):
        return dataset_means(acc, datasets, order)

    out = {"protocol": __doc__.split("Protocol:")[1].split("    .venv")[0].strip(), "smoke": smoke,
           "frames": [f"{d}/{n}" for d, n, *_ in frames], "datasets": order,
           "scored_cells": [int(s.sum()) for _, s in truths], "floor_cells": [int((t & s).sum()) for t, s in truths]}

    # the paper's method (t = 40) and its fixed thresholds; LODO over the threshold (best mean)
    paper = pcam.PcamConfig.paper()
    paper_acc = accs(fm_of(paper))
    paper_ds = per_dataset(paper_acc)
    pt = [40.0] if smoke else [20.0, 30.0, 40.0, 50.0, 60.0]  # smoke: t = 40 is the paper's run itself
    ptab = (paper_acc[None] if smoke else
            np.array([accs(fm_of(pcam.PcamConfig.paper(rule="fixed"), t)) for t in pt]))
    pds = dataset_means(ptab, datasets, order)
    pl = lodo(pds, paper_ds, order, "mean")
    out["paper"] = {"per_frame": paper_acc.tolist(), "per_dataset": dict(zip(order, paper_ds.tolist())),
                    "mean": float(paper_ds.mean()),
                    "fixed_thresholds": {str(t): dict(zip(order, r.tolist())) for t, r in zip(pt, pds)},
                    "lodo_threshold": {d: {"threshold": pt[r["chosen_row"]], "accuracy": r["accuracy"]}
                                       for d, r in pl["per_dataset"].items()},
                    "lodo_threshold_mean": pl["mean"]}

    def scored(cfg):
        acc = accs(fm_of(cfg))
        ds = per_dataset(acc)
        return {"config": _leaves(cfg), "per_frame": acc.tolist(),
                "per_dataset_in_sample": dict(zip(order, ds.tolist())),
                "mean_in_sample": float(ds.mean()), "min_in_sample": float(ds.min()),
                "below_paper": [d for d, a, p in zip(order, ds, paper_ds) if a < p - 1e-9]}

    # the shipped default, the rule's all-six choice (in-sample) and the earlier ones
    out["default"] = scored(default)
    out["link_gated"] = scored(pcam.PcamConfig.link_gated())  # the previous default (link_gate 2)
    out["texture_guarded"] = scored(pcam.PcamConfig.texture_guarded())  # the default before the link knobs
    out["subcolumns"] = scored(pcam.PcamConfig.subcolumns())  # texture_guarded without its link guard
    if not smoke:  # the earlier methods and the ablation without connectivity
        out["previous_default"] = scored(pcam.PcamConfig(**PREVIOUS_DEFAULT))
        out["fixed_sample"] = scored(pcam.PcamConfig.fixed_sample())  # the earlier default, tuned on the PCL frames
        out["consensus_grey"] = scored(pcam.PcamConfig.consensus())
        out["default_no_connect"] = scored(dataclasses.replace(default, connect=False))

    # grid search (knobs x sub-columns) + leave-one-dataset-out, with and without connectivity
    grid, subcols = (SMOKE, SMOKE_SUBCOLS) if smoke else (GRID, SUBCOLS)
    base = dataclasses.replace(default, rule="fixed", **LINK_GUARD, **LINK_OFF)  # GRID: the link knobs off
    rgb = np.stack([f[2] for f in frames])
    labels, table = search_table(rgb, base, grid, subcols, accs, per_dataset)
    n_main = len(labels)
    if not smoke:  # the link grid: its candidates join the table (one set of candidates, one rule)
        link_labels, link_table = search_table(rgb, base, LINK_GRID, subcols, accs, per_dataset)
        labels, table = labels + link_labels, np.concatenate([table, link_table])
    n_no_edge = len(labels)
    by_rule = {r: lodo(table, paper_ds, order, r) for r in RULES}
    res = by_rule[RULE]
    best = choose(table, paper_ds, RULE)
    out["search"] = {
        "knobs": list(KNOBS) + list(LINK_KNOBS), "grid": grid, "link_grid": None if smoke else LINK_GRID,
        "subcols": subcols, "configs": len(labels), "rule": RULE,
        "lodo": {d: {"chosen": labels[r["chosen_row"]], "accuracy": r["accuracy"],
                     "paper": out["paper"]["per_dataset"][d]} for d, r in res["per_dataset"].items()},
        "lodo_mean": res["mean"], "lodo_min": res["min"],
        "lodo_by_rule": {r: {"mean": v["mean"], "min": v["min"],
                             "per_dataset": {d: x["accuracy"] for d, x in v["per_dataset"].items()}}
                         for r, v in by_rule.items()},
        "all_datasets_choice": labels[best], "all_datasets_choice_in_sample": dict(zip(order, table[best].tolist())),
        "all_datasets_choice_in_sample_mean": float(table[best].mean()),
    }
    # the edge cue, an ablation (issue 13, home): the edge grid's candidates joined to the table, the same rule,
    # held out. Its held-out mean fell below the table's (0.900 vs 0.920: the cue helps home in-sample only, and
    # its extra candidates are overfit when another dataset is held out), so it does not choose the default
    edge_labels, edge_table = search_table(rgb, dataclasses.replace(base, edge_stride=EDGE_STRIDE),
                                           SMOKE_EDGE if smoke else EDGE_GRID, subcols, accs, per_dataset)
    e_labels, e_table = labels + edge_labels, np.concatenate([table, edge_table])
    le = lodo(e_table, paper_ds, order, RULE)
    e_best = choose(e_table, paper_ds, RULE)
    out["edge_ablation"] = {
        "knobs": list(EDGE_KNOBS), "edge_stride": EDGE_STRIDE, "grid": SMOKE_EDGE if smoke else EDGE_GRID,
        "subcols": subcols, "edge_configs": len(edge_labels), "configs_with_edge": len(e_labels),
        "lodo_mean_with_edge": le["mean"], "lodo_min_with_edge": le["min"],
        "lodo_with_edge": {d: x["accuracy"] for d, x in le["per_dataset"].items()},
        "lodo_chosen_with_edge": {d: e_labels[x["chosen_row"]] for d, x in le["per_dataset"].items()},
        "lodo_mean_without": res["mean"], "lodo_without": {d: x["accuracy"] for d, x in res["per_dataset"].items()},
        "all_datasets_choice_with_edge": e_labels[e_best],
        "all_datasets_choice_with_edge_in_sample": dict(zip(order, e_table[e_best].tolist())),
        "all_datasets_choice_with_edge_in_sample_mean": float(e_table[e_best].mean()),
        "edge_grid_best_in_sample": dict(zip(order, edge_table[int(np.argmax(edge_table.mean(1)))].tolist())),
        "edge_grid_best_home_in_sample": float(edge_table[:, order.index("home")].max())
        if "home" in order else None}
    # the same protocol without the link grid (GRID alone, link knobs off): what the link knobs bring, held out
    if n_main < n_no_edge:
        l0 = lodo(table[:n_main], paper_ds, order, RULE)  # GRID alone
        out["search"]["no_link_lodo_mean"] = l0["mean"]
        out["search"]["no_link_lodo"] = {d: x["accuracy"] for d, x in l0["per_dataset"].items()}
    # the same protocol without the added link_gate value (the previous candidates): what it brings, held out
    gate_new = np.array([np.isclose(lb["link_gate"], GATE_ADDED) for lb in labels])
    if gate_new.any():
        lg = lodo(table[~gate_new], paper_ds, order, RULE)
        out["search"]["gate2_lodo_mean"] = lg["mean"]
        out["search"]["gate2_lodo"] = {d: x["accuracy"] for d, x in lg["per_dataset"].items()}
    # ties in each fold: the candidates whose choosing score equals the chosen one's (np.argmax keeps the first
    # listed), and the range of their held-out scores (how much of a held-out figure the tie-break decides)
    out["search"]["fold_ties"] = fold_ties(table, paper_ds, order, res)
    # the same protocol at the paper's cells only (subcols = 1): what the sub-columns bring, held out
    one = np.array([lb["subcols"] == 1 for lb in labels])
    if one.any():
        l1 = lodo(table[one], paper_ds, order, RULE)
        out["search"]["subcols1_lodo_mean"] = l1["mean"]
        out["search"]["subcols1_lodo"] = {d: x["accuracy"] for d, x in l1["per_dataset"].items()}
    if not smoke:
        _, table_nc = search_table(rgb, dataclasses.replace(base, connect=False), grid, subcols, accs, per_dataset)
        nc = lodo(table_nc, paper_ds, order, RULE)
        out["search"]["no_connect_lodo_mean"] = nc["mean"]
        out["search"]["no_connect_lodo"] = {d: x["accuracy"] for d, x in nc["per_dataset"].items()}
    # texture ablation: a small grid with and without the texture knobs (gradient energy per cell vs the sample,
    # gradient-energy jump on growing links), both chosen by the same rule, held out
    if not smoke:
        tex_base = dataclasses.replace(base, texture=True)
        _, t_without = search_table(rgb, tex_base, TEXTURE_BASE, SUBCOLS, accs, per_dataset)
        _, t_with = search_table(rgb, tex_base, {**TEXTURE_BASE, **TEXTURE_KNOBS}, SUBCOLS, accs, per_dataset)
        lw, lt = lodo(t_without, paper_ds, order, RULE), lodo(t_with, paper_ds, order, RULE)
        out["texture_ablation"] = {
            "grid": TEXTURE_BASE, "texture_knobs": TEXTURE_KNOBS, "subcols": SUBCOLS,
            "lodo_mean_without": lw["mean"], "lodo_mean_with": lt["mean"],
            "lodo_without": {d: x["accuracy"] for d, x in lw["per_dataset"].items()},
            "lodo_with": {d: x["accuracy"] for d, x in lt["per_dataset"].items()},
            "in_sample_best_mean_without": float(t_without.mean(1).max()),
            "in_sample_best_mean_with": float(t_with.mean(1).max())}
    chosen = default  # the shipped default must be the rule's all-six choice, with the link guard searched
    shipped = {"subcols": chosen.subcols, "edge_stride": chosen.edge_stride,
               **{k: float(np.asarray(getattr(chosen, k))) for k in KNOBS + LINK_KNOBS + EDGE_KNOBS}}
    # (the edge knobs of the shipped default are off, as in every candidate of the table)
    guard_ok = chosen.texture and all(np.isclose(float(np.asarray(getattr(chosen, k))), v)
                                      for k, v in LINK_GUARD.items() if k != "texture")
    out["default_is_all_datasets_choice"] = bool(guard_ok and all(np.isclose(shipped[k], labels[best][k])
                                                                  for k in shipped))
    out["headline"] = {"pcam_lodo_mean_cell_accuracy": res["mean"], "pcam_lodo_min_dataset": res["min"],
                       "paper_cells_lodo_mean": out["search"].get("subcols1_lodo_mean"),
                       "subcolumns_mean_in_sample": out["subcolumns"]["mean_in_sample"],
                       "paper_mean_cell_accuracy": out["paper"]["mean"],
                       "default_mean_in_sample": out["default"]["mean_in_sample"]}

    if not (args.no_synth or smoke):
        syn = synth_corridors()
        srgb = np.stack([s[1] for s in syn])
        st = [s[2] for s in syn]
        names = [s[0] for s in syn]
        out["synthetic"] = {n: dict(zip(names, accs(fm_of(c, rgb=srgb), st).tolist()))
                            for n, c in (("default", default), ("fixed_sample", pcam.PcamConfig.fixed_sample()),
                                         ("paper", paper))}
    corridor = sorted(Path(args.data, "mono", "corridor").glob("*.jpg"), key=lambda p: int(p.stem))
    if corridor:
        from _results import RESULTS, RESULTS_ENV

        out_dir = Path(args.out) if args.out else Path(os.environ.get(RESULTS_ENV) or RESULTS) / "pcam_accuracy"
        sub = pcam.PcamConfig.subcolumns()
        methods = {"subcolumns": sub} if smoke else {"default": default, "subcolumns": sub, "paper": paper}
        out["mono_corridor"] = mono_check(corridor[:4] if smoke else corridor, methods, out_dir, 2 if smoke else 4)
        out["mono_corridor"]["overlays"] = str(out_dir)
    out["seconds"] = time.time() - t0
    write("pcam_accuracy", out)

    prev = out.get("previous_default", {"per_dataset_in_sample": {d: float("nan") for d in order},
                                        "mean_in_sample": float("nan")})
    tg, nl = out["texture_guarded"], out["search"].get("no_link_lodo", {d: float("nan") for d in order})
    print(f"{'dataset':<14} {'paper':>6} {'cells(in)':>9} {'guarded(in)':>11} {'(LODO)':>6} {'default(in)':>11} "
          f"{'LODO':>6}  chosen when held out")
    for d in order:
        r = out["search"]["lodo"][d]
        print(f"{d:<14} {out['paper']['per_dataset'][d]:6.3f} {prev['per_dataset_in_sample'][d]:9.3f} "
              f"{tg['per_dataset_in_sample'][d]:11.3f} {nl[d]:6.3f} "
              f"{out['default']['per_dataset_in_sample'][d]:11.3f} {r['accuracy']:6.3f}  {r['chosen']}")
    print(f"{'mean':<14} {out['paper']['mean']:6.3f} {prev['mean_in_sample']:9.3f} {tg['mean_in_sample']:11.3f} "
          f"{out['search'].get('no_link_lodo_mean', float('nan')):6.3f} {out['default']['mean_in_sample']:11.3f} "
          f"{res['mean']:6.3f}")
    print("(cells: PcamConfig.paper_cells(); guarded: PcamConfig.texture_guarded(), the default before the link "
          "knobs, its LODO the same rule over GRID alone; default: PcamConfig())")
    print("LODO by rule:", {r: round(v["mean"], 3) for r, v in by_rule.items()},
          "| no connectivity:", round(out["search"].get("no_connect_lodo_mean", float("nan")), 3),
          "| paper's cells only (subcols 1):", round(out["search"].get("subcols1_lodo_mean", float("nan")), 3),
          "| without the link grid:", round(out["search"].get("no_link_lodo_mean", float("nan")), 3))
    ea = out["edge_ablation"]
    print(f"edge ablation (LODO, the edge grid's {ea['edge_configs']} candidates joined): with "
          f"{ea['lodo_mean_with_edge']:.3f} {ea['lodo_with_edge']}, without {ea['lodo_mean_without']:.3f}; "
          f"all-six choice with them in-sample {ea['all_datasets_choice_with_edge_in_sample_mean']:.3f} "
          f"(home {ea['all_datasets_choice_with_edge_in_sample'].get('home', float('nan')):.3f})")
    lg, g2 = out["link_gated"], out["search"].get("gate2_lodo_mean", float("nan"))
    print(f"previous default PcamConfig.link_gated() (link_gate 2), in-sample: "
          f"{ {d: round(lg['per_dataset_in_sample'][d], 3) for d in order} } mean {lg['mean_in_sample']:.3f}; the "
          f"protocol without link_gate {GATE_ADDED}, held out: {g2:.3f}")
    print("ties per fold (rows tied with the chosen one; held-out range):",
          {d: (v["tied_rows"], round(v["held_out_min"], 3), round(v["held_out_max"], 3))
           for d, v in out["search"]["fold_ties"].items()})
    if "texture_ablation" in out:
        ta = out["texture_ablation"]
        print(f"texture ablation (small grid, LODO): without {ta['lodo_mean_without']:.3f}, "
              f"with {ta['lodo_mean_with']:.3f}")
    if "mono_corridor" in out:
        print("mono corridor:", {k: v for k, v in out["mono_corridor"].items() if k != "overlays"})
    print(f"paper, threshold chosen LODO: mean {pl['mean']:.3f}")
    print(f"all-datasets choice ({RULE}): {labels[best]}; "
          f"the shipped PcamConfig() is it: {out['default_is_all_datasets_choice']}")
    if "synthetic" in out:
        print("synthetic (apart):", out["synthetic"])
    failed = []
    every = [*table.ravel(), *edge_table.ravel(), *out["default"]["per_frame"], *paper_acc]
    if "mono_corridor" in out and not all(0.0 <= v["bottom_centre_floor_fraction"] <= 1.0
                                          for v in out["mono_corridor"].values() if isinstance(v, dict)):
        failed.append("a corridor fraction outside [0, 1]")
    if not all(0.0 <= a <= 1.0 for a in every):
        failed.append("an accuracy outside [0, 1]")
    if not smoke and not out["default_is_all_datasets_choice"]:
        failed.append("the shipped PcamConfig() is not the rule's all-datasets choice")
    for f in failed:
        print("CHECK FAILED:", f, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
