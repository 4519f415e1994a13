"""Point-cloud viewer/editor of thesis appendix A.2.5 as a thin ipywidgets + matplotlib (ipympl) widget.

All maths lives in :mod:`dapuzzo_nb.viz.pointcloud` (virtual camera, eq. A.1–A.3, anaglyph,
polygon selection); this class only keeps the state (camera, deleted and selected points) and wires
matplotlib events and buttons to those functions.

- mode "select": lasso (``matplotlib.widgets.LassoSelector``) selects the points whose
  back-projection lies inside the hand-drawn region (fig. A.20); selected points are drawn grey; a click
  shows the number, coordinates, σ and colour of the nearest point;
- mode "rectangle": a dragged rectangle (``RectangleSelector``) selects the points inside it;
- mode "rotate": dragging turns the camera about the cloud centre (α1 = −π Δu / w, α2 = π Δv / h);
- mode "pan": dragging moves the camera in its image plane so that the cloud follows the mouse;
- buttons: home (fig. A.16), zoom in/out (eq. A.1, ±``zoom_fraction`` of the distance), rotate
  ←→↑↓ by ``rotate_step`` rad, stereo (red/green, α_stereo), delete selected, keep selected as a
  separate cloud, save the current cloud.

Use ``%matplotlib widget`` (ipympl) for a live canvas; every action is also a method, so notebooks
run unattended and tests drive it headless (Agg) with synthetic mouse events.
"""

from __future__ import annotations

import logging

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface.cloud import PointCloud
from dapuzzo_nb.viz import pointcloud as V

__all__ = ["CloudEditor"]

log = logging.getLogger(__name__)


