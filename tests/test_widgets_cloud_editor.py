"""Cloud editor (A.2.5): rectangle selection by a mouse drag, then delete / store, headless (Agg)."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backend_bases import MouseEvent  # noqa: E402

from dapuzzo_nb.surface import PointCloud  # noqa: E402
from dapuzzo_nb.viz import pointcloud as V  # noqa: E402
from dapuzzo_nb.widgets.cloud_editor import CloudEditor  # noqa: E402


def _send(ed, name, u, v, button=1):
    x, y = ed.ax.transData.transform((u, v))
    ed.fig.canvas.callbacks.process(name, MouseEvent(name, ed.fig.canvas, x, y, button=button))


def test_rectangle_mode_selects_and_deletes():
    rng = np.random.default_rng(5)
    ed = CloudEditor(PointCloud(rng.uniform([-50, -40, -20], [50, 40, 20], (400, 3))), window_px=(320, 240))
    ed.fig.canvas.draw()
    ed.set_mode("rectangle")
    _send(ed, "button_press_event", 60, 50)
    _send(ed, "motion_notify_event", 150, 170)
    _send(ed, "button_release_event", 150, 170)
    uv = V.back_project(ed.original, ed.camera)
    inside = (uv[:, 0] >= 60) & (uv[:, 0] <= 150) & (uv[:, 1] >= 50) & (uv[:, 1] <= 170)
    assert inside.sum() > 20 and np.array_equal(ed.selected, inside)
    cam = ed.camera
    _send(ed, "button_press_event", 10, 10)  # rectangle mode: a drag does not turn the view
    _send(ed, "motion_notify_event", 40, 40)
    _send(ed, "button_release_event", 40, 40)
    assert ed.camera is cam
    ed.set_mode("rectangle")
    ed.select_rectangle((60, 50), (150, 170))
    assert ed.delete_selected() == inside.sum() and len(ed.cloud) == 400 - inside.sum()
    ed.close()
