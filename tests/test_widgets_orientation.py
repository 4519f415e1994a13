"""Orientation and epipolar widgets driven headless (Agg) by synthetic matplotlib mouse events."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import MouseEvent  # noqa: E402

from dapuzzo_nb.calibration import pan  # noqa: E402
from dapuzzo_nb.camera import epipolar_curve  # noqa: E402
from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.synth.rigs import rig  # noqa: E402
from dapuzzo_nb.widgets.epipolar import EpipolarWidget  # noqa: E402
from dapuzzo_nb.widgets.orientation import OrientationWidget  # noqa: E402


@pytest.fixture(scope="module")
def cams():
    return rig("validation-triplet", scale=0.5)


@pytest.fixture
def points():
    rng = np.random.default_rng(0)
    return rng.uniform([-80, -40, -60], [80, 40, 80], (20, 3))


def _event(fig, ax, name, u, v, button=1, **kw):
    x, y = ax.transData.transform((u, v))
    ev = MouseEvent(name, fig.canvas, x, y, button=button, **kw)
    fig.canvas.callbacks.process(name, ev)


def test_drag_pans_the_camera_so_points_follow_the_mouse(cams, points):
    cam = cams[1]
    img = np.zeros((cam.size[1], cam.size[0]), np.uint8)
    start = pan(cam, 15.0, -10.0)  # a wrong approximate orientation
    w = OrientationWidget(img, start, points, measured_uv=cam.project(points))
    uv0 = w.projected()
    _event(w.fig, w.ax, "button_press_event", 100.0, 100.0)
    _event(w.fig, w.ax, "motion_notify_event", 110.0, 94.0)
    _event(w.fig, w.ax, "button_release_event", 110.0, 94.0)
    shift = (w.projected() - uv0).mean(axis=0)
    assert np.allclose(shift, [10.0, -6.0], atol=0.6)
    assert not np.allclose(w.camera.projection_centre_mm, start.projection_centre_mm)
    np.testing.assert_array_equal(w.camera.rotation, start.rotation)
    # the drawn markers follow
    u, v = w._proj.get_data()
    assert np.allclose(np.column_stack([u, v]), w.projected())
    w.undo()
    assert np.allclose(w.camera.projection_centre_mm, start.projection_centre_mm)


def test_right_drag_rotates_and_scroll_zooms(cams, points):
    cam = cams[0]
    img = np.zeros((cam.size[1], cam.size[0]), np.uint8)
    w = OrientationWidget(img, cam, points)
    d0 = w.distance()
    _event(w.fig, w.ax, "button_press_event", 150.0, 120.0, button=3)
    _event(w.fig, w.ax, "motion_notify_event", 170.0, 120.0, button=3)
    assert not np.allclose(w.camera.rotation, cam.rotation)
    assert w.distance() == pytest.approx(d0, rel=1e-9)  # orbit about the centre
    _event(w.fig, w.ax, "button_release_event", 170.0, 120.0, button=3)
    _event(w.fig, w.ax, "scroll_event", 150.0, 120.0, button="up")
    assert w.distance() < d0


def test_direct_edit_of_exterior_orientation(cams, points):
    cam = cams[2]
    img = np.zeros((cam.size[1], cam.size[0]), np.uint8)
    w = OrientationWidget(img, cam, points)
    ui = w.widget()
    boxes = w._boxes
    boxes[0].value = 400.0  # X0
    boxes[4].value = 20.0  # φ [deg]
    assert w.camera.projection_centre_mm[0] == pytest.approx(400.0)
    assert np.rad2deg(w.camera.angles[1]) == pytest.approx(20.0)
    assert ui is not None
    with pytest.raises(InputError):
        OrientationWidget(img[:10], cam, points)


def test_epipolar_click_draws_curves_through_the_true_correspondence(cams):
    imgs = [np.zeros((c.size[1], c.size[0]), np.uint8) for c in cams]
    w = EpipolarWidget(imgs, cams, (800.0, 1500.0))
    X = np.array([[10.0, 5.0, 20.0]])
    uv = cams[0].project(X)[0]
    _event(w.fig, w.axes[0], "button_press_event", *uv)
    assert set(w.curves) == {1, 2}
    for k in (1, 2):
        expect = epipolar_curve(cams[0], uv, cams[k], (800.0, 1500.0), w.n)
        assert np.allclose(w.curves[k], expect)
        # the corresponding point lies on the curve (sampling: within one segment's sagitta)
        target = cams[k].project(X)[0]
        seg = np.diff(w.curves[k], axis=0)
        rel = w.curves[k][:-1] - target
        t = np.clip(-(rel * seg).sum(1) / (seg * seg).sum(1), 0, 1)
        dist = np.hypot(*(rel + t[:, None] * seg).T).min()
        assert dist < 0.05
        x, y = w._lines[k].get_data()
        assert np.allclose(np.column_stack([x, y]), expect)