class CloudEditor:
    """Viewer/editor over a :class:`PointCloud` (thesis A.2.5); ``editor.widget()`` for the notebook UI."""

    MODES = ("select", "rectangle", "rotate", "pan")

    def __init__(
        self,
        cloud: PointCloud,
        *,
        window_px=(480, 360),
        persp: float = V.PERSP,
        rotate_step: float = 0.1,
        zoom_fraction: float = 0.1,
        point_size: float = 4.0,
        alpha_stereo: float = V.ALPHA_STEREO,
        dpi: int = 100,
    ):
        import matplotlib.pyplot as plt
        from matplotlib.widgets import LassoSelector, RectangleSelector

        if not isinstance(cloud, PointCloud) or len(cloud) == 0:
            raise InputError("CloudEditor: 'cloud' must be a non-empty PointCloud")
        self.original = cloud
        self.kept = np.ones(len(cloud), dtype=bool)  # False: deleted
        self.selected = np.zeros(len(cloud), dtype=bool)
        self.centre = V.cloud_centre(cloud)
        self.home_camera = V.initial_view(cloud, window_px, persp)
        self.camera = self.home_camera
        self.rotate_step = float(rotate_step)
        self.zoom_fraction = float(zoom_fraction)
        self.alpha_stereo = float(alpha_stereo)
        self.stereo = False
        self.mode = "select"
        self.point_size = float(point_size)
        self.stored: list[PointCloud] = []
        self.messages: list[str] = []
        self._drag = None
        w, h = self.home_camera.size
        with plt.ioff():
            self.fig = plt.figure(figsize=(w / dpi, h / dpi + 0.4), dpi=dpi)
        self.ax = self.fig.add_axes((0.0, 0.1, 1.0, 0.9))
        self.ax.set_xlim(-0.5, w - 0.5)
        self.ax.set_ylim(h - 0.5, -0.5)
        self.ax.set_aspect("equal")
        self.ax.set_xticks([])
        self.ax.set_yticks([])
        self._scatter = self.ax.scatter([], [], s=self.point_size, linewidths=0)
        self._scatter2 = self.ax.scatter([], [], s=self.point_size, linewidths=0, color="green")
        self._text = self.fig.text(0.01, 0.02, "", fontsize=7, family="monospace")
        self._lasso = LassoSelector(self.ax, onselect=self._on_lasso, useblit=False)
        self._rect = RectangleSelector(self.ax, self._on_rectangle, useblit=False, interactive=False)
        self._rect.set_active(False)
        self._cids = [
            self.fig.canvas.mpl_connect("button_press_event", self._on_press),
            self.fig.canvas.mpl_connect("motion_notify_event", self._on_motion),
            self.fig.canvas.mpl_connect("button_release_event", self._on_release),
        ]
        self._ui = None
        self.redraw()

    # --- state -----------------------------------------------------------------------------
    @property
    def cloud(self) -> PointCloud:
        """The cloud without the deleted points."""
        return self.original.subset(self.kept)

    @property
    def selected_cloud(self) -> PointCloud:
        return self.original.subset(self.selected & self.kept)

    def _say(self, msg: str):
        self.messages.append(msg)
        log.info(msg)
        if self._ui is not None:
            self._ui["status"].value = msg

    # --- navigation (eq. A.1–A.3) -------------------------------------------------------------
    def home(self):
        self.camera = self.home_camera
        self.redraw()

    def zoom_by(self, dzoom_mm: float):
        """Eq. A.1: positive = away from the cloud."""
        self.camera = V.zoom(self.camera, dzoom_mm)
        self.redraw()

    def zoom_in(self):
        self.zoom_by(-self.zoom_fraction * self._distance())

    def zoom_out(self):
        self.zoom_by(self.zoom_fraction * self._distance())

    def pan_by(self, dhor_mm: float, dvert_mm: float):
        self.camera = V.pan(self.camera, dhor_mm, dvert_mm)
        self.redraw()

    def rotate_by(self, alpha1: float, alpha2: float):
        self.camera = V.rotate(self.camera, alpha1, alpha2, self.centre)
        self.redraw()

    def set_stereo(self, on: bool, alpha_stereo: float | None = None):
        self.stereo = bool(on)
        if alpha_stereo is not None:
            self.alpha_stereo = float(alpha_stereo)
        self.redraw()

    def set_mode(self, mode: str):
        if mode not in self.MODES:
            raise InputError(f"CloudEditor: mode must be one of {self.MODES}, not {mode!r}")
        self.mode = mode
        self._lasso.set_active(mode == "select")
        self._rect.set_active(mode == "rectangle")

    def _distance(self) -> float:
        return float(np.linalg.norm(self.camera.projection_centre_mm - self.centre))

    def _mm_per_px(self) -> float:
        return self._distance() * self.camera.pixel_mm[0] / self.camera.c_mm

    # --- selection and editing -----------------------------------------------------------------
    def select_polygon(self, vertices_px, add: bool = False) -> int:
        """Select the (not deleted) points inside a polygon of the current view [px]; returns the count."""
        mask = V.select_in_polygon(self.original.xyz, self.camera, vertices_px) & self.kept
        self.selected = (self.selected | mask) if add else mask
        self.redraw()
        return int(self.selected.sum())

    def select_rectangle(self, corner_a_px, corner_b_px, add: bool = False) -> int:
        mask = V.select_in_rectangle(self.original.xyz, self.camera, corner_a_px, corner_b_px) & self.kept
        self.selected = (self.selected | mask) if add else mask
        self.redraw()
        return int(self.selected.sum())

    def pick(self, u: float, v: float, max_px: float = 5.0) -> dict | None:
        """Information on the (not deleted) point nearest to pixel (u, v) of the view, or None."""
        idx = np.flatnonzero(self.kept)
        j = V.pick_point(self.original.xyz[idx], self.camera, (u, v), max_px) if idx.size else None
        if j is None:
            self._say("no point there")
            return None
        info = V.point_info(self.original, idx[j])
        self._say(", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items()))
        return info

    def clear_selection(self):
        self.selected[:] = False
        self.redraw()

    def delete_selected(self) -> int:
        n = int((self.selected & self.kept).sum())
        self.kept &= ~self.selected
        self.selected[:] = False
        self._say(f"deleted {n} points, {int(self.kept.sum())} left")
        self.redraw()
        return n

    def store_selected(self, path=None) -> PointCloud:
        """Keep the selected points as a separate cloud (appended to ``stored``; written if ``path``)."""
        sub = self.selected_cloud
        if len(sub) == 0:
            raise InputError("CloudEditor: no points selected")
        self.stored.append(sub)
        if path is not None:
            from dapuzzo_nb.surface.io import write_point_cloud

            write_point_cloud(path, sub)
        self._say(f"stored {len(sub)} selected points" + (f" in {path}" if path else ""))
        return sub

    def save(self, path):
        """Write the current (edited) cloud (.ply or .csv)."""
        from dapuzzo_nb.surface.io import write_point_cloud

        p = write_point_cloud(path, self.cloud)
        self._say(f"saved {len(self.cloud)} points in {p}")
        return p

    # --- drawing -----------------------------------------------------------------------------
    def _colours(self, idx) -> np.ndarray:
        c = self.original.colour
        if c is None:
            rgba = np.tile([0.1, 0.1, 0.4, 1.0], (len(idx), 1))
        else:
            c = c[idx].astype(float) / 255.0
            rgb = np.repeat(c[:, None], 3, axis=1) if c.ndim == 1 else c
            rgba = np.column_stack([rgb, np.ones(len(idx))])
        rgba[self.selected[idx]] = (0.6, 0.6, 0.6, 1.0)  # fig. A.21: selected points grey
        return rgba

    def redraw(self):
        idx = np.flatnonzero(self.kept)
        uv = self.camera.project(self.original.xyz[idx]) if idx.size else np.zeros((0, 2))
        self._scatter.set_offsets(uv)
        if self.stereo:
            _, right = V.stereo_pair(self.camera, self.centre, self.alpha_stereo)
            uv2 = right.project(self.original.xyz[idx]) if idx.size else np.zeros((0, 2))
            self._scatter.set_color("red")
            self._scatter2.set_offsets(uv2)
            self._scatter2.set_visible(True)
        else:
            self._scatter.set_color(self._colours(idx))
            self._scatter2.set_visible(False)
        X0 = self.camera.projection_centre_mm
        om, ph, ka = self.camera.angles
        self._text.set_text(
            f"X0 {X0[0]:.1f} {X0[1]:.1f} {X0[2]:.1f} mm  ω φ κ {om:.3f} {ph:.3f} {ka:.3f} rad  "
            f"c {self.camera.c_mm:.2f} mm  {idx.size} pts, {int(self.selected.sum())} selected"
        )
        self.fig.canvas.draw_idle()

    # --- matplotlib events ---------------------------------------------------------------------
    def _on_lasso(self, verts):
        try:
            if len(verts) >= 3 and np.ptp(np.asarray(verts), axis=0).max() > 1.0:
                n = self.select_polygon(verts)
                self._say(f"{n} points selected")
            elif len(verts):
                self.pick(*verts[0])  # a click without drawing: point information
        except Exception as e:  # widget callbacks swallow exceptions: report them
            self._say(f"selection failed: {e}")

    def _on_rectangle(self, press, release):
        try:
            if press.xdata is None or release.xdata is None:
                return
            n = self.select_rectangle((press.xdata, press.ydata), (release.xdata, release.ydata))
            self._say(f"{n} points selected")
        except Exception as e:  # widget callbacks swallow exceptions: report them
            self._say(f"selection failed: {e}")

    def _on_press(self, event):
        if self.mode in ("select", "rectangle") or event.inaxes is not self.ax or event.xdata is None:
            return
        self._drag = (event.xdata, event.ydata, self.camera)

    def _on_motion(self, event):
        if self._drag is None or event.xdata is None:
            return
        u0, v0, cam0 = self._drag
        du, dv = event.xdata - u0, event.ydata - v0
        w, h = cam0.size
        try:
            if self.mode == "rotate":
                self.camera = V.rotate(cam0, -np.pi * du / w, np.pi * dv / h, self.centre)
            elif self.mode == "pan":
                s = float(np.linalg.norm(cam0.projection_centre_mm - self.centre)) * cam0.pixel_mm[0] / cam0.c_mm
                self.camera = V.pan(cam0, -du * s, dv * s)  # image v is down, camera y is up
            self.redraw()
        except Exception as e:
            self._say(f"navigation failed: {e}")

    def _on_release(self, event):
        if self._drag is not None:
            self._on_motion(event)
        self._drag = None

    # --- ipywidgets UI -------------------------------------------------------------------------
    def widget(self):
        """The notebook UI: toolbar, canvas (live with ipympl) and a status line."""
        import ipywidgets as W

        if self._ui is not None:
            return self._ui["box"]
        out = W.Output()

        def safe(fn):
            def handler(*_):
                try:
                    fn()
                except Exception as e:  # noqa: BLE001 - shown to the user, never lost
                    self._say(f"error: {e}")

            return handler

        s = self.rotate_step
        buttons = {
            "home": (W.Button(description="home", tooltip="initial view (fig. A.16)"), self.home),
            "zoom_in": (W.Button(description="zoom +"), self.zoom_in),
            "zoom_out": (W.Button(description="zoom −"), self.zoom_out),
            "left": (W.Button(description="◀"), lambda: self.rotate_by(-s, 0.0)),
            "right": (W.Button(description="▶"), lambda: self.rotate_by(s, 0.0)),
            "up": (W.Button(description="▲"), lambda: self.rotate_by(0.0, s)),
            "down": (W.Button(description="▼"), lambda: self.rotate_by(0.0, -s)),
            "delete": (W.Button(description="delete selected", button_style="danger"), self.delete_selected),
            "store": (W.Button(description="keep selected as new cloud"), lambda: self.store_selected()),
            "clear": (W.Button(description="clear selection"), self.clear_selection),
        }
        for b, fn in buttons.values():
            b.layout.width = "auto"
            b.on_click(safe(fn))
        mode = W.ToggleButtons(options=list(self.MODES), value=self.mode, description="drag")
        mode.observe(lambda ch: safe(lambda: self.set_mode(ch["new"]))(), names="value")
        stereo = W.Checkbox(value=self.stereo, description="stereo (red/green)")
        stereo.observe(lambda ch: safe(lambda: self.set_stereo(ch["new"]))(), names="value")
        path = W.Text(value="edited.ply", description="file")
        save = W.Button(description="save")
        save.on_click(safe(lambda: self.save(path.value)))
        status = W.Label(value="")
        canvas = self.fig.canvas if isinstance(self.fig.canvas, W.DOMWidget) else out
        if canvas is out:
            with out:
                from IPython.display import display

                display(self.fig)
        box = W.VBox(
            [
                W.HBox([buttons[k][0] for k in ("home", "zoom_in", "zoom_out", "left", "right", "up", "down")]),
                W.HBox([mode, stereo]),
                canvas,
                W.HBox([buttons[k][0] for k in ("delete", "store", "clear")] + [path, save]),
                status,
            ]
        )
        self._ui = {
            "box": box,
            "buttons": {k: b for k, (b, _) in buttons.items()},
            "mode": mode,
            "stereo": stereo,
            "path": path,
            "save": save,
            "status": status,
            "output": out,
        }
        return box

    def close(self):
        import matplotlib.pyplot as plt

        for cid in self._cids:
            self.fig.canvas.mpl_disconnect(cid)
        plt.close(self.fig)
