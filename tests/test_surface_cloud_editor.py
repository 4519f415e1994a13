"""The point-cloud editor widget (thesis A.2.5) driven headless: synthetic mouse events and button clicks."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import MouseEvent  # noqa: E402

from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.surface import PointCloud, read_point_cloud  # noqa: E402
from dapuzzo_nb.viz import pointcloud as V  # noqa: E402
from dapuzzo_nb.widgets.cloud_editor import CloudEditor  # noqa: E402


@pytest.fixture()
def editor():
    rng = np.random.default_rng(4)
    xyz = rng.uniform([-50, -40, -20], [50, 40, 20], (300, 3))
    ed = CloudEditor(PointCloud(xyz, colour=rng.integers(0, 256, 300)), window_px=(320, 240))
    yield ed
    ed.close()


def _send(ed, name, u, v, button=1):
    x, y = ed.ax.transData.transform((u, v))
    ev = MouseEvent(name, ed.fig.canvas, x, y, button=button)
    ed.fig.canvas.callbacks.process(name, ev)


def test_lasso_selects_points_inside(editor):
    editor.fig.canvas.draw()
    path = [(40, 30), (160, 30), (160, 200), (40, 200)]
    _send(editor, "button_press_event", *path[0])
    for u, v in path[1:] + [path[0]]:
        _send(editor, "motion_notify_event", u, v)
    _send(editor, "button_release_event", *path[0])
    uv = V.back_project(editor.original, editor.camera)
    inside = (uv[:, 0] > 40) & (uv[:, 0] < 160) & (uv[:, 1] > 30) & (uv[:, 1] < 200)
    assert inside.sum() > 20
    np.testing.assert_array_equal(editor.selected, inside)
    # selected points are drawn grey
    fc = editor._scatter.get_facecolors()
    assert np.allclose(fc[inside][:, :3], 0.6) and not np.allclose(fc[~inside][:, :3], 0.6)
    kept = editor.store_selected()
    assert len(kept) == inside.sum()
    n = editor.delete_selected()
    assert n == inside.sum() and len(editor.cloud) == 300 - n
    np.testing.assert_array_equal(editor.cloud.xyz, editor.original.xyz[~inside])
    assert len(editor._scatter.get_offsets()) == 300 - n


def test_drag_rotate_and_pan(editor):
    editor.fig.canvas.draw()
    home = editor.camera
    editor.set_mode("rotate")
    _send(editor, "button_press_event", 100, 100)
    _send(editor, "motion_notify_event", 132, 100)
    _send(editor, "button_release_event", 132, 100)
    expect = V.rotate(home, -np.pi * 32 / 320, 0.0, editor.centre)
    np.testing.assert_allclose(editor.camera.rotation, expect.rotation, atol=1e-9)
    np.testing.assert_allclose(editor.camera.projection_centre_mm, expect.projection_centre_mm, atol=1e-6)
    # pan: the cloud centre follows the mouse
    editor.home()
    editor.set_mode("pan")
    c0 = editor.camera.project(editor.centre[None])[0]
    _send(editor, "button_press_event", 100, 100)
    _send(editor, "button_release_event", 120, 90)
    c1 = editor.camera.project(editor.centre[None])[0]
    np.testing.assert_allclose(c1 - c0, [20, -10], atol=0.5)  # exact at the centre's depth, to first order
    with pytest.raises(InputError, match="mode"):
        editor.set_mode("fly")


def test_buttons_and_files(editor, tmp_path):
    box = editor.widget()
    assert box is editor.widget()
    b = editor._ui["buttons"]
    d0 = np.linalg.norm(editor.camera.projection_centre_mm - editor.centre)
    b["zoom_in"].click()
    d1 = np.linalg.norm(editor.camera.projection_centre_mm - editor.centre)
    assert d1 == pytest.approx(0.9 * d0)
    b["right"].click()
    np.testing.assert_allclose(
        editor.camera.rotation, V.rotate(V.zoom(editor.home_camera, d1 - d0), 0.1, 0, editor.centre).rotation
    )
    b["home"].click()
    assert editor.camera is editor.home_camera
    editor._ui["stereo"].value = True
    assert editor.stereo and editor._scatter2.get_visible()
    editor.select_rectangle((0, 0), (160, 240))
    b["delete"].click()  # errors inside buttons go to the status line, never lost
    b["store"].click()
    assert "no points selected" in editor._ui["status"].value
    editor._ui["path"].value = str(tmp_path / "edited.csv")
    editor._ui["save"].click()
    back = read_point_cloud(tmp_path / "edited.csv")
    np.testing.assert_array_equal(back.xyz, editor.cloud.xyz)
    assert 0 < len(back) < 300


def test_click_shows_point_info(editor):
    editor.fig.canvas.draw()
    uv = V.back_project(editor.original, editor.camera)
    i = 17
    _send(editor, "button_press_event", uv[i, 0] + 0.3, uv[i, 1] - 0.2)
    _send(editor, "button_release_event", uv[i, 0] + 0.3, uv[i, 1] - 0.2)
    d = np.hypot(uv[:, 0] - uv[i, 0] - 0.3, uv[:, 1] - uv[i, 1] + 0.2)
    expect = int(np.argmin(d))
    assert editor.messages[-1].startswith(f"index {expect}, x_mm {editor.original.xyz[expect, 0]:.3f}")
    assert not editor.selected.any()
    assert editor.pick(-100, -100) is None
