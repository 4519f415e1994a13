"""Interactive approximate exterior orientation (thesis A.2.2, figs. A.5–A.7), for when automation fails.

The back-projected control points are drawn over the image (with the measured image points, if any);
dragging them moves the camera (maths in :mod:`dapuzzo_nb.calibration.smart`, eq. A.1–A.3):
- left button drag: pan (A.2), the points follow the mouse;
- right button drag: rotate about the centre of the control points (A.3);
- scroll wheel: move in and out (A.1), ``zoom_fraction`` of the distance per step;
- text boxes (ipywidgets ``FloatText``): direct edit of X0 Y0 Z0 [mm] and ω φ κ [deg] (fig. A.6).
Use ``%matplotlib widget`` (ipympl); every action is also a method, for papermill and headless tests.
"""

from __future__ import annotations

import logging

import numpy as np

from dapuzzo_nb.calibration import smart
from dapuzzo_nb.camera import Camera, rotation_from_angles
from dapuzzo_nb.errors import InputError

__all__ = ["OrientationWidget"]

log = logging.getLogger(__name__)


class OrientationWidget:
    """Smart change of orientation of one camera over its image (thesis fig. A.5)."""

    def __init__(
        self,
        image: np.ndarray,
        camera: Camera,
        control_xyz_mm,
        measured_uv=None,
        *,
        zoom_fraction: float = 0.05,
        dpi: int = 100,
    ):
        import matplotlib.pyplot as plt

        img = np.asarray(image)
        if img.ndim not in (2, 3) or (img.shape[1], img.shape[0]) != tuple(camera.size):
            raise InputError(
                f"OrientationWidget: image shape {img.shape[:2]} does not match camera {camera.name!r} size "
                f"{camera.size}"
            )
        pts = np.asarray(control_xyz_mm, float).reshape(-1, 3)
        if len(pts) < 1 or not np.isfinite(pts).all():
            raise InputError(
                "OrientationWidget: control_xyz_mm must be a non-empty (n, 3) array of finite coordinates [mm]"
            )
        self.camera = camera
        self.control = pts
        self.centre = pts.mean(axis=0)
        self.measured = None if measured_uv is None else np.asarray(measured_uv, float).reshape(-1, 2)
        self.zoom_fraction = float(zoom_fraction)
        self.history: list[Camera] = [camera]
        self._drag = None
        w, h = camera.size
        with plt.ioff():
            self.fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self.ax.imshow(img, cmap="gray", vmin=0, vmax=255 if img.dtype == np.uint8 else None)
        self.ax.set_xlim(-0.5, w - 0.5)
        self.ax.set_ylim(h - 0.5, -0.5)
        self.ax.set_axis_off()
        if self.measured is not None:
            self.ax.plot(self.measured[:, 0], self.measured[:, 1], "o", mfc="none", mec="lime", ms=7, label="measured")
        (self._proj,) = self.ax.plot([], [], "+", color="red", ms=7, label="back-projected control points")
        self._cids = [
            self.fig.canvas.mpl_connect("button_press_event", self._on_press),
            self.fig.canvas.mpl_connect("motion_notify_event", self._on_motion),
            self.fig.canvas.mpl_connect("button_release_event", self._on_release),
            self.fig.canvas.mpl_connect("scroll_event", self._on_scroll),
        ]
        self._boxes = None
        self._redraw()

    # --- state ----------------------------------------------------------------------------
    def projected(self) -> np.ndarray:
        """Back-projection of the control points with the current camera (n, 2) [px]."""
        return self.camera.project(self.control)

    def set_camera(self, camera: Camera) -> None:
        self.camera = camera
        self.history.append(camera)
        self._redraw()
        self._sync_boxes()

    def distance(self) -> float:
        return float(np.linalg.norm(self.centre - self.camera.projection_centre_mm))

    # --- actions (also called by the events) ------------------------------------------------
    def pan_pixels(self, du: float, dv: float) -> None:
        """Move the back-projected points by (du, dv) px (eq. A.2)."""
        dh, dvv = smart.drag_to_pan(self.camera, du, dv, self.distance())
        self.set_camera(smart.pan(self.camera, dh, dvv))

    def rotate_pixels(self, du: float, dv: float) -> None:
        """Rotate about the control-point centre following a drag of (du, dv) px (eq. A.3)."""
        a1, a2 = smart.drag_to_rotation(self.camera, du, dv)
        self.set_camera(smart.rotate(self.camera, a1, a2, self.centre))

    def zoom_steps(self, steps: float) -> None:
        """Move in (positive steps) or out along the viewing axis (eq. A.1)."""
        self.set_camera(smart.zoom(self.camera, -steps * self.zoom_fraction * self.distance()))

    def set_exterior(self, X0=None, Y0=None, Z0=None, omega_deg=None, phi_deg=None, kappa_deg=None) -> None:
        """Direct change of the orientation (fig. A.6): X0 Y0 Z0 [mm], ω φ κ [degrees]."""
        x = self.camera.projection_centre_mm.copy()
        for k, v in enumerate((X0, Y0, Z0)):
            if v is not None:
                x[k] = float(v)
        ang = list(np.rad2deg(self.camera.angles))
        for k, v in enumerate((omega_deg, phi_deg, kappa_deg)):
            if v is not None:
                ang[k] = float(v)
        if not np.isfinite(x).all() or not np.isfinite(ang).all():
            raise InputError("exterior orientation values must be finite")
        R = rotation_from_angles(*np.deg2rad(ang))
        self.set_camera(self.camera.replace(projection_centre_mm=x, rotation=R))

    def undo(self) -> None:
        if len(self.history) > 1:
            self.history.pop()
            self.camera = self.history[-1]
            self._redraw()
            self._sync_boxes()

    # --- events -------------------------------------------------------------------------------
    def _on_press(self, ev):
        if ev.inaxes is not self.ax or ev.xdata is None:
            return
        self._drag = (ev.button, ev.xdata, ev.ydata)

    def _on_motion(self, ev):
        if self._drag is None or ev.inaxes is not self.ax or ev.xdata is None:
            return
        try:
            button, u0, v0 = self._drag
            du, dv = ev.xdata - u0, ev.ydata - v0
            if button == 3:
                self.rotate_pixels(du, dv)
            else:
                self.pan_pixels(du, dv)
            self._drag = (button, ev.xdata, ev.ydata)
        except Exception:  # callbacks swallow exceptions: log them
            log.exception("orientation widget: drag failed")

    def _on_release(self, ev):
        self._drag = None

    def _on_scroll(self, ev):
        try:
            self.zoom_steps(1.0 if ev.button == "up" else -1.0)
        except Exception:
            log.exception("orientation widget: zoom failed")

    # --- drawing and ipywidgets -----------------------------------------------------------------
    def _redraw(self):
        uv = self.projected()
        self._proj.set_data(uv[:, 0], uv[:, 1])
        X = self.camera.projection_centre_mm
        o, p, k = np.rad2deg(self.camera.angles)
        self.ax.set_title(f"X0 {X[0]:.1f} Y0 {X[1]:.1f} Z0 {X[2]:.1f} mm  ω {o:.2f} φ {p:.2f} κ {k:.2f}°", fontsize=7)
        self.fig.canvas.draw_idle()

    def _sync_boxes(self):
        if self._boxes is None:
            return
        vals = list(self.camera.projection_centre_mm) + list(np.rad2deg(self.camera.angles))
        self._syncing = True
        for b, v in zip(self._boxes, vals):
            b.value = round(float(v), 4)
        self._syncing = False

    def widget(self):
        """ipywidgets layout: the canvas plus FloatText boxes for X0 Y0 Z0 [mm] and ω φ κ [deg]."""
        import ipywidgets as W

        names = ("X0 [mm]", "Y0 [mm]", "Z0 [mm]", "ω [°]", "φ [°]", "κ [°]")
        self._boxes = [W.FloatText(description=n, layout=W.Layout(width="160px")) for n in names]
        self._syncing = False
        self._sync_boxes()

        def changed(_):
            if self._syncing:
                return
            v = [b.value for b in self._boxes]
            self.set_exterior(*v)

        for b in self._boxes:
            b.observe(changed, names="value")
        canvas = self.fig.canvas if hasattr(self.fig.canvas, "layout") else W.Output()
        return W.VBox([canvas, W.HBox(self._boxes[:3]), W.HBox(self._boxes[3:])])
