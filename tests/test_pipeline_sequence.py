"""Sequence measurement (dapuzzo_nb.pipeline.sequence): one cloud per frame, byte-identical whichever scheduler or
worker made it (serial in-process vs a LocalCluster of 2 processes vs a running cluster by address, with a worker
killed mid-run), resumable, refusing another run's folder, an unreachable scheduler within seconds, a frame missing
in one camera reported per frame; ``track_session(clouds=DIR)`` gives the same trajectories as measuring in the run.

The sequence: the nodding dummy head, validation triplet at 0.3 scale, 4 frames, skin texture (no projection).

Byte identity holds between processes that run the same compiled kernels: the workers and a serial run in a fresh
process load them from numba's cache. The test process compiled them itself; its clouds have the same coordinates
bit for bit, but fastmath reassociation in the freshly compiled code can change the last bits of the ZNCC
diagnostic (measured: 5e-15), so against this process the clouds are compared within 1e-9.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.presets import dense_preset
from dapuzzo_nb.pipeline import measure_session
from dapuzzo_nb.pipeline import track as track_module
from dapuzzo_nb.pipeline.clouds import MANIFEST, cloud_frames, cloud_path
from dapuzzo_nb.pipeline.measure import default_template
from dapuzzo_nb.pipeline.sequence import measure_sequence
from dapuzzo_nb.surface import read_point_cloud, write_point_cloud
from dapuzzo_nb.tracking.options import track_preset

FRAMES = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from dapuzzo_nb.synth.render import tracking_skin
    from dapuzzo_nb.synth.session import write_dummy_head_session

    root = tmp_path_factory.mktemp("sequence")
    return write_dummy_head_session(
        root / "session", scale=0.3, frames=4, projection=False, settings=tracking_skin(0.3), motion="nod", seed=5
    )


@pytest.fixture(scope="module")
def serial(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "clouds"
    res = measure_sequence(session, out_dir=out, step=2, workers=0, show_progress=False)
    return out, res, {f: cloud_path(out, f).read_bytes() for f in FRAMES}


@pytest.fixture(scope="module")
def reference(session, serial, tmp_path_factory):
    """The serial run in a fresh process (the CLI): kernels loaded from the cache, like the workers'."""
    out = tmp_path_factory.mktemp("reference") / "clouds"
    js = out.parent / "summary.json"
    cmd = [sys.executable, "-m", "dapuzzo_nb.cli.main", "measure", str(session), "--frames", "0:3", "--out", str(out),
           "--step", "2", "--scheduler", "serial", "--json", str(js), "--quiet"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.loads(js.read_text())
    assert [row["frame"] for row in d["frames"]] == FRAMES and all(row["points"] > 800 for row in d["frames"])
    assert all(row["status"] == "written" and row["time_s"] > 0 for row in d["frames"])
    # the frames' warnings are in the summary, not printed by each task; one line says so
    noted = [row for row in d["frames"] if row.get("messages")]
    assert "MatchingWarning" not in r.stderr and "_note_seeds" not in r.stderr, r.stderr
    assert (f"{len(noted)} of 4 frame(s) have messages" in r.stderr) == bool(noted), r.stderr
    return {f: cloud_path(out, f).read_bytes() for f in FRAMES}


def _same_cloud(a, b) -> None:
    """Coordinates and covariances bit for bit, every other column within 1e-9."""
    ca, cb = read_point_cloud(a), read_point_cloud(b)
    assert np.array_equal(ca.xyz, cb.xyz) and np.array_equal(ca.cov, cb.cov, equal_nan=True), (a, b)
    assert np.array_equal(ca.image_points, cb.image_points, equal_nan=True) and ca.camera_names == cb.camera_names
    assert ca.diagnostics.keys() == cb.diagnostics.keys()
    for k in ca.diagnostics:
        x, y = np.asarray(ca.diagnostics[k], float), np.asarray(cb.diagnostics[k], float)
        assert np.allclose(x, y, rtol=0, atol=1e-9, equal_nan=True), k


def test_serial_writes_one_cloud_per_frame_the_same_as_measure_session(session, serial, tmp_path):
    out, res, data = serial
    assert res.scheduler == "serial" and sorted(res.written) == FRAMES and not res.errors and not res.skipped
    assert cloud_frames(out) == FRAMES and (out / MANIFEST).exists()
    man = json.loads((out / MANIFEST).read_text())
    assert man["cameras"] == ["cam1", "cam2", "cam3"] or len(man["cameras"]) == 3
    assert man["session"] == str(session.resolve())
    for f in FRAMES:
        cloud = read_point_cloud(cloud_path(out, f))
        assert len(cloud) == res.written[f]["points"] > 800, (f, len(cloud))
    # the file of a frame is the cloud measure_session gives for that frame, written by write_point_cloud
    m = measure_session(session, frame=2, step=2)
    write_point_cloud(tmp_path / "f2.ply", m.cloud)
    assert (tmp_path / "f2.ply").read_bytes() == data[2]
    # no timestamps or host names: the header names the cameras and diagnostics only
    header = data[0][: data[0].index(b"end_header")].decode()
    assert socket.gethostname() not in header and time.strftime("%Y") not in header


def test_local_cluster_of_two_processes_writes_the_same_bytes(session, serial, reference, tmp_path):
    src, _, _ = serial
    out = tmp_path / "clouds"
    seen = []
    res = measure_sequence(
        session, out_dir=out, step=2, workers=2, show_progress=False, callback=lambda f, s: seen.append(f)
    )
    assert res.scheduler == "local:2" and sorted(seen) == FRAMES and not res.errors
    for f in FRAMES:
        assert cloud_path(out, f).read_bytes() == reference[f], f
        _same_cloud(cloud_path(out, f), cloud_path(src, f))
        info = res.written[f]
        assert info["worker"] != f"pid {os.getpid()}" and info["numba_threads"] == 1, info


def test_running_cluster_by_address_and_a_worker_killed_mid_run(session, reference, tmp_path):
    """The same code path through a scheduler address; a worker killed while frames are in progress: every frame
    is still written, byte for byte the serial one."""
    from distributed import Client, LocalCluster

    out = tmp_path / "clouds"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            pids = list(client.run(os.getpid).values())
            killed = []

            def kill_one(frame, summary):
                if not killed:  # the first frame is done: both workers are busy with the next ones
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(frame)

            res = measure_sequence(
                session,
                out_dir=out,
                step=2,
                scheduler=cluster.scheduler_address,
                show_progress=False,
                callback=kill_one,
            )
    assert killed and res.scheduler == cluster.scheduler_address and not res.errors
    assert sorted(res.written) == FRAMES
    for f in FRAMES:
        assert cloud_path(out, f).read_bytes() == reference[f], f


def test_resume_redoes_only_the_missing_frame(session, serial, tmp_path):
    src, _, data = serial
    out = tmp_path / "clouds"
    shutil.copytree(src, out)
    cloud_path(out, 1).unlink()
    before = {f: cloud_path(out, f).stat().st_mtime_ns for f in (0, 2, 3)}
    redone = []
    res = measure_sequence(
        session, out_dir=out, step=2, workers=0, show_progress=False, callback=lambda f, s: redone.append(f)
    )
    assert redone == [1] and res.skipped == [0, 2, 3] and sorted(res.written) == [1]
    assert cloud_path(out, 1).read_bytes() == data[1]
    assert {f: cloud_path(out, f).stat().st_mtime_ns for f in (0, 2, 3)} == before
    # --every 2 of 1:3 is frames 1 and 3, both there
    res = measure_sequence(session, out_dir=out, step=2, workers=0, frames="1:3", every=2, show_progress=False)
    assert res.frames == [1, 3] and res.skipped == [1, 3] and not res.written


def test_a_folder_of_another_session_or_options_is_refused(session, serial, tmp_path):
    src, _, _ = serial
    other = tmp_path / "other_session"
    shutil.copytree(session, other)
    with pytest.raises(InputError, match=rf"{MANIFEST}.*another run \(session"):
        measure_sequence(other, out_dir=src, step=2, workers=0, frames="0:0", show_progress=False)
    with pytest.raises(InputError, match=rf"{MANIFEST}.*another run \(params"):
        measure_sequence(session, out_dir=src, step=3, workers=0, frames="0:0", show_progress=False)
    stray = tmp_path / "stray"
    stray.mkdir()
    shutil.copy(cloud_path(src, 0), stray)
    with pytest.raises(InputError, match="no sequence.json"):
        measure_sequence(session, out_dir=stray, step=2, workers=0, frames="0:0", show_progress=False)
    assert cloud_frames(src) == FRAMES


def test_an_unreachable_scheduler_is_an_error_within_seconds(session, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nobody listens there once closed
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=rf"scheduler tcp://127.0.0.1:{port}: no answer"):
        measure_sequence(
            session, out_dir=tmp_path / "c", step=2, scheduler=f"tcp://127.0.0.1:{port}", show_progress=False
        )
    assert time.perf_counter() - t0 < 15
    assert not cloud_frames(tmp_path / "c")


def test_a_frame_missing_in_one_camera_is_reported_per_frame(session, tmp_path, capsys):
    s = tmp_path / "session"
    shutil.copytree(session, s)
    cam = sorted(p.name for p in (s / "images").iterdir())[0]
    (s / "images" / cam / "000002.png").unlink()
    out = tmp_path / "clouds"
    rc = main(["measure", str(s), "--frames", "1:3", "--out", str(out), "--step", "2", "--scheduler", "serial",
               "--json", "-", "--quiet"])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 2
    errors = [line for line in cap.err.splitlines() if "error" in line]
    assert len(errors) == 1 and "frames 2 failed" in errors[0] and cam in errors[0], cap.err
    d = json.loads(cap.out)  # stdout: the JSON and nothing else
    rows = {r["frame"]: r for r in d["frames"]}
    assert rows[2]["status"] == "error" and cam in rows[2]["error"]
    assert rows[1]["status"] == rows[3]["status"] == "written" and rows[1]["points"] > 800 and rows[3]["time_s"] > 0
    assert cloud_frames(out) == [1, 3]


def test_track_with_clouds_gives_the_trajectories_of_measuring_in_the_run(session, tmp_path, monkeypatch):
    params = track_preset("walking").replace(measure_every=1)
    refill = dense_preset("dummy", pixel_shift=params.pixel_shift).replace(restarts=0)
    template = default_template(Session.open(session))
    clouds = tmp_path / "clouds"
    measure_sequence(
        session, out_dir=clouds, params=refill, template=template, workers=0, frames="1:2", show_progress=False
    )
    calls = []
    real = track_module.measure_session

    def counted(*a, **k):
        calls.append(k.get("frame"))
        return real(*a, **k)

    monkeypatch.setattr(track_module, "measure_session", counted)
    a = track_module.track_session(session, out=tmp_path / "a.parquet", params=params, template=template)
    measured = list(calls)
    calls.clear()
    b = track_module.track_session(session, out=tmp_path / "b.parquet", params=params, template=template, clouds=clouds)
    assert measured == [0, 1, 2] and calls == [0]  # the refills of frames 1 and 2 read the clouds
    assert a.refilled > 0 and a.refilled == b.refilled and a.trajectories == b.trajectories
    ta, tb = pd.read_parquet(tmp_path / "a.parquet"), pd.read_parquet(tmp_path / "b.parquet")
    pd.testing.assert_frame_equal(ta, tb)
    # a clouds folder of another session is refused
    other = tmp_path / "other"
    shutil.copytree(session, other)
    with pytest.raises(InputError, match="another session"):
        track_module.track_session(other, out=tmp_path / "c.parquet", params=params, clouds=clouds)
