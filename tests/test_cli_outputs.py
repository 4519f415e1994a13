"""Safe outputs of the command line: atomic writes (a full disk leaves the previous file intact), outputs that
are inputs or each other refused, a lock file against a second run, ``--json -`` on stdout, ``--resume``,
and the VTK cloud with every per-point array."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.surface import read_point_cloud
from dapuzzo_nb.surface.cloud import PointCloud
from dapuzzo_nb.surface.io import write_point_cloud
from tests.test_cli_measure import session_dir  # noqa: F401  (module fixture: the plane session)


def _cloud(n, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 3, 3))
    return PointCloud(rng.normal(size=(n, 3)), sigma=rng.random(n), cov=a @ a.transpose(0, 2, 1))


def _run_limited(code: str, limit_bytes: int) -> subprocess.CompletedProcess:
    """Run ``code`` in a Python whose files cannot grow beyond ``limit_bytes`` (a full disk)."""
    pre = f"import resource; resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))\n"
    return subprocess.run(
        [sys.executable, "-c", pre + textwrap.dedent(code)], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize("suffix", [".ply", ".csv", ".vtp"])
def test_full_disk_leaves_the_previous_cloud_intact(tmp_path, suffix):
    path = tmp_path / f"cloud{suffix}"
    write_point_cloud(path, _cloud(3000))
    before = path.read_bytes()
    np.save(tmp_path / "big.npy", np.random.default_rng(1).normal(size=(6000, 3)))
    r = _run_limited(
        f"""
        import numpy as np
        from dapuzzo_nb.surface.cloud import PointCloud
        from dapuzzo_nb.surface.io import write_point_cloud
        write_point_cloud({str(path)!r}, PointCloud(np.load({str(tmp_path / "big.npy")!r})))
        """,
        limit_bytes=len(before) // 3,
    )
    assert r.returncode != 0 and ("File too large" in r.stderr or "EFBIG" in r.stderr or "OSError" in r.stderr)
    assert path.read_bytes() == before  # the old cloud, whole
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left


def test_full_disk_in_the_cli_is_one_line_and_keeps_the_old_json(tmp_path):
    from dapuzzo_nb.compare import apply_transform
    from dapuzzo_nb.compare.analytic import bumpy_ellipsoid_cloud, bumpy_ellipsoid_profiles
    from tests.test_compare_thesis_3nn import T

    write_point_cloud(tmp_path / "cloud.ply", PointCloud(bumpy_ellipsoid_cloud(4000, seed=2)))
    truth, _ = bumpy_ellipsoid_profiles(8, 30)
    ref = apply_transform(np.linalg.inv(T), truth)
    pd.DataFrame(ref, columns=["x", "y", "z"]).to_csv(tmp_path / "ref.csv", index=False)
    js = tmp_path / "out.json"
    js.write_text('{"previous": true}\n' + " " * 4000)
    r = _run_limited(
        f"""
        import sys
        from dapuzzo_nb.cli.main import main
        sys.exit(main(["compare", {str(tmp_path / "cloud.ply")!r}, {str(tmp_path / "ref.csv")!r},
                       "--json", {str(js)!r}, "--quiet"]))
        """,
        limit_bytes=5000,
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "File too large" in r.stderr
    assert js.read_text().startswith('{"previous": true}')


def _one_line_error(capsys, argv, rc=2):
    got = main(argv)
    err = capsys.readouterr().err
    assert got == rc, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_measure_refuses_outputs_that_are_inputs(session_dir, tmp_path, capsys):  # noqa: F811
    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    calib = (s / "calibration.toml").read_bytes()
    base = ["measure", str(s), "--step", "4", "--quiet"]
    err = _one_line_error(capsys, base + ["--json", str(s / "calibration.toml")])
    assert "would overwrite the input" in err and "calibration" in err
    assert (s / "calibration.toml").read_bytes() == calib
    img = s / "images" / "centre" / "000000.png"
    err = _one_line_error(capsys, base + ["--json", str(img)])
    assert "image of camera 'centre'" in err
    err = _one_line_error(capsys, base + ["--mesh", str(tmp_path / "m.obj"), "--json", str(tmp_path / "m.obj")])
    assert "same file" in err
    err = _one_line_error(capsys, base + ["--out", str(tmp_path / "c.ply"), "--json", str(tmp_path / "c.vtp")])
    assert "same file" in err  # the .vtp beside the cloud is an output too
    assert not (tmp_path / "c.ply").exists()


def test_compare_filter_keypoints_refuse_outputs_that_are_inputs(tmp_path, capsys):
    write_point_cloud(tmp_path / "c.ply", _cloud(100))
    pd.DataFrame(np.zeros((10, 3)), columns=["x", "y", "z"]).to_csv(tmp_path / "r.csv", index=False)
    before = (tmp_path / "r.csv").read_bytes()
    cmp = ["compare", str(tmp_path / "c.ply"), str(tmp_path / "r.csv"), "--quiet"]
    err = _one_line_error(capsys, cmp + ["--json", str(tmp_path / "r.csv")])
    assert "would overwrite the input" in err and "reference" in err
    assert (tmp_path / "r.csv").read_bytes() == before
    err = _one_line_error(capsys, cmp + ["--json", str(tmp_path / "o"), "--report", str(tmp_path / "o")])
    assert "same file" in err
    tab = tmp_path / "t.csv"
    pd.DataFrame({"point_id": [0, 0, 0], "frame": [0, 1, 2], "X": [0.0, 1, 2], "Y": 0.0, "Z": 0.0}).to_csv(tab)
    err = _one_line_error(
        capsys, ["filter", str(tab), "--out", str(tmp_path / "f.csv"), "--cuts", str(tmp_path / "f.csv")]
    )
    assert "same file" in err


def test_lock_refuses_a_second_run_on_the_same_output(session_dir, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "cloud.ply"
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "cloud.ply.lock").write_text(str(other.pid))
        err = _one_line_error(capsys, ["measure", str(session_dir), "--step", "4", "--out", str(out), "--quiet"])
        assert f"process {other.pid}" in err and "another dapuzzo run" in err
        assert not out.exists()
    finally:
        other.kill()
        other.wait()
    # the other run is gone: its stale lock is taken over
    assert main(["measure", str(session_dir), "--step", "4", "--out", str(out), "--quiet"]) == 0
    assert out.exists() and not (tmp_path / "cloud.ply.lock").exists()


def test_measure_json_to_stdout_and_the_vtp_keeps_sigma(session_dir, tmp_path, capsys):  # noqa: F811
    import pyvista as pv

    from dapuzzo_nb.viz.pointcloud import cloud_from_polydata, load_cloud

    out = tmp_path / "cloud.ply"
    rc = main(["measure", str(session_dir), "--step", "4", "--out", str(out), "--json", "-", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    stats = json.loads(cap.out)  # stdout: the JSON and nothing else
    assert stats["cloud"] == str(out) and stats["cloud_vtp"] == str(out.with_suffix(".vtp"))
    assert "points written" in cap.err
    assert not (tmp_path / "-").exists()
    ply = read_point_cloud(out)
    poly = pv.read(out.with_suffix(".vtp"))  # any VTK reader: every per-point array is there
    assert poly.n_points == len(ply) and {"sigma", "cov_xx", "cov_zz", "RGB"} <= set(poly.point_data.keys())
    np.testing.assert_allclose(poly.point_data["sigma"], ply.sigma)
    for c in (load_cloud(out.with_suffix(".vtp")), cloud_from_polydata(poly)):
        np.testing.assert_allclose(c.xyz, ply.xyz)
        np.testing.assert_allclose(c.sigma, ply.sigma)
        np.testing.assert_allclose(c.cov, ply.cov)


def test_measure_resume_continues_an_interrupted_run(session_dir, tmp_path, capsys, monkeypatch):  # noqa: F811
    from dapuzzo_nb.fileio import read_chunk_log
    from dapuzzo_nb.pipeline import measure as PM

    base = ["measure", str(session_dir), "--step", "2", "--quiet"]
    full = tmp_path / "full.ply"
    assert main(base + ["--out", str(full), "--json", str(tmp_path / "full.json")]) == 0
    n_full = json.loads((tmp_path / "full.json").read_text())["matched_points"]

    out = tmp_path / "cloud.ply"
    partial = tmp_path / "cloud.ply.partial"
    update = PM.PartialMatches.update

    def interrupted(self, grid, force=False):  # every chunk to the log at once; Ctrl-C after the first
        update(self, grid, force=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(PM.PartialMatches, "update", interrupted)
    assert main(base + ["--out", str(out)]) == 130
    monkeypatch.undo()
    capsys.readouterr()
    assert partial.exists() and not out.exists() and not (tmp_path / "cloud.ply.lock").exists()
    _, rows = read_chunk_log(partial)
    n_partial = len(rows)
    assert 0.1 * n_full < n_partial < 0.9 * n_full
    # a plain rerun must not delete what the interrupted run kept
    err = _one_line_error(capsys, base + ["--out", str(out)])
    assert "--resume" in err and "--restart" in err
    assert len(read_chunk_log(partial)[1]) == n_partial
    # resumed: the kept nodes are not matched again, the result is the uninterrupted run's
    js = tmp_path / "resumed.json"
    assert main(base + ["--out", str(out), "--resume", "--json", str(js)]) == 0
    st = json.loads(js.read_text())
    assert st["resumed_nodes"] == n_partial
    assert abs(st["matched_points"] - n_full) <= 0.01 * n_full
    a, b = read_point_cloud(out), read_point_cloud(full)
    assert abs(len(a) - len(b)) <= 0.01 * len(b)
    assert not partial.exists()  # the complete result is written
    print(f"resume: uninterrupted {len(b)} points, interrupted after {n_partial} nodes + resumed: {len(a)} points")


def test_synth_writes_the_session_folder_whole_or_not_at_all(tmp_path, capsys, monkeypatch):
    import dapuzzo_nb.synth.session as SS

    calls = {"n": 0}
    save = SS._save_png

    def failing(path, img):  # the disk fills after a few images
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(28, "No space left on device", str(path))
        save(path, img)

    monkeypatch.setattr(SS, "_save_png", failing)
    out = tmp_path / "session"
    err = _one_line_error(capsys, ["synth", "dummy-head", str(out), "--scale", "0.25"])
    assert "No space left" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []  # no half session, no temporary folder
    monkeypatch.undo()
    assert main(["synth", "dummy-head", str(out), "--scale", "0.25"]) == 0
    assert (out / "calibration.toml").exists() and (out / "images").is_dir()
    assert [p.name for p in tmp_path.iterdir()] == ["session"]


def test_console_script_ends_fast_with_every_output_complete(session_dir, tmp_path):  # noqa: F811
    # `dapuzzo` (cli.main:entry) ends with os._exit after main(): the cloud, its VTP and the JSON on stdout are
    # complete, the lock and the partial log are gone, and the exit code is main()'s
    out = tmp_path / "fast.ply"
    argv = ["measure", str(session_dir), "--step", "4", "--out", str(out), "--quiet", "--json", "-"]
    code = f"import sys; sys.argv = ['dapuzzo'] + {argv!r}; from dapuzzo_nb.cli.main import entry; entry()"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    cloud = read_point_cloud(out)
    assert len(cloud) > 100 and summary["cloud"] == str(out) and summary["table_6.1"]["points"] == len(cloud)
    assert len(read_point_cloud(out.with_suffix(".vtp"))) == len(cloud)
    assert not (tmp_path / "fast.ply.lock").exists() and not (tmp_path / "fast.ply.partial").exists()
    bad = subprocess.run(
        [sys.executable, "-c", code.replace(str(session_dir), str(tmp_path / "missing"))],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "error" in bad.stderr
