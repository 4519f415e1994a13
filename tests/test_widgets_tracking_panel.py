"""The tracking panel (thin over track_session) and the displacement vectors of fig. 7.7 / 7.23."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.viz.trajectories import displacement_lines, displacements
from dapuzzo_nb.widgets.tracking_panel import TrackingPanel


def test_panel_runs_the_tracking_with_its_options(head_sequence, tmp_path):
    s, cloud = head_sequence
    opts = tmp_path / "opts.json"
    opts.write_text(json.dumps({"frames": "0:2", "cloud": str(cloud), "mode": "frame-to-frame"}))
    panel = TrackingPanel(s, tmp_path / "t.parquet").load(opts)
    ui = panel.widget()  # builds without a kernel
    assert ui.children
    summary = panel.run()
    assert panel.fraction == pytest.approx(1.0)
    r = panel.results().iloc[0]
    assert r.frames == 3 == summary.frames and r.trajectories == summary.trajectories > 100
    counts = T.tracked_rows(panel.table).groupby("frame").size()
    assert r.per_frame == pytest.approx(counts.mean(), abs=0.1)
    assert panel.ends().sum() == summary.trajectories  # every trajectory ends once (end of sequence included)
    assert T.read_metadata(tmp_path / "t.parquet")["parameters"].count("frame-to-frame") == 1
    panel.save(tmp_path / "back.json")
    assert json.loads((tmp_path / "back.json").read_text())["mode"] == "frame-to-frame"
    fig = panel.figure()
    assert fig.axes[0].patches  # bars per frame


def test_panel_refuses_unknown_options(head_sequence, tmp_path):
    s, _ = head_sequence
    with pytest.raises(InputError, match="unknown option"):
        TrackingPanel(s, tmp_path / "t.parquet", speed=3)
    with pytest.raises(InputError, match="preset"):
        TrackingPanel(s, tmp_path / "t.parquet", preset="running")
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    with pytest.raises(InputError, match="bad.json"):
        TrackingPanel(s, tmp_path / "t.parquet").load(bad)


def test_displacement_vectors_are_the_frame_differences():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3)) * 10
    v = rng.normal(size=(50, 3))
    rows = [
        pd.DataFrame({"point_id": np.arange(50), "frame": f, "status": 0, "X": q[:, 0], "Y": q[:, 1], "Z": q[:, 2]})
        for f, q in ((0, p), (1, p + v))
    ]
    table = pd.concat(rows + [rows[1].iloc[:5].assign(frame=2, status=63, X=np.nan, Y=np.nan, Z=np.nan)])
    ids, p0, d = displacements(table, 1)
    assert np.allclose(p0, p[ids]) and np.allclose(d, v[ids])
    lines = displacement_lines(table, 1, exaggeration=3.0)
    seg = lines.points.reshape(-1, 2, 3)
    assert lines.n_cells == 50 and np.allclose(seg[:, 1] - seg[:, 0], 3.0 * v[ids])
    assert np.allclose(lines.point_data["displacement_mm"][::2], np.linalg.norm(v[ids], axis=1))
    assert displacement_lines(table, 2).n_cells == 0  # ended rows carry no vector
    with pytest.raises(InputError):
        displacement_lines(table, 1, exaggeration=0)
