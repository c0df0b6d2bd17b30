"""``floorjax sweep --stage localize`` over real CARMEN logs (motion noise x sigma here) into one tidy table;
the rate metrics (within_0_5m, lost, false_confidence) checked against their rules on the table's own position
errors and spreads. A few scans of two logs, 32-64 particles: seconds of compute."""

from __future__ import annotations

import json

import numpy as np

from floorjax import sweep
from floorjax.sweep import stages


def _by(table, metric):
    return {(r[0], r[1]): r[-1] for r in table.where(metric=metric).rows}


def test_cli_localize_sweep_over_two_logs(shared_data, tmp_path, capsys):
    from floorjax.cli import main

    logs = [str(shared_data / "carmen" / f"{n}-corrected.log.gz") for n in ("intel", "aces")]
    out = tmp_path / "loc.csv"
    # one static group (one compilation per log's map): motion noise x sigma at 32 particles
    argv = ["sweep", "--stage", "localize", *logs, "--localize-steps", "6", "--particles", "32",
            "--grid", "pf.predict_noise=0.03/0.03/0.0175,0.1/0.1/0.05", "--grid", "pf.sigma=0.05,0.2",
            "--out", str(out), "--json", "--no-progress"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["configs"] == 4 and summary["frames"] == 12 and summary["rows"] == 4 * 12 * 8
    table = sweep.Table.read_csv(out)
    assert table.columns == ("config", "frame", "pf.predict_noise", "pf.sigma", "metric", "value")
    assert set(table.unique("metric")) == set(stages.LOCALIZE_METRICS)
    assert table.unique("frame")[:2] == ["intel:00000", "intel:00001"] and "aces:00005" in table.unique("frame")
    # one table per log beside it, each with its fingerprint (resumable on its own)
    for n in ("intel", "aces"):
        assert (tmp_path / f"loc-{n}.csv").is_file() and (tmp_path / f".loc-{n}.csv.sweep.json").is_file()
    pos, spread = _by(table, "position_error"), _by(table, "spread")
    within, lost, fc = _by(table, "within_0_5m"), _by(table, "lost"), _by(table, "false_confidence")
    for k, e in pos.items():
        assert within[k] == float(e < stages.WITHIN_M)
        assert lost[k] == float(e > stages.LOST_M)
        assert fc[k] == float(spread[k] < stages.CONFIDENT_SPREAD_M and not e < stages.WITHIN_M)
    # the filter starts at the true pose of scan 0: the first estimates are close
    assert np.mean([within[(ci, "intel:00000")] for ci in range(4)]) == 1.0
    # resuming the finished sweep computes nothing and changes nothing
    before = out.read_bytes()
    assert main(argv + ["--resume"]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["stats"]["chunks_computed"] == 0 and out.read_bytes() == before


def test_rate_metrics_are_nan_without_truth():
    import jax
    import jax.numpy as jnp

    from floorjax.core.occupancy import OccupancyMap
    from floorjax.localize.distance_field import DistanceField

    m = np.zeros((20, 20), np.int8)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 1
    field = DistanceField.from_map(OccupancyMap(jnp.asarray(m), 0.1, (0.0, 0.0, 0.0)))
    cfg = stages.localize_config(field, num_particles=16, start=(1.0, 1.0, 0.0))
    frame = {k: jnp.asarray(v) for k, v in stages.localize_frame(np.zeros(3), np.zeros((4, 2)),
                                                                   np.ones(4, bool)).items()}
    _, mets = jax.jit(lambda s, f: stages._loc_step(s, f, cfg))(stages._loc_init(cfg), frame)
    for k in ("within_0_5m", "lost", "false_confidence", "position_error"):
        assert np.isnan(float(mets[k])), k
