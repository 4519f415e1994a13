"""`dapuzzo measure` end to end on a small session folder (exact plane, validation triplet at half size)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dapuzzo_nb.acquisition.session import save_roi, save_seeds, write_image
from dapuzzo_nb.camera import write_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.surface import read_point_cloud
from dapuzzo_nb.synth import rig
from tests.test_matching_dense import NORMAL, P0, _plane_images


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("plane_session")
    cams = rig("validation-triplet", scale=0.5)
    write_calibration(d / "calibration.toml", cams)
    for c, img in zip(cams, _plane_images(cams)):
        write_image(d, c.name, 0, img)
    return d


def test_measure_automatic(session_dir, tmp_path, capsys):
    out = tmp_path / "cloud.ply"
    js = tmp_path / "stats.json"
    mesh = tmp_path / "mesh.obj"
    rc = main(
        [
            "measure",
            str(session_dir),
            "--step",
            "3",
            "--out",
            str(out),
            "--json",
            str(js),
            "--mesh",
            str(mesh),
            "--quiet",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    cloud = read_point_cloud(out)
    d = (cloud.xyz - P0) @ NORMAL
    assert len(cloud) > 3000 and np.abs(d).mean() < 0.1 and np.isfinite(cloud.xyz).all()
    stats = json.loads(js.read_text())
    assert (
        stats["template"] == "centre" and stats["search"] == ["left", "right"] and stats["matched_points"] == len(cloud)
    )
    assert stats["pixel_shift_px"] == 3 and stats["seeds"]["mode"] == "automatic" and stats["roi_coverage"] > 0.9
    assert "table_6.1" in stats and "points" in captured.out.lower() and mesh.exists()


def test_measure_session_files_and_errors(session_dir, tmp_path, capsys):
    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    save_roi(s / "roi.json", "centre", [[100, 80], [220, 80], [220, 160], [100, 160]])
    save_seeds(s / "seeds.json", "centre", {"centre": np.array([[160.0, 120.0]])}, mode="semi-automatic")
    js = tmp_path / "st.json"
    assert main(["measure", str(s), "--step", "4", "--json", str(js), "--quiet"]) == 0
    st = json.loads(js.read_text())
    assert st["seeds"]["mode"] == "semi-automatic" and st["seeds"]["given"] == 1
    assert (s / "measure" / "frame_000000.ply").exists()
    n_roi = sum(st["node_status"].values())
    assert n_roi == pytest.approx((120 / 4) * (80 / 4), rel=0.1)
    capsys.readouterr()
    # a missing frame, an unknown template, a seed outside the image: one line, exit 2
    assert main(["measure", str(s), "--frame", "7", "--quiet"]) == 2
    assert "frame 7 not found" in capsys.readouterr().err
    assert main(["measure", str(s), "--template", "nobody", "--quiet"]) == 2
    assert "nobody" in capsys.readouterr().err
    save_seeds(s / "bad_seeds.json", "centre", {"centre": np.array([[1000.0, 120.0]])})
    assert main(["measure", str(s), "--seeds", str(s / "bad_seeds.json"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "outside the image" in err and "Traceback" not in err


def test_measure_without_calibration(session_dir, tmp_path, capsys):
    s = tmp_path / "u"
    shutil.copytree(session_dir, s)
    (s / "calibration.toml").unlink()
    save_roi(s / "roi.json", "centre", [[100, 80], [220, 80], [220, 160], [100, 160]])
    out = tmp_path / "m.ply"
    assert main(["measure", str(s), "--step", "4", "--out", str(out), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err.count("unconstrained") == 1
    import pandas as pd

    df = pd.read_csv(out.with_suffix(".csv"))
    assert len(df) > 400 and {"u_centre", "v_centre", "u_left", "u_right", "status_left"} <= set(df.columns)


@pytest.mark.parametrize("block_rows", [None, 50])
def test_partial_results_written_as_it_goes(session_dir, tmp_path, monkeypatch, block_rows):
    from dapuzzo_nb.fileio import read_chunk_log
    from dapuzzo_nb.matching import lsm_core as K
    from dapuzzo_nb.pipeline import measure_session
    from dapuzzo_nb.pipeline.measure import PartialMatches

    if block_rows:  # a flush in many chunks, written from the arrays' memory: the same rows
        monkeypatch.setattr(PartialMatches, "BLOCK_ROWS", block_rows)

    part = tmp_path / "cloud.ply.partial"
    sizes = []

    def cb(fraction, grid):
        sizes.append(part.stat().st_size if part.exists() else 0)

    m = measure_session(
        session_dir, step=3, seeds="auto", roi="auto", callback=cb, partial_path=part, partial_flush_s=0.0
    )
    assert len(sizes) >= 2 and sizes[-1] > sizes[0] >= 0
    header, rows = read_chunk_log(part)
    assert header["template"] == "centre" and header["search"] == ["left", "right"]
    # every matched grid node (before the filters) with its depth and LSM output in both search images
    g = m.dense.grid
    assert len(rows) >= m.dense.n_points and len(rows) <= 1.2 * m.dense.n_points
    nodes = rows[:, 0].astype(int)
    assert len(np.unique(nodes)) == len(nodes)
    kept = g.matched.ravel()[nodes]
    out = rows[:, 2:].reshape(len(rows), 2, K.N_OUT)
    assert np.allclose(out[kept], g.out.reshape(-1, 2, K.N_OUT)[nodes[kept]], equal_nan=True)
    # without the grid's per-node results (what the CLI does before the intersection): the same cloud and statuses
    lean = measure_session(session_dir, step=3, seeds="auto", roi="auto", grid_results=False)
    assert lean.dense.grid.out.shape == (*g.status.shape, 2, 0) and lean.dense.grid.out.nbytes == 0
    np.testing.assert_array_equal(lean.dense.grid.status, g.status)
    np.testing.assert_array_equal(lean.cloud.xyz, m.cloud.xyz)
    np.testing.assert_array_equal(lean.dense.multi.points, m.dense.multi.points)


def test_measure_progress_moves_with_the_stages(session_dir, tmp_path, capsys, monkeypatch):
    import sys

    import dapuzzo_nb.progress as P

    monkeypatch.setitem(sys.modules, "papermill", object())  # plain progress lines on stderr
    init = P._TextProgress.__init__
    monkeypatch.setattr(
        P._TextProgress, "__init__", lambda self, it, total, desc, every_s: init(self, it, total, desc, 0)
    )
    assert main(["measure", str(session_dir), "--step", "2", "--out", str(tmp_path / "c.ply")]) == 0
    lines = [ln.split(":") for ln in capsys.readouterr().err.splitlines() if ln.startswith("measure:")]
    stages = [p[1].strip() for p in lines]
    done = [int(p[2].split("/")[0]) for p in lines]
    # every stage shows, in the order of the work, and the bar only moves forward to 100 %
    order = ["images", "seeds", "growing", "filters", "intersection", "writing"]
    firsts = [stages.index(s) for s in order]
    assert firsts == sorted(firsts), stages
    assert done == sorted(done) and done[-1] == 100
    assert 0 < done[stages.index("seeds")] < 15  # not at 0 % while the seeds are matched
    growing = {d for s, d in zip(stages, done) if s == "growing"}
    assert len(growing) >= 3  # it moves while the growing runs


def test_cli_writes_exactly_the_library_result(session_dir, tmp_path):
    """The CLI (lazy parser, partial-results log, writing) changes nothing: its PLY and VTP are byte for byte the
    files ``write_point_cloud`` makes of ``measure_session``'s cloud with the same options."""
    from dapuzzo_nb.pipeline import measure_session
    from dapuzzo_nb.surface import write_point_cloud

    out = tmp_path / "cli.ply"
    assert main(["measure", str(session_dir), "--step", "3", "--out", str(out), "--quiet"]) == 0
    m = measure_session(session_dir, step=3)
    write_point_cloud(tmp_path / "lib.ply", m.cloud)
    write_point_cloud(tmp_path / "lib.vtp", m.cloud)
    assert len(m.cloud) > 3000
    assert out.read_bytes() == (tmp_path / "lib.ply").read_bytes()
    assert out.with_suffix(".vtp").read_bytes() == (tmp_path / "lib.vtp").read_bytes()
    back = read_point_cloud(out.with_suffix(".vtp"))
    np.testing.assert_array_equal(back.xyz, m.cloud.xyz)


def test_measure_process_never_imports_pandas(session_dir, tmp_path):
    # the whole command, the table 6.1 summary included: pandas' import was 0.3 s of the process and 80 MB
    import subprocess
    import sys

    argv = ["measure", str(session_dir), "--step", "3", "--out", str(tmp_path / "c.ply"), "--quiet"]
    code = f"import sys; from dapuzzo_nb.cli.main import main; rc = main({argv!r}); print(rc, 'pandas' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.splitlines()[-1] == "0 False", r.stdout + r.stderr
    assert "σ̄<1.5" in r.stdout and (tmp_path / "c.ply").exists()
