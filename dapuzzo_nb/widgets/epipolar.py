"""Epipolar check of a calibration: click a point in one image, see its epipolar curve in the others.

The curve is the image of the pixel's ray between ``depth_range_mm`` (along the clicked camera's
axis) in every other camera, distortion included (:func:`dapuzzo_nb.camera.epipolar_curve`). A
well-calibrated system puts the corresponding point on the curve. Use ``%matplotlib widget`` (ipympl);
:meth:`EpipolarWidget.select` does the same without a mouse.
"""

from __future__ import annotations

import logging

import numpy as np

from dapuzzo_nb.camera import epipolar_curve
from dapuzzo_nb.errors import InputError

__all__ = ["EpipolarWidget"]

log = logging.getLogger(__name__)


class EpipolarWidget:
    """Images side by side (one per camera); a click draws the epipolar curves in the others."""

    def __init__(self, images, cameras, depth_range_mm=(500.0, 2000.0), *, n: int = 100, dpi: int = 80):
        import matplotlib.pyplot as plt

        cams = list(cameras)
        imgs = [np.asarray(i) for i in images]
        if len(cams) < 2 or len(imgs) != len(cams):
            raise InputError("EpipolarWidget: give at least two cameras and one image per camera")
        for im, cam in zip(imgs, cams):
            if (im.shape[1], im.shape[0]) != tuple(cam.size):
                raise InputError(
                    f"EpipolarWidget: image of camera {cam.name!r} has shape {im.shape[:2]}, camera size {cam.size}"
                )
        near, far = map(float, depth_range_mm)
        if not 0 < near < far:
            raise InputError("EpipolarWidget: depth_range_mm must satisfy 0 < near < far")
        self.cameras = cams
        self.depth_range_mm = (near, far)
        self.n = int(n)
        w, h = cams[0].size
        with plt.ioff():
            self.fig, axes = plt.subplots(
                1, len(cams), figsize=(len(cams) * w / dpi, h / dpi + 0.3), dpi=dpi, squeeze=False
            )
        self.axes = list(axes[0])
        self.curves = {}
        self._lines = []
        self._marks = []
        for ax, im, cam in zip(self.axes, imgs, cams):
            ax.imshow(im, cmap="gray")
            ax.set_title(cam.name, fontsize=8)
            ax.set_axis_off()
            (ln,) = ax.plot([], [], "-", color="yellow", lw=1)
            (mk,) = ax.plot([], [], "+", color="red", ms=10)
            self._lines.append(ln)
            self._marks.append(mk)
        self.fig.canvas.mpl_connect("button_press_event", self._on_click)

    def select(self, camera_index: int, pixel) -> dict:
        """Pixel (u, v) in camera ``camera_index`` → {other camera index: curve (n, 2) [px]}."""
        if not 0 <= camera_index < len(self.cameras):
            raise InputError(f"camera index {camera_index} out of range")
        uv = np.asarray(pixel, float).reshape(2)
        tmpl = self.cameras[camera_index]
        self.curves = {}
        for k, (cam, ln, mk) in enumerate(zip(self.cameras, self._lines, self._marks)):
            if k == camera_index:
                mk.set_data([uv[0]], [uv[1]])
                ln.set_data([], [])
                continue
            mk.set_data([], [])
            curve = epipolar_curve(tmpl, uv, cam, self.depth_range_mm, self.n)
            self.curves[k] = curve
            ln.set_data(curve[:, 0], curve[:, 1])
        self.fig.canvas.draw_idle()
        return self.curves

    def _on_click(self, ev):
        if ev.inaxes not in self.axes or ev.xdata is None:
            return
        try:
            self.select(self.axes.index(ev.inaxes), (ev.xdata, ev.ydata))
        except Exception:
            log.exception("epipolar widget: click failed")
