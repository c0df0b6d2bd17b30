"""``floorjax segment INPUT``: learned colour floor segmentation of one RGB-D frame (seed 001).

INPUT is an organized RGB-D frame: an organized ``.pcd`` (x y z rgb/rgba), a PCL tiff pair (either
``*_rgb.tiff`` or ``*_depth.tiff``), a synthetic folder (``meta.json``, ``--frame``), a TUM RGB-D folder
(``rgb.txt``, ``--frame``) or a ROS 1 / ROS 2 bag (``--frame`` of its associated colour/depth pairs;
``--rgb-topic --depth-topic --info-topic``, default the bag's topics of those types); or
``--rgb --depth --intrinsics``.

Depth teaches the model, the plane and the ROI but never labels a pixel itself: the floor plane and the walls
come from RANSAC (:mod:`floorjax.depth.planes`), the floor pixels seen by depth teach the colour model, and the mask is
the colour model's labels inside the ROI. The reported precision / recall / F / IoU compare that mask with the
floor labelled by depth (points on the floor plane, :func:`floorjax.depth.planes.floor_mask`) on the pixels that have
depth: the paper's protocol, so they measure the colour model.
"""

from __future__ import annotations

import numpy as np

from floorjax.cli._common import add_bag_arguments

NAME = "segment"
HELP = "learned colour floor segmentation of an RGB-D frame (Gaussian colour models, Mahalanobis labels, ROI, map)"



def add_input_arguments(p) -> None:
    """INPUT arguments shared with ``floorjax sweep``."""
    p.add_argument("--rgb", default=None, help="colour image (with --depth and --intrinsics)")
    p.add_argument("--depth", default=None, help="16-bit depth image (with --rgb and --intrinsics)")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels")
    p.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001)")
    p.add_argument("--frame", type=int, default=0, help="frame index in a synthetic / TUM folder or a bag (default 0)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")


