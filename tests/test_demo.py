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

import pytest

from floorjax.cli import cmd_demo
from floorjax.demo import run as demo


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    path, failed, summary = demo.run_demo(out, None, seed=0, quick=True)
    return out, path, failed, summary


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
    assert 0.8 < s["pcam_cell_accuracy_synth"] <= 1.0
    assert s["pcam_truth_floor_cells_nearest"] < 0.9  # the box is in the nearest frame's grid
    assert s["pcam_cell_accuracy_synth_text"] > 0.9
    far, near = s["pcam_text_speed_far_near_mps"]
    assert near < far  # the robot slows down in front of the box
    assert 0.7 < s["colour_f_synth"] <= 1.0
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
