"""2-D trajectory viewer of thesis A.2.6 as a thin ipywidgets + matplotlib (ipympl) widget.

The drawing is :class:`dapuzzo_nb.viz.trajectories.Trajectories2D`; this class keeps the state (frame,
direction, speed, mode, tail, camera, images on/off) and wires the controls to it: a frame slider, play
(forward or backward) with a variable speed [frames/s], the display modes *actual points*, *all trajs*,
*all trajs + actual crosses*, *trajs with tail* with the tail length, the camera whose image positions are
shown and whether its images are drawn behind them. Every control is also a method, so notebooks run
unattended and tests drive it headless (Agg).

``images``: a callable ``(camera, frame) -> array`` or a mapping ``{camera: {frame: array}}`` (e.g. the
session's images), or None (trajectories alone).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.viz import trajectories as V

__all__ = ["TrajectoryViewer"]


class TrajectoryViewer:
    """Viewer over a trajectory table (thesis A.2.6); ``viewer.widget()`` for the notebook UI."""

    def __init__(
        self,
        table: pd.DataFrame,
        *,
        camera=None,
        images=None,
        mode: str = "actual points",
        tail: int = 3,
        speed_fps: float = 5.0,
        figsize=(6, 4.5),
    ):
        import matplotlib.pyplot as plt

        self.table = T.validate_table(table, name="trajectory viewer")
        self.cameras = T.camera_names(self.table)
        self.images = images
        self.show_images = images is not None
        self.mode = mode
        self.tail = int(tail)
        self.direction = 1
        self.speed_fps = float(speed_fps)
        with plt.ioff():
            self.fig, self.ax = plt.subplots(figsize=figsize)
        self.camera = None
        self.plot = None
        self.set_camera(camera if camera is not None else (self.cameras[0] if self.cameras else None))
        self.frames = self.plot.frames
        self.frame = int(self.frames[0])
        self._ui = None
        self.redraw()

    # --- state -----------------------------------------------------------------------------------------
    def set_camera(self, camera):
        """A camera name (its ``u_<name>, v_<name>`` columns), a Camera (projects X, Y, Z), ``"front"`` (the X–Z
        plane of the object frame) or None (the first camera of the table, else the 2-D ``u, v``, else front)."""
        self.ax.clear()
        if camera is None:
            has_uv = all(c in self.table.columns for c in T.UV_2D)
            camera = self.cameras[0] if self.cameras else (None if has_uv else "front")
        self.camera = camera
        if camera == "front":
            pos, y_down = V.project_view(self.table[list(T.XYZ)].to_numpy(float), "front"), False
        else:
            pos = V.image_positions(self.table, camera)
            y_down = camera is not None or all(c in self.table.columns for c in T.UV_2D)
        self.plot = V.Trajectories2D(self.ax, self.table, pos, image_y_down=y_down)
        if hasattr(self, "frame"):
            self.redraw()

    def set_mode(self, mode: str):
        if mode not in V.MODES:
            raise InputError(f"TrajectoryViewer: mode must be one of {V.MODES}, not {mode!r}")
        self.mode = mode
        self.redraw()

    def set_tail(self, tail: int):
        if int(tail) < 1:
            raise InputError(f"TrajectoryViewer: tail must be >= 1 frame, got {tail}")
        self.tail = int(tail)
        self.redraw()

    def set_speed(self, fps: float):
        if not fps > 0:
            raise InputError(f"TrajectoryViewer: speed must be > 0 frames/s, got {fps}")
        self.speed_fps = float(fps)
        if self._ui is not None:
            self._ui["play"].interval = max(int(1000 / self.speed_fps), 10)

    def set_direction(self, direction: int):
        """+1 plays forward, −1 backward."""
        if direction not in (1, -1):
            raise InputError("TrajectoryViewer: direction must be +1 (forward) or -1 (backward)")
        self.direction = int(direction)

    def set_show_images(self, on: bool):
        self.show_images = bool(on) and self.images is not None
        self.redraw()

    def set_frame(self, frame: int):
        f = int(frame)
        if f < self.frames[0] or f > self.frames[-1]:
            raise InputError(f"TrajectoryViewer: frame {f} outside {self.frames[0]}..{self.frames[-1]}")
        self.frame = f
        if self._ui is not None and self._ui["slider"].value != f:
            self._ui["slider"].value = f  # its observer redraws
            return
        self.redraw()

    def step(self, n: int | None = None) -> int:
        """Advance by ``n`` frames (default: one in the play direction), wrapping at the ends (as playing)."""
        n = self.direction if n is None else int(n)
        lo, hi = int(self.frames[0]), int(self.frames[-1])
        f = lo + (self.frame - lo + n) % (hi - lo + 1)
        self.set_frame(f)
        return f

    def _image(self):
        if not self.show_images or self.images is None or not isinstance(self.camera, str):
            return None
        try:
            if callable(self.images):
                return self.images(self.camera, self.frame)
            return self.images[self.camera][self.frame]
        except (KeyError, IndexError, FileNotFoundError):
            return None

    def redraw(self) -> dict:
        img = self._image()
        self.plot.set_image(img)
        state = self.plot.draw(self.frame, self.mode, self.tail)
        cam = self.camera if isinstance(self.camera, str) else ("projected" if self.camera is not None else "u, v")
        cam += " + images" if img is not None else ""
        self.ax.set_title(f"frame {self.frame} · {self.mode} · {cam}", fontsize=9)
        self.fig.canvas.draw_idle()
        if getattr(self, "_out", None) is not None:
            self._show_static()
        return state

    # --- UI --------------------------------------------------------------------------------------------
    def widget(self):
        import ipywidgets as W

        lo, hi = int(self.frames[0]), int(self.frames[-1])
        slider = W.IntSlider(value=self.frame, min=lo, max=hi, description="frame", continuous_update=True)
        play = W.Play(value=0, min=0, max=10**9, step=1, interval=max(int(1000 / self.speed_fps), 10))
        speed = W.FloatLogSlider(value=self.speed_fps, base=10, min=-0.5, max=1.5, description="frames/s")
        direction = W.ToggleButtons(options=[("forward", 1), ("backward", -1)], value=self.direction)
        mode = W.Dropdown(options=list(V.MODES), value=self.mode, description="mode")
        tail = W.IntSlider(value=self.tail, min=1, max=max(hi - lo, 1), description="tail")
        cams = self.cameras + ["front"]
        camera = W.Dropdown(options=cams, value=self.camera if self.camera in cams else "front", description="view")
        images = W.Checkbox(value=self.show_images, description="images", disabled=self.images is None)
        slider.observe(lambda ch: self._on_slider(ch["new"]), "value")
        play.observe(lambda ch: self.step(), "value")
        speed.observe(lambda ch: self.set_speed(ch["new"]), "value")
        direction.observe(lambda ch: self.set_direction(ch["new"]), "value")
        mode.observe(lambda ch: self.set_mode(ch["new"]), "value")
        tail.observe(lambda ch: self.set_tail(ch["new"]), "value")
        camera.observe(lambda ch: self.set_camera(ch["new"]), "value")
        images.observe(lambda ch: self.set_show_images(ch["new"]), "value")
        self._ui = {"slider": slider, "play": play, "speed": speed, "mode": mode, "tail": tail}
        controls = W.VBox(
            [W.HBox([play, slider]), W.HBox([direction, speed]), W.HBox([mode, tail]), W.HBox([camera, images])]
        )
        if isinstance(self.fig.canvas, W.DOMWidget):  # ipympl: a live canvas
            view = self.fig.canvas
        else:  # inline backend: the figure re-shown in an Output after every redraw
            view = self._out = W.Output()
            self._show_static()
        return W.VBox([controls, view])

    def _show_static(self):
        from IPython.display import clear_output, display

        with self._out:
            clear_output(wait=True)
            display(self.fig)

    def _on_slider(self, value):
        self.frame = int(value)
        self.redraw()

    def frame_image(self) -> np.ndarray:
        """The current drawing as an RGB array (for static output and tests)."""
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
