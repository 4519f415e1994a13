"""2-D trajectory viewer (thesis A.2.6) driven headless: modes, tail, play forward/backward, images, camera."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.synth.rigs import rig  # noqa: E402
from dapuzzo_nb.synth.trajectories import head_trajectories  # noqa: E402
from dapuzzo_nb.viz.trajectories import MODES, Trajectories2D  # noqa: E402
from dapuzzo_nb.widgets.trajectory_viewer import TrajectoryViewer  # noqa: E402


def _two_tracks():
    # two trajectories with image columns of camera "cam": one frames 0..4, the other 2..6
    rows = []
    for pid, frames in ((0, range(0, 5)), (1, range(2, 7))):
        for f in frames:
            rows.append((pid, f, 0.0, 0.0, 0.0, 10.0 * f, 5.0 + pid * 20, 0))
    return pd.DataFrame(rows, columns=["point_id", "frame", "X", "Y", "Z", "u_cam", "v_cam", "status"])


def test_modes_draw_the_right_artists():
    tab = _two_tracks()
    fig, ax = plt.subplots()
    plot = Trajectories2D(ax, tab, tab[["u_cam", "v_cam"]].to_numpy())
    assert plot.draw(3, "actual points") == {
        "frame": 3,
        "mode": "actual points",
        "points": 2,
        "crosses": 0,
        "segments": 0,
    }
    assert plot.draw(3, "all trajs")["segments"] == 8  # 4 + 4 pieces
    s = plot.draw(3, "all trajs + actual crosses")
    assert s["crosses"] == 2 and s["segments"] == 8 and s["points"] == 0
    assert plot.draw(3, "trajs with tail", tail=1)["segments"] == 2  # one piece per present trajectory
    assert plot.draw(3, "trajs with tail", tail=2)["segments"] == 3  # the second starts at frame 2
    assert plot.draw(6, "trajs with tail", tail=10)["segments"] == 4  # only the second is present at 6
    assert np.allclose(plot._points.get_xydata(), [[60.0, 25.0]])
    with pytest.raises(InputError, match="display mode"):
        plot.draw(3, "everything")
    plt.close(fig)


def test_viewer_plays_forward_and_backward_over_images():
    st = head_trajectories(8, 150, seed=1)
    cam = rig("validation-triplet")[1]
    tab = st.table.copy()
    uv = np.full((len(tab), 2), np.nan)
    ok = st.tracked
    uv[ok] = cam.project(tab.loc[ok, ["X", "Y", "Z"]].to_numpy())
    tab["u_centre"], tab["v_centre"] = uv[:, 0], uv[:, 1]
    images = {"centre": {f: np.full((480, 640), 40 + 10 * f, np.uint8) for f in range(8)}}
    v = TrajectoryViewer(tab, images=images, mode="trajs with tail", tail=2)
    assert v.camera == "centre" and v.frame == 0
    w = v.widget()
    assert w is not None
    v._ui["slider"].value = 5  # the slider drives the frame
    assert v.frame == 5 and v.plot.state["frame"] == 5 and v.plot.state["points"] > 0
    v.set_direction(-1)
    assert [v.step() for _ in range(3)] == [4, 3, 2]
    v.set_direction(1)
    v.set_frame(7)
    assert v.step() == 0  # wraps around while playing
    v._ui["play"].value = 1  # a tick of the Play widget advances one frame in the play direction
    assert v.frame == 1
    v.set_speed(20)
    assert v._ui["play"].interval == 50
    img = v.frame_image()
    assert img.shape[2] == 3 and v.plot._image is not None and v.plot._image.get_visible()
    v.set_show_images(False)
    assert not v.plot._image.get_visible()
    for m in MODES:
        v.set_mode(m)
    v.set_camera("front")  # trajectories alone in the X-Z plane
    state = v.redraw()
    assert v.mode == MODES[-1] and state["points"] > 0 and state["segments"] > 0
    assert v.plot.ax.get_ylim()[0] < v.plot.ax.get_ylim()[1]  # Z up, not image rows
    for bad in (lambda: v.set_tail(0), lambda: v.set_speed(0), lambda: v.set_frame(99), lambda: v.set_mode("x")):
        with pytest.raises(InputError):
            bad()
    plt.close("all")
