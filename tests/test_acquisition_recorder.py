"""Recording into a session folder: sidecar files, the bounded writer queue (slow disk), a full disk,
a camera that stops delivering mid-sequence — each ends with one clear message and keeps the frames."""

from __future__ import annotations

import errno
import json
import time

import numpy as np
import pytest

from dapuzzo_nb.acquisition import Session
from dapuzzo_nb.acquisition import recorder as R
from dapuzzo_nb.acquisition.grab import CameraSettings, MultiCamera
from dapuzzo_nb.synth.virtual_rig import VirtualRig

SMALL = dict(scale=0.15, key_poses=3, projection=False)


def test_sequence_into_a_session_with_sidecar(tmp_path):
    rig = VirtualRig(fps=25.0, **SMALL)
    with MultiCamera(rig.captures(), rig.names) as mc:
        mc.apply_settings(CameraSettings(exposure=8.0, gain=2.0))
        s = R.record_sequence(mc, tmp_path / "s", n_sets=10, calibration_cameras=rig.cameras)
        one = R.grab_one(mc, tmp_path / "s")  # continues after the last frame
    assert s.status == "complete" and s.frames == tuple(range(10)) and one.frames == (10,)
    sess = Session.open(tmp_path / "s")
    assert sess.calibrated and sess.frames == list(range(11)) and sess.camera_names == rig.names
    assert sess.image("left", 3).shape == (72, 96)
    ts = R.read_timestamps(tmp_path / "s")
    assert len(ts) == 33 and set(ts.status) == {"written"}
    # the stored spread is the one measured for the set; device times are the rig's exposures
    row = ts[(ts.frame == 4)]
    assert row.device_time_s.max() - row.device_time_s.min() == pytest.approx(row.device_spread_s.iloc[0], abs=1e-9)
    side = R.read_sidecar(tmp_path / "s")
    assert side["format"] == R.FORMAT and len(side["runs"]) == 2
    run = side["runs"][0]
    assert run["status"] == "complete" and run["frames_written"] == 10 and run["sets_dropped_queue"] == 0
    cams = {c["name"]: c for c in run["cameras"]}
    assert cams["right"]["settings_requested"] == {"exposure": 8.0, "gain": 2.0}
    assert cams["right"]["settings_read"]["exposure"] == 8.0 and cams["right"]["backend"] == "VIRTUAL"
    assert run["spread_s"]["max"] < 1 / 25
    json.dumps(side)  # plain JSON (no NaN objects)


def test_slow_disk_drops_whole_sets_visibly_and_memory_stays_bounded(tmp_path, monkeypatch):
    rig = VirtualRig(fps=30.0, **SMALL)
    original = R._write_bytes
    depth = []

    def slow(path, data):
        time.sleep(0.03)  # three images per set: ~3 frame periods per set
        original(path, data)

    monkeypatch.setattr(R, "_write_bytes", slow)
    with MultiCamera(rig.captures(), rig.names) as mc:
        s = R.record_sequence(
            mc, tmp_path / "s", n_sets=24, queue_size=2, on_set=lambda fs, rec: depth.append(rec.queue.qsize())
        )
    assert s.sets_grabbed == 24 and s.sets_dropped_queue > 0
    assert len(s.frames) + s.sets_dropped_queue == 24
    assert max(depth) <= 2  # never more than queue_size sets in memory
    sess = Session.open(tmp_path / "s")
    assert sess.frames == list(s.frames)
    ts = R.read_timestamps(tmp_path / "s")
    dropped = sorted(set(ts.frame[ts.status == "dropped_queue"]))
    assert len(dropped) == s.sets_dropped_queue and not set(dropped) & set(sess.frames)
    assert sorted(set(sess.frames) | set(dropped)) == list(range(24))  # the gaps are the dropped sets


def test_full_disk_stops_with_a_clear_message_and_keeps_complete_sets(tmp_path, monkeypatch):
    rig = VirtualRig(fps=30.0, **SMALL)
    original = R._write_bytes
    calls = {"n": 0}

    def filling(path, data):
        calls["n"] += 1
        if calls["n"] > 3 * 4 + 1:  # the 5th set fails after its first image
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        original(path, data)

    monkeypatch.setattr(R, "_write_bytes", filling)
    with MultiCamera(rig.captures(), rig.names) as mc, pytest.raises(R.RecordingStopped) as err:
        R.record_sequence(mc, tmp_path / "s", n_sets=30)
    msg = str(err.value)
    assert "disk full at frame 000004" in msg and "4 multi-image sets written are kept" in msg
    assert err.value.summary.frames == (0, 1, 2, 3)
    sess = Session.open(tmp_path / "s")  # the partial set 4 was removed: the session is consistent
    assert sess.frames == [0, 1, 2, 3]
    assert R.read_sidecar(tmp_path / "s")["runs"][0]["status"] == "stopped"


def test_camera_that_stops_delivering_mid_sequence(tmp_path):
    rig = VirtualRig(fps=30.0, fail_after={"centre": 6}, **SMALL)
    with MultiCamera(rig.captures(), rig.names) as mc, pytest.raises(R.RecordingStopped) as err:
        R.record_sequence(mc, tmp_path / "s", n_sets=20, max_missing=2)
    assert "camera 'centre' stopped delivering after frame 000005" in str(err.value)
    assert err.value.summary.frames == tuple(range(6)) and err.value.summary.sets_incomplete == 2
    assert Session.open(tmp_path / "s").frames == list(range(6))
    ts = R.read_timestamps(tmp_path / "s")
    assert set(ts.status[ts.frame == 6]) == {"missing", "incomplete"}


def test_bad_arguments(tmp_path):
    rig = VirtualRig(**SMALL)
    with MultiCamera(rig.captures(), rig.names) as mc:
        with pytest.raises(R.InputError, match="n_sets, duration_s or a stop_event"):
            R.record_sequence(mc, tmp_path)
        with pytest.raises(R.InputError, match="queue_size"):
            R.record_sequence(mc, tmp_path, n_sets=1, queue_size=0)
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / R.TIMESTAMPS_CSV).write_text("a,b\n1,2\n")
    with pytest.raises(R.InputError, match="existing file has columns"):
        R.SessionRecorder(tmp_path / "t", ["x"])
    assert np.isnan(R.RecordingSummary(tmp_path, (), 0, 0, 0, {}, np.zeros(0), np.zeros(0), "complete").frame_rate_hz)


def test_a_failing_callback_still_closes_the_sidecar(tmp_path):
    rig = VirtualRig(fps=30.0, **SMALL)

    def boom(fs, rec):
        if fs.index == 2:
            raise RuntimeError("preview broke")

    with MultiCamera(rig.captures(), rig.names) as mc, pytest.raises(RuntimeError, match="preview broke"):
        R.record_sequence(mc, tmp_path / "s", n_sets=10, on_set=boom)
    run = R.read_sidecar(tmp_path / "s")["runs"][0]
    assert run["status"] == "failed" and "preview broke" in run["message"] and run["frames_written"] == 3
    assert Session.open(tmp_path / "s").frames == [0, 1, 2]
