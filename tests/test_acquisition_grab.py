"""Multi-camera grab on virtual cameras (the same code path as real ones) and on OpenCV video files:
timestamps and spreads against the virtual rig's exposure truth, drops, settings set and read back."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from dapuzzo_nb.acquisition.grab import CameraError, CameraSettings, MultiCamera, open_camera
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.virtual_rig import VirtualRig

SMALL = dict(scale=0.15, key_poses=3, projection=False)


def _truth(mc, fs, k):
    """Exposure start of the frame a set holds for camera k, on the rig clock."""
    cap = mc.captures[k]
    return cap.exposure_start(fs.device_frame[mc.names[k]])


def test_bus_synchronised_rig_device_and_host_spread():
    rig = VirtualRig(fps=30.0, sync="bus", jitter_s=20e-6, **SMALL)
    rig.prepare()
    with MultiCamera(rig.captures(), rig.names) as mc:
        sets = [mc.grab_set() for _ in range(24)]
        for fs in sets:
            assert fs.complete and all(fs.images[n].shape == (72, 96) for n in rig.names)
            # device times = the rig's exposure starts (ms precision of CAP_PROP_POS_MSEC aside)
            for k, n in enumerate(rig.names):
                assert fs.device_time_s[n] - rig.t0 == pytest.approx(_truth(mc, fs, k), abs=1e-9)
            frames = {fs.device_frame[n] for n in rig.names}
            assert len(frames) == 1  # one exposure for every camera: bus sync
            assert fs.device_spread_s <= 2 * 20e-6 + 1e-9
        host = np.array([fs.spread_s for fs in sets[1:]])
        assert np.median(host) < 5e-3  # grabs released together: well below a frame period (33 ms)
        idx = [fs.device_frame[rig.names[0]] for fs in sets]
        assert all(b > a for a, b in zip(idx, idx[1:]))


def test_free_running_phases_are_measured():
    phases = [0.0, 0.007, 0.013]
    rig = VirtualRig(fps=25.0, sync="free", phase_s=phases, jitter_s=0.0, **SMALL)
    with MultiCamera(rig.captures(), rig.names) as mc:
        sets = [mc.grab_set() for _ in range(16)]
    dev = np.array([fs.device_spread_s for fs in sets[1:]])
    # one frame of every camera, each the next after the last: the spread of the phases exactly
    for fs in sets[1:]:
        d = [fs.device_time_s[n] - rig.t0 - fs.device_frame[n] / 25.0 for n in rig.names]
        assert np.allclose(d, phases, atol=1e-9)
    assert np.allclose(dev, 0.013, atol=1e-9)
    host = np.array([fs.spread_s for fs in sets[2:]])
    assert abs(np.median(host) - 0.013) < 3e-3  # every grab returns when its camera's frame completes


def test_dropped_frames_are_detected_from_the_timestamps():
    rig = VirtualRig(fps=40.0, sync="bus", **SMALL)
    with MultiCamera(rig.captures(), rig.names, parallel=False) as mc:
        sets = []
        for k in range(14):
            if k in (4, 9):
                time.sleep(3.5 / 40.0)  # a slow consumer: the cameras go on exposing
            sets.append(mc.grab_set())
    for a, b in zip(sets, sets[1:]):
        for n in rig.names:
            truth = b.device_frame[n] - a.device_frame[n] - 1
            assert b.dropped[n] == truth
    total = sum(fs.dropped[rig.names[0]] for fs in sets)
    assert total >= 4 and mc.dropped_total[rig.names[0]] == total


def test_settings_written_alike_and_read_back():
    rig = VirtualRig(fps=20.0, **SMALL)
    with MultiCamera(rig.captures(), rig.names) as mc:
        read = mc.apply_settings(CameraSettings(shutter=5.0, gain=30.0, brightness=4.0, white_balance=5000.0))
        assert all(r["exposure"] == 5.0 and r["gain"] == 24.0 and r["brightness"] == 4.0 for r in read.values())
        rep = {(r["camera"], r["setting"]): r for r in mc.settings_report()}
        assert rep[("left", "shutter")]["equal"] and rep[("left", "shutter")]["accepted"]
        assert not rep[("left", "gain")]["equal"]  # clipped by the camera to 24 dB: stored as read
        assert not rep[("centre", "white_balance")]["accepted"] and not rep[("centre", "white_balance")]["equal"]
        # the settings act on the images: half the exposure (and +24 dB) changes the grey levels
        bright = mc.grab_set().images["centre"].astype(float).mean()
        mc.apply_settings({"exposure": 10.0, "gain": 0.0, "brightness": 0.0})
        mc.grab_set()
        plain = mc.grab_set().images["centre"].astype(float).mean()
        assert bright > 2.0 * plain
    with pytest.raises(InputError, match="exposure or shutter"):
        CameraSettings(exposure=1.0, shutter=2.0)
    with pytest.raises(InputError, match="unknown names"):
        CameraSettings.from_dict({"iso": 100})


def test_camera_that_does_not_open_and_bad_names(tmp_path):
    with pytest.raises(CameraError, match=r"camera 'cam1': source 97 did not open"):
        MultiCamera([VirtualRig(**SMALL).capture(0), 97])
    with pytest.raises(CameraError, match="did not open"):
        open_camera(str(tmp_path / "missing.avi"), name="x")
    rig = VirtualRig(**SMALL)
    with pytest.raises(InputError, match="unique"):
        MultiCamera(rig.captures()[:2], ["a", "a"])
    with pytest.raises(InputError, match="invalid camera name"):
        MultiCamera(rig.captures()[:1], ["../x"])


def test_stalled_camera_times_out():
    rig = VirtualRig(fps=30.0, stall_after={"right": 2}, **SMALL)
    with MultiCamera(rig.captures(), rig.names, timeout_s=0.3) as mc:
        assert mc.grab_set().complete and mc.grab_set().complete
        t = time.perf_counter()
        fs = mc.grab_set()
        assert time.perf_counter() - t < 1.5
        assert fs.failed == ("right",) and "no frame within 0.30 s" in mc.dead["right"]
        assert fs.images["left"] is not None and fs.images["right"] is None
        assert mc.grab_set().failed == ("right",)  # not grabbed again


def test_video_files_as_cameras_use_the_opencv_path(tmp_path):
    paths = []
    for k in range(2):
        p = tmp_path / f"v{k}.avi"
        wr = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"FFV1"), 10, (32, 24), isColor=False)
        for i in range(6):
            wr.write(np.full((24, 32), 10 * i + k, np.uint8))
        wr.release()
        paths.append(str(p))
    with MultiCamera(paths, ["a", "b"]) as mc:
        assert mc.nominal_fps == pytest.approx(10.0)
        assert mc.describe()[0]["backend"] == "FFMPEG"
        sets = [mc.grab_set() for _ in range(6)]
        assert all(fs.complete for fs in sets)
        for i, fs in enumerate(sets):
            img = fs.images["b"]
            assert np.all((img if img.ndim == 2 else img[..., 0]) == 10 * i + 1)  # FFV1 is lossless
            if i > 0:  # presentation times of the file: i / 10 s, no drop
                assert fs.device_time_s["a"] == pytest.approx(i / 10.0, abs=1e-3)
                assert fs.dropped["a"] == 0
        end = mc.grab_set()
        assert end.failed == ("a", "b")
