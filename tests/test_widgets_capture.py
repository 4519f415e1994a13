"""Capture widget on virtual cameras: preview, settings for all, grab one set, record (foreground and in
the background with stop), counters; and the ipywidgets UI built and driven by its buttons."""

from __future__ import annotations

import time

import numpy as np

from dapuzzo_nb.acquisition import Session
from dapuzzo_nb.acquisition.grab import MultiCamera
from dapuzzo_nb.acquisition.recorder import read_timestamps
from dapuzzo_nb.synth.virtual_rig import VirtualRig
from dapuzzo_nb.widgets.capture import CaptureWidget, preview_jpeg


def _wait(cond, timeout_s=20.0):
    t = time.perf_counter()
    while not cond():
        assert time.perf_counter() - t < timeout_s
        time.sleep(0.01)


def test_capture_widget_on_virtual_cameras(tmp_path):
    rig = VirtualRig(fps=30.0, scale=0.15, key_poses=3, projection=False)
    with MultiCamera(rig.captures(), rig.names) as mc:
        w = CaptureWidget(mc, tmp_path / "s", calibration_cameras=rig.cameras)
        ui = w.widget()
        assert len(ui.children[0].children) == 3  # one tile per camera
        fs = w.preview_once()
        assert fs.complete and w._ui["images"]["left"].value[:2] == b"\xff\xd8"  # a JPEG in the preview
        read = w.apply_settings(exposure=6.0, gain=1.0)
        assert all(r["exposure"] == 6.0 for r in read.values()) and "6" in w._ui["readback"].value
        one = w.grab_one()
        assert one.frames == (0,)
        s = w.record(n_sets=8)
        assert s.frames == tuple(range(1, 9)) and w.counters["written"] == 8
        w.record(duration_s=30.0, background=True)
        _wait(lambda: w.counters["written"] >= 3)
        w.stop()
        bg = w.summaries[-1]
        assert bg.status == "complete" and 3 <= len(bg.frames) < 900
        assert np.isfinite(w.counters["fps"]) and w.counters["fps"] > 5
        assert "sets/s" in w._ui["counters"].value
        w.start_live()
        n0 = w.counters["sets"]
        _wait(lambda: w.counters["sets"] >= n0 + 3)
        w.stop()
    sess = Session.open(tmp_path / "s")
    assert sess.calibrated and sess.frames[:9] == list(range(9)) and len(sess.frames) == 9 + len(bg.frames)
    assert set(read_timestamps(tmp_path / "s").status) == {"written"}
    assert preview_jpeg(np.zeros((10, 1000), np.uint16) + 7, 100)[:2] == b"\xff\xd8"
