"""3-D trajectory viewer / key-point editor of thesis A.2.7 (fig. A.25–A.28) as a thin PyVista + ipywidgets widget.

The maths is in :mod:`dapuzzo_nb.tracking.keypoints` (tracking, sets, JSON) and the drawing in
:func:`dapuzzo_nb.viz.trajectories.draw_scene`; this class keeps the editing state and wires the controls:

- the trajectory display modes of the 2-D viewer in 3-D, a frame slider, play forward or backward and
  single steps (free navigation of the PyVista view while playing);
- key-points: new (by name, or the next unplaced name of a template set), select, place over a tracked point
  by picking (:meth:`pick`: the tracked point nearest to the picked position at the current frame), cube size,
  move along X, Y, Z, connections between two names, track (forward and backward), the key-point
  trajectories with their connections at the current frame, save / load the set as JSON.

In a live JupyterLab the view is interactive (PyVista's trame backend, point picking on); under
papermill / nbmake (``PYVISTA_OFF_SCREEN=true``) the same calls render static images. Every control is a
method, so tests drive it headless.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T
from dapuzzo_nb.tracking.keypoints import KeyPoint, KeyPointSet, TrajectoryField, track_keypoints
from dapuzzo_nb.viz import trajectories as V

__all__ = ["KeypointEditor", "interactive_default"]

AXES = {"X": 0, "Y": 1, "Z": 2}


def interactive_default() -> bool:
    """True in a live session (a display-less interactive backend is possible), False under papermill/nbmake."""
    if os.environ.get("PYVISTA_OFF_SCREEN", "").lower() in ("1", "true", "yes"):
        return False
    try:
        import pyvista as pv

        return not pv.OFF_SCREEN
    except ImportError:  # pragma: no cover
        return False


class KeypointEditor:
    """3-D viewer and key-point editor over a trajectory table; ``editor.widget()`` for the notebook UI."""

    def __init__(
        self,
        table: pd.DataFrame,
        keypoint_set: KeyPointSet | None = None,
        *,
        size: float | None = None,
        frame: int | None = None,
        mode: str = "actual points",
        tail: int = 3,
        interactive: bool | None = None,
        window_size=(640, 480),
        frame_rate_hz: float | None = None,
    ):
        from dapuzzo_nb.viz.scene import prepare_offscreen

        self.table = T.validate_table(table, name="key-point editor")
        self.field = TrajectoryField(self.table, "key-point editor")
        self.frames = self.field.frames
        self.frame = int(frame if frame is not None else self.frames[0])
        self.set = keypoint_set if keypoint_set is not None else KeyPointSet("keypoints")
        self.size = float(size) if size is not None else self.default_size()
        self.mode = mode
        self.tail = int(tail)
        self.frame_rate_hz = frame_rate_hz
        self.current: str | None = None
        self.keypoints: pd.DataFrame | None = None
        self.messages: list[str] = []
        self.interactive = interactive_default() if interactive is None else bool(interactive)
        if not self.interactive:
            prepare_offscreen()
        import pyvista as pv

        self.plotter = pv.Plotter(off_screen=not self.interactive, window_size=tuple(int(v) for v in window_size))
        self.plotter.add_axes()
        self._ui = None
        self._camera_set = False
        self.redraw()

    # --- helpers ---------------------------------------------------------------------------------------
    def default_size(self) -> float:
        """4 × the median nearest-neighbour spacing of the tracked points at the current frame: a cube holding a
        few trajectories (a marker on the skin)."""
        from scipy.spatial import cKDTree

        p = V.points_at(self.table, self.frame)
        if len(p) < 2:
            return max(self.field.extent / 50, 1e-9)
        d, _ = cKDTree(p).query(p, k=2)
        return float(4 * np.median(d[:, 1]))

    def _say(self, msg: str):
        self.messages.append(msg)
        if self._ui is not None:
            self._ui["status"].value = msg

    def _definition(self, name: str) -> KeyPoint | None:
        defs = [k for k in self.set.keypoints if k.name == name]
        return defs[-1] if defs else None

    def _current_position(self):
        """The current key-point's position at the current frame (tracked, else its definition's), or None."""
        if self.current is None:
            return None
        if self.keypoints is not None:
            r = self.keypoints[(self.keypoints["keypoint"] == self.current) & (self.keypoints["frame"] == self.frame)]
            if len(r) and int(r["status"].iloc[0]) == 0:
                return r[list(T.XYZ)].to_numpy(float)[0]
        k = self._definition(self.current)
        if k is None or not k.placed or k.frame != self.frame:
            return None
        return np.asarray(k.position, float) if k.position is not None else self.field.position_of(k.point_id, k.frame)

    # --- navigation --------------------------------------------------------------------------------------
    def set_frame(self, frame: int):
        f = int(frame)
        if f < self.frames[0] or f > self.frames[-1]:
            raise InputError(f"KeypointEditor: frame {f} outside {self.frames[0]}..{self.frames[-1]}")
        self.frame = f
        self.redraw()

    def step(self, n: int = 1) -> int:
        lo, hi = int(self.frames[0]), int(self.frames[-1])
        self.set_frame(lo + (self.frame - lo + int(n)) % (hi - lo + 1))
        return self.frame

    def set_mode(self, mode: str):
        if mode not in V.MODES:
            raise InputError(f"KeypointEditor: mode must be one of {V.MODES}, not {mode!r}")
        self.mode = mode
        self.redraw()

    def set_tail(self, tail: int):
        if int(tail) < 1:
            raise InputError(f"KeypointEditor: tail must be >= 1, got {tail}")
        self.tail = int(tail)
        self.redraw()

    # --- key-points ---------------------------------------------------------------------------------------
    def new_keypoint(self, name: str | None = None) -> str:
        """Start editing key-point ``name`` (default: the set's first unplaced name, else k<N>)."""
        if name is None:
            unplaced = [k.name for k in self.set.keypoints if not k.placed]
            name = unplaced[0] if unplaced else f"k{len(self.set.names)}"
        if not str(name).strip():
            raise InputError("KeypointEditor: a key-point needs a name")
        self.current = str(name)
        self._say(f"editing key-point {self.current!r}: pick a tracked point")
        return self.current

    def select(self, name: str):
        if name not in self.set.names:
            raise InputError(f"KeypointEditor: no key-point {name!r} (have {', '.join(self.set.names)})")
        self.current = name
        self.redraw()

    def pick(self, xyz) -> KeyPoint:
        """Place the current key-point over the tracked point nearest to ``xyz`` at the current frame."""
        if self.current is None:
            self.new_keypoint()
        r, d = self.field.nearest(self.frame, xyz)
        kp = KeyPoint(self.current, frame=self.frame, position=tuple(self.field.xyz[r]), size=self.size)
        self.set = self.set.with_keypoint(kp)
        self._say(
            f"{self.current!r} placed on point {int(self.field.point_id[r])} at frame {self.frame} ({d:.3g} away)"
        )
        self.redraw()
        return kp

    def _replace_current(self, **changes) -> KeyPoint:
        k = self._definition(self.current) if self.current else None
        if k is None or not k.placed:
            raise InputError("KeypointEditor: place the key-point first (pick a tracked point)")
        pos = np.asarray(k.position, float) if k.position is not None else self.field.position_of(k.point_id, k.frame)
        new = KeyPoint(
            k.name, frame=k.frame, position=tuple(changes.get("position", pos)), size=changes.get("size", k.size)
        )
        self.set = self.set.with_keypoint(new)
        self.redraw()
        return new

    def set_size(self, size: float) -> None:
        """Cube size for the current key-point (and the next ones)."""
        if not size > 0:
            raise InputError(f"KeypointEditor: size must be > 0, got {size}")
        self.size = float(size)
        k = self._definition(self.current) if self.current else None
        if k is not None and k.placed:
            self._replace_current(size=self.size)
        else:
            self.redraw()

    def move(self, axis: str, delta: float) -> KeyPoint:
        """Move the current key-point's definition along X, Y or Z by ``delta`` (A.27 right)."""
        if axis not in AXES:
            raise InputError(f"KeypointEditor: axis must be X, Y or Z, got {axis!r}")
        k = self._definition(self.current) if self.current else None
        if k is None or not k.placed:
            raise InputError("KeypointEditor: place the key-point first (pick a tracked point)")
        pos = np.asarray(k.position, float) if k.position is not None else self.field.position_of(k.point_id, k.frame)
        pos[AXES[axis]] += float(delta)
        return self._replace_current(position=pos)

    def connect(self, a: str, b: str):
        for n in (a, b):
            if n not in self.set.names:
                raise InputError(f"KeypointEditor: no key-point {n!r} to connect")
        if a == b:
            raise InputError("KeypointEditor: a connection needs two different key-points")
        self.set = self.set.with_connection(a, b)
        self.redraw()

    def delete(self, name: str):
        self.set = self.set.without(name)
        if self.current == name:
            self.current = None
        self.redraw()

    def track(self) -> pd.DataFrame:
        """Track every placed key-point (forward and backward); the result is drawn and returned."""
        self.keypoints = track_keypoints(self.field, self.set, frame_rate_hz=self.frame_rate_hz)
        n = self.keypoints.groupby("keypoint")["status"].apply(lambda s: int((s == 0).sum()))
        self._say("tracked: " + ", ".join(f"{k} {v} frames" for k, v in n.items()))
        self.redraw()
        return self.keypoints

    def save(self, path):
        return self.set.save(path)

    def load(self, path):
        self.set = KeyPointSet.load(path)
        self.current = None
        self.keypoints = None
        self.redraw()
        return self.set

    # --- drawing -------------------------------------------------------------------------------------------
    def redraw(self) -> dict:
        pos = self._current_position()
        cube = (pos, self._definition(self.current).size or self.size) if pos is not None else None
        placed = [k for k in self.set.keypoints if k.placed and k.frame == self.frame]
        marks = [np.asarray(k.position) for k in placed if k.position is not None]
        state = V.draw_scene(
            self.plotter,
            self.table,
            self.frame,
            self.mode,
            self.tail,
            keypoints=self.keypoints,
            connections=self.set.connections,
            cube=cube,
            highlight=np.asarray(marks) if marks and self.keypoints is None else None,
        )
        if not self._camera_set:
            self.plotter.view_xz()
            self.plotter.camera.azimuth = 0
            self._camera_set = True
        state.update(current=self.current, placed=len([k for k in self.set.keypoints if k.placed]))
        self.state = state
        if self._ui is not None:
            self._refresh_ui()
        return state

    def screenshot(self) -> np.ndarray:
        """The current view as an RGB array."""
        return np.asarray(self.plotter.screenshot(return_img=True))

    # --- UI ------------------------------------------------------------------------------------------------
    def widget(self):
        import ipywidgets as W

        lo, hi = int(self.frames[0]), int(self.frames[-1])
        ui = {
            "frame": W.IntSlider(value=self.frame, min=lo, max=hi, description="frame"),
            "back": W.Button(description="◀"),
            "fwd": W.Button(description="▶"),
            "play": W.Play(value=0, min=0, max=10**9, step=1, interval=300),
            "direction": W.ToggleButtons(options=[("forward", 1), ("backward", -1)], value=1),
            "mode": W.Dropdown(options=list(V.MODES), value=self.mode, description="mode"),
            "tail": W.IntSlider(value=self.tail, min=1, max=max(hi - lo, 1), description="tail"),
            "name": W.Text(value="", placeholder="key-point name", description="key-point"),
            "new": W.Button(description="new"),
            "select": W.Dropdown(options=self.set.names, description="select"),
            "size": W.FloatText(value=self.size, description="cube size"),
            "step": W.FloatText(value=self.size / 4, description="move step"),
            "conn_a": W.Dropdown(options=self.set.names, description="connect"),
            "conn_b": W.Dropdown(options=self.set.names),
            "connect": W.Button(description="add connection"),
            "track": W.Button(description="track", button_style="primary"),
            "path": W.Text(value="keypoints.json", description="JSON"),
            "save": W.Button(description="save"),
            "loadb": W.Button(description="load"),
            "status": W.Label(value=""),
        }
        moves = []
        for ax in AXES:
            for sign, lab in ((-1, "−"), (1, "+")):
                b = W.Button(description=f"{ax}{lab}", layout=W.Layout(width="48px"))
                b.on_click(lambda _b, a=ax, s=sign: self._guard(self.move, a, s * ui["step"].value))
                moves.append(b)
        ui["frame"].observe(lambda ch: self._guard(self.set_frame, ch["new"]), "value")
        ui["play"].observe(lambda ch: self._guard(self.step, ui["direction"].value), "value")
        ui["back"].on_click(lambda _b: self._guard(self.step, -1))
        ui["fwd"].on_click(lambda _b: self._guard(self.step, 1))
        ui["mode"].observe(lambda ch: self._guard(self.set_mode, ch["new"]), "value")
        ui["tail"].observe(lambda ch: self._guard(self.set_tail, ch["new"]), "value")
        ui["new"].on_click(lambda _b: self._guard(self.new_keypoint, ui["name"].value or None))
        ui["select"].observe(lambda ch: ch["new"] and self._guard(self.select, ch["new"]), "value")
        ui["size"].observe(lambda ch: self._guard(self.set_size, ch["new"]), "value")
        ui["connect"].on_click(lambda _b: self._guard(self.connect, ui["conn_a"].value, ui["conn_b"].value))
        ui["track"].on_click(lambda _b: self._guard(self.track))
        ui["save"].on_click(lambda _b: self._guard(self.save, ui["path"].value))
        ui["loadb"].on_click(lambda _b: self._guard(self.load, ui["path"].value))
        self._ui = ui
        if self.interactive:
            self.plotter.enable_point_picking(callback=lambda p: self._guard(self.pick, p), show_message=False)
            view = self.plotter.show(jupyter_backend="trame", return_viewer=True)
        else:
            view = W.Image(value=self._png(), format="png")
            ui["image"] = view
        controls = W.VBox(
            [
                W.HBox([ui["play"], ui["direction"], ui["back"], ui["frame"], ui["fwd"]]),
                W.HBox([ui["mode"], ui["tail"]]),
                W.HBox([ui["name"], ui["new"], ui["select"]]),
                W.HBox([ui["size"], ui["step"]]),
                W.HBox(moves),
                W.HBox([ui["conn_a"], ui["conn_b"], ui["connect"], ui["track"]]),
                W.HBox([ui["path"], ui["save"], ui["loadb"]]),
                ui["status"],
            ]
        )
        return W.VBox([controls, view])

    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except InputError as e:
            self._say(str(e))
            return None

    def _png(self) -> bytes:
        import io

        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.screenshot()).save(buf, format="png")
        return buf.getvalue()

    def _refresh_ui(self):
        ui = self._ui
        names = self.set.names
        for key in ("select", "conn_a", "conn_b"):
            if list(ui[key].options) != names:
                ui[key].options = names
        if "image" in ui:
            ui["image"].value = self._png()
        else:
            self.plotter.render()