def add_arguments(p) -> None:
    p.add_argument("input", nargs="?", default=None,
                   help="organized .pcd, PCL *_rgb.tiff / *_depth.tiff, synthetic (meta.json) or TUM folder, ROS bag")
    add_input_arguments(p)
    add_bag_arguments(p)
    p.add_argument("--space", choices=("rgb", "hsv", "lab"), default="lab", help="colour space (default lab)")
    p.add_argument("--threshold", type=float, default=None,
                   help="Mahalanobis threshold (default: the library's per-space default, "
                        "floorjax.colour.segment.DEFAULT_THRESHOLDS: rgb 4.5, hsv 7.75, lab 3.5)")
    p.add_argument("--k", type=int, default=3, help="k-means clusters of floor colour (default 3)")
    p.add_argument("--obstacle-k", type=int, default=3,
                   help="clusters of the obstacle colour model taught by depth, 0 = off (default 3)")
    p.add_argument("--min-mass", type=float, default=0.1,
                   help="Gaussians under this fraction of the floor model's mass do not label (default 0.1)")
    p.add_argument("--ratio-smooth", type=int, default=None,
                   help="floor vs obstacle colour decided over a (2 N + 1)^2 window, 0 = per pixel "
                        "(default: SegmentConfig's, 2)")
    p.add_argument("--no-roi", action="store_true", help="label the whole image (no horizon / wall ROI)")
    p.add_argument("--mask", default=None, help="write the floor mask PNG (255 floor, 0 otherwise)")
    p.add_argument("--map", default=None, help="write the top-down floor map PNG (white floor, black seen, grey unknown)")
    p.add_argument("--resolution", type=float, default=0.05, help="map resolution in metres (default 0.05)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def load_frame(input_path, args):
    """``(RGBDFrame, source)`` from INPUT or ``--rgb/--depth/--intrinsics`` (host side; ValueError on bad input)."""
    from floorjax.cli._common import load_rgbd_args

    return load_rgbd_args(input_path, args)


def make_config(args, space: str | None = None):
    """The :class:`floorjax.colour.segment.SegmentConfig` from the CLI options (validated)."""
    from floorjax.colour import segment as S
    from floorjax.colour.floormap import FloorMapConfig

    if args.k < 1:
        raise ValueError(f"--k: expected >= 1, got {args.k}")
    if args.obstacle_k < 0:
        raise ValueError(f"--obstacle-k: expected >= 0, got {args.obstacle_k}")
    if not 0.0 <= args.min_mass < 1.0:
        raise ValueError(f"--min-mass: expected a fraction in [0, 1), got {args.min_mass}")
    res = getattr(args, "resolution", 0.05)
    if not res > 0:
        raise ValueError(f"--resolution: expected a positive number of metres, got {res}")
    sp = space or args.space
    th = getattr(args, "threshold", None)
    rs = getattr(args, "ratio_smooth", None)
    if rs is not None and rs < 0:
        raise ValueError(f"--ratio-smooth: expected >= 0, got {rs}")
    extra = {} if rs is None else {"ratio_smooth": rs}
    cfg = S.SegmentConfig(
        space=sp, k=args.k, obstacle_k=args.obstacle_k, min_mass_fraction=args.min_mass,
        use_roi=not getattr(args, "no_roi", False),
        threshold=S.DEFAULT_THRESHOLDS[sp] if th is None else th,
        # 20 m forward, 16 m across, whatever the resolution (ground frame: x forward, y left)
        map=FloorMapConfig(rows=int(round(16.0 / res)), cols=int(round(20.0 / res)), resolution=res,
                           x_min=0.0, y_min=-8.0),
        **extra,
    )
    return S.validate(cfg)


def segment_one(frame, cfg, seed: int):
    """Planes, segmentation and depth-labelled reference of one frame (all jitted)."""
    import jax

    from floorjax.colour import segment as S
    from floorjax.depth import planes as P

    k_planes, k_seg = jax.random.split(jax.random.key(seed))
    fp = jax.jit(P.detect_planes)(k_planes, frame)
    seg = jax.jit(S.segment_frame)(k_seg, frame, fp.floor, fp.walls, cfg, floor_ok=fp.floor_ok)
    truth = P.floor_mask(frame.depth, frame.intrinsics, fp.floor) & fp.floor_ok
    return fp, seg, truth


def map_image(fmap) -> np.ndarray:
    """Top-down map as an 8-bit image, forward up and left on the left: floor 255, seen-but-not-floor 0, unknown
    128 (the grid is ``[iy, ix]`` in the ground frame, x forward, y left)."""
    occ = np.asarray(fmap.occupancy().grid)
    img = np.full(occ.shape, 128, np.uint8)
    img[occ == 0] = 255
    img[occ == 1] = 0
    return img.T[::-1, ::-1]


def run(args) -> int:
    import jax.numpy as jnp

    from floorjax.cli._common import atomic_write_image, emit_json
    from floorjax.colour import segment as S
    from floorjax.colour.floormap import floor_reach
    from floorjax.depth import planes as P

    frame, source = load_frame(args.input, args)
    cfg = make_config(args)
    fp, seg, truth = segment_one(frame, cfg, args.seed)
    sc = S.evaluate(seg.labels, truth, frame.depth)
    if args.mask:
        atomic_write_image(args.mask, np.where(np.asarray(seg.labels), 255, 0).astype(np.uint8))
    if args.map:
        atomic_write_image(args.map, map_image(seg.map))
    g = seg.gaussians
    use = np.asarray(S.G.usable(g, cfg.min_mass_fraction))
    gaussians = [{"mean": np.asarray(g.mean[i]).tolist(), "cov": np.asarray(g.cov[i]).tolist(),
                  "mass": float(g.mass[i]), "used": bool(use[i])}
                 for i in range(g.capacity) if bool(g.valid[i])]
    status = int(seg.status)
    out = {
        "input": str(args.input) if args.input else args.rgb, "source": source, "space": cfg.space,
        "threshold": float(cfg.threshold), "k": cfg.k, "ratio_smooth": cfg.ratio_smooth,
        "floor_plane": np.asarray(fp.floor.coefficients()).tolist(), "floor_found": bool(fp.floor_ok),
        "walls": int(seg.roi.num_walls), "gaussians": gaussians, "floor_pixels": int(seg.num_train),
        "labelled_pixels": int(jnp.sum(seg.labels)), "reference_pixels": int(jnp.sum(truth)),
        "precision": float(sc.precision), "recall": float(sc.recall), "f": float(sc.f), "iou": float(sc.iou),
        "map_max_range_m": float(seg.map.max_floor_range),
        "depth_max_floor_range_m": float(floor_reach(frame.intrinsics, fp.floor, truth)),
        "status": status,
        # every flag of the segment stage (a new one cannot be left out), FEW_POINTS under its historical name
        "flags": [{"FEW_POINTS": "few_floor_pixels"}.get(n, n.lower()) for n in S.STATUS.names(status)],
        "planes_status": P.STATUS.to_json(fp.status),  # the floor plane's stage: NO_FLOOR, UP_ASSUMED
    }
    if args.mask:
        out["mask"] = args.mask
    if args.map:
        out["map"] = args.map
    if args.json:
        emit_json(out)
    else:
        print(f"{out['input']} ({source}): space {cfg.space} th {out['threshold']:g}  floor plane "
              f"{np.round(out['floor_plane'], 3).tolist()}  walls {out['walls']}  floor pixels {out['floor_pixels']}")
        print(f"  precision {out['precision']:.3f} recall {out['recall']:.3f} F {out['f']:.3f} IoU {out['iou']:.3f}"
              f"  map reaches {out['map_max_range_m']:.1f} m (depth floor {out['depth_max_floor_range_m']:.1f} m)"
              + (f"  flags {out['flags']}" if out["flags"] else ""))
    return 0
