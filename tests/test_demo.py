"""``floorjax demo``: the whole report on synthetic data (quick sizes), and a failing section's reporting.

The synthetic run is the demo itself, end to end: every section must run, write its figures and record numbers
that are checked against the renderer's exact truth (plane error, PCAM and colour accuracy, tracking error,
calibration error). Thresholds are loose bounds on what a working method gives on these scenes, far from what a
broken one gives (a random PCAM map is ~50 % accurate, a wrong plane is degrees off, a lost filter metres).
"""

from __future__ import annotations

import argparse
import math
import re

import numpy as np
import pytest

from floorjax.cli import cmd_demo
from floorjax.demo import run as demo

#: the quick run's demo Context (recorded by the fixture), to score trivial answers on its frames
_CONTEXTS: list = []


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    made = _CONTEXTS
    made.clear()

    class Recorded(demo.Context):  # the run's context, to score trivial answers on the same frames
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(demo, "Context", Recorded)
        path, failed, summary = demo.run_demo(out, None, seed=0, quick=True)
    assert len(made) == 1
    return out, path, failed, summary


def _trivial_scores(ctx):
    """What an answer that ignores the image scores on the demo's approach frames (numpy, from the renderer's exact
    floor): PCAM cell accuracy (every approach frame) of the better of all-floor / all-not-floor (cells as the demo scores them: floor when
    at least half the pixels are), and the colour F of all-floor on every pixel (precision = floor fraction)."""
    from floorjax.demo.sections.pcam import _cell_fraction
    from floorjax.pcam.detector import PcamConfig

    floor = np.asarray(ctx.approach.floor_mask, bool)
    cells = _cell_fraction(floor, PcamConfig()) >= 0.5  # (t, R, C)
    frac_cells = cells.mean(axis=(1, 2))
    pcam = float(np.mean(np.maximum(frac_cells, 1 - frac_cells)))
    n = len(floor)
    p = floor[[0, n // 2, n - 1]].mean(axis=(1, 2))  # the colour section's frames (far, middle, near)
    colour = float(np.mean(2 * p / (1 + p)))
    return pcam, colour


def test_quick_demo_writes_report_with_figures(quick_run):
    out, path, failed, summary = quick_run
    assert failed == []
    text = path.read_text()
    assert path == out / "report.md"
    for title in ("Synthetic RGB-D scenes", "PCAM floor detection", "RANSAC planes", "colour floor segmentation",
                  "localization", "Sweeps", "Calibration", "Summary"):
        assert title.lower() in text.lower(), title
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    names = {r.split("/")[-1] for r in refs}
    for fig in ("synth_frames.png", "pcam_overlay.png", "planes.png", "colour_masks_maps.png", "localization.png",
                "sweeps.png"):
        assert fig in names, fig
    for r in refs:
        p = out / r
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", r
    assert (out / "pcam_sweep.csv").is_file() and (out / "colour_sweep.csv").is_file()
    assert "FAILED" not in text


def test_quick_demo_numbers_are_sane(quick_run):
    _, _, _, s = quick_run
    assert s["planes_floor_error_deg"] < 1.0
    assert s["planes_floor_error_cm"] < 2.0
    # a trivial answer (all floor / none) is the baseline to beat: demand at least half of its error removed
    pcam0, colour0 = _trivial_scores(_CONTEXTS[0])
    print(f"trivial answers: PCAM cell accuracy {pcam0:.3f}, colour F {colour0:.3f}; got PCAM "
          f"{s['pcam_cell_accuracy_synth']:.3f} / text {s['pcam_cell_accuracy_synth_text']:.3f}, "
          f"colour {s['colour_f_synth']:.3f}")
    assert pcam0 + 0.5 * (1 - pcam0) < s["pcam_cell_accuracy_synth"] <= 1.0
    assert s["pcam_truth_floor_cells_nearest"] < 0.9  # the box is in the nearest frame's grid
    assert pcam0 + 0.5 * (1 - pcam0) < s["pcam_cell_accuracy_synth_text"] <= 1.0
    far, near = s["pcam_text_speed_far_near_mps"]
    assert near < far  # the robot slows down in front of the box
    assert colour0 + 0.5 * (1 - colour0) < s["colour_f_synth"] <= 1.0
    assert s["localize_synth_ate_m"] < 0.3
    assert abs(s["calib_plane_err_height_cm"]) < 2.0 and abs(s["calib_plane_err_pitch_deg"]) < 1.0
    # an all-floor answer scores about the floor-cell fraction (0.74 in the nearest frame here): demand much more
    assert 0.95 < s["sweep_pcam_best"]["cell_accuracy"] <= 1.0
    assert s["sweep_pcam_items_per_s"] > 0 and math.isfinite(s["sweep_colour_items_per_s"])


def test_failing_section_is_reported_and_exit_code_is_one(tmp_path, monkeypatch, capsys):
    def boom(rep, ctx):
        raise RuntimeError("section exploded on purpose")

    def fine(rep, ctx):
        rep.section("Fine section", "still runs")
        ctx.summary["fine"] = 1.0

    monkeypatch.setattr(demo, "SECTIONS", [("boom", boom), ("fine", fine)])
    args = argparse.Namespace(out=str(tmp_path), data=None, seed=0, quick=True, json=False)
    assert cmd_demo.run(args) == 1
    text = (tmp_path / "report.md").read_text()
    assert "boom: FAILED" in text and "section exploded on purpose" in text
    assert "Fine section" in text and "| fine | 1 |" in text
    assert "failed sections: boom" in capsys.readouterr().err
