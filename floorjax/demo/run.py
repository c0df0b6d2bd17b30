"""``floorjax demo``: the main job end to end on built-in synthetic data (and on a real data folder when given).

Sections (each measured, each a figure): synthetic RGB-D scenes with exact ground truth; PCAM floor detection
with obstacle-avoidance commands; RANSAC planes and floor/wall classification; learned colour floor segmentation
and the top-down floor map; ground-edge localization with the particle filter; a threshold sweep; and
differentiable calibration. A section that fails is reported as failed in the report (with its error), the other
sections still run, and the command exits non-zero: the report is always written (atomically, last).

The library never names files of a data set: the real-data parts run only when the caller passes ``data_dir``
(the Makefile passes ``../shared/data`` when it exists). Real Kinect frames are halved to 320x240 so that they
share the compiled functions of the synthetic frames (320x240, or 160x120 with ``quick``).
"""

from __future__ import annotations

import time
import traceback
from pathlib import Path

import jax

from floorjax.demo.context import Context, load_real_frames
from floorjax.demo.report import Report
from floorjax.demo.sections.calibration import section_calibrate
from floorjax.demo.sections.colour import section_colour
from floorjax.demo.sections.localize import section_localize
from floorjax.demo.sections.pcam import section_pcam
from floorjax.demo.sections.planes import section_planes
from floorjax.demo.sections.scenes import section_synth
from floorjax.demo.sections.sweeps import section_sweep

SECTIONS = [
    ("synthetic scenes", section_synth),
    ("PCAM", section_pcam),
    ("planes", section_planes),
    ("colour segmentation", section_colour),
    ("localization", section_localize),
    ("sweep", section_sweep),
    ("calibration", section_calibrate),
]


def run_demo(out_dir, data_dir=None, *, seed: int = 0, quick: bool = False) -> tuple[Path, list[str], dict]:
    """Run every section, write ``report.md`` with figures into ``out_dir``.

    Returns ``(report path, names of failed sections, summary numbers)``."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    rep = Report(out, "floorjax demo report")
    ctx = Context(out=out, data_dir=Path(data_dir) if data_dir else None, seed=seed, quick=quick)
    rep.text(f"jax {jax.__version__} on `{jax.devices()[0]}`; seed {seed}{'; quick sizes' if quick else ''}. "
             "Times are wall-clock on this machine (shared, so they vary) and include compilation where said.")
    rep.text("Contents: synthetic scenes with exact truth; PCAM floor detection and avoidance commands (paper 000); "
             "RANSAC planes; learned colour floor segmentation and the floor map (paper 001); ground-edge "
             "localization with the particle filter (paper 002); PCAM and colour sweeps; calibration; the summary "
             "of every measured number at the end.")
    if ctx.data_dir is not None and ctx.data_dir.is_dir():
        ctx.real = load_real_frames(ctx.data_dir)
        rep.text(f"Real frames from `{ctx.data_dir}` (halved to 320x240): {', '.join(n for n, _ in ctx.real) or 'none'}.")
    failed = []
    for name, fn in SECTIONS:
        t0 = time.perf_counter()
        try:
            fn(rep, ctx)
            dt = time.perf_counter() - t0
            rep.text(f"_(section took {dt:.1f} s)_")
            ctx.summary[f"time_{name.replace(' ', '_')}_s"] = round(dt, 1)
        except Exception as e:  # a failed section is reported, the others still run
            failed.append(name)
            rep.section(f"{name}: FAILED", f"```\n{''.join(traceback.format_exception_only(e)).strip()}\n```")
            traceback.print_exc()
    ctx.summary["total_s"] = round(time.perf_counter() - t_start, 1)
    rep.section("Summary")
    rep.table(["measure", "value"], [[k, v] for k, v in ctx.summary.items()])
    if failed:
        rep.text(f"**Failed sections: {', '.join(failed)}**")
    return rep.save(), failed, ctx.summary

