"""Drawing of trajectory tables and key-points (thesis A.2.6, A.2.7, fig. 7.9, 7.28, 7.30, A.22–A.28).

Display modes (:data:`MODES`, the thesis's names): ``"actual points"`` (the points of the current frame),
``"all trajs"`` (complete trajectories), ``"all trajs + actual crosses"`` (complete trajectories with a cross
at the current frame; for few trajectories) and ``"trajs with tail"`` (the current points with their last
*tail* frames).

- 2-D (matplotlib): :class:`Trajectories2D` draws image positions — the ``u_<camera>, v_<camera>`` columns
  of a table, the ``u, v`` of a 2-D table, or X, Y, Z projected by a :class:`~dapuzzo_nb.camera.Camera` — over
  an image or alone, and updates its artists per frame (fast enough to play).
- 3-D (PyVista): :func:`trajectory_lines`, :func:`tail_lines`, :func:`points_at`, :func:`keypoint_lines` build
  meshes; :func:`draw_scene` puts the current state into a plotter (named actors, replaced on update);
  :func:`displacement_lines` the displacement vectors from the previous frame (fig. 7.7, 7.23).
- Three views (matplotlib): :func:`plot_keypoint_views` projects key-point trajectories and their
  connections on front / half / lateral / top planes (fig. 7.28, 7.30); :func:`plot_before_after` shows a
  trajectory field before and after filtering (fig. 7.9).

Nothing here holds state between calls except the artists of a :class:`Trajectories2D`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T

__all__ = [
    "MODES",
    "VIEWS",
    "image_positions",
    "Trajectories2D",
    "trajectory_lines",
    "tail_lines",
    "points_at",
    "keypoint_lines",
    "displacements",
    "displacement_lines",
    "draw_scene",
    "plot_keypoint_views",
    "plot_before_after",
    "project_view",
]

MODES = ("actual points", "all trajs", "all trajs + actual crosses", "trajs with tail")
#: view name → (azimuth about Z [deg] from the front (−Y), elevation [deg]); "top" looks down Z
VIEWS = {"front": (0.0, 0.0), "half": (45.0, 0.0), "lateral": (90.0, 0.0), "top": (0.0, 90.0)}


def _check_mode(mode):
    if mode not in MODES:
        raise InputError(f"display mode must be one of {MODES}, got {mode!r}")


class _Rows:
    """Tracked rows sorted by trajectory and frame with the previous row of the same trajectory."""

    def __init__(self, table: pd.DataFrame, xy: np.ndarray):
        tr = table[T.STATUS].to_numpy() == 0 if T.STATUS in table.columns else np.ones(len(table), bool)
        ok = tr & np.isfinite(xy).all(axis=1)
        self.frame = table["frame"].to_numpy()[ok]
        pid = table["point_id"].to_numpy()[ok]
        self.xy = np.asarray(xy, float)[ok]
        order = np.lexsort((self.frame, pid))
        self.frame, pid, self.xy = self.frame[order], pid[order], self.xy[order]
        self.seg = T.segment_ids(pid, self.frame)
        n = len(self.seg)
        self.prev = np.full(n, -1, np.int64)
        if n > 1:
            same = self.seg[1:] == self.seg[:-1]
            self.prev[1:][same] = np.arange(n - 1)[same]
        n_seg = int(self.seg.max()) + 1 if n else 0
        self.first = np.full(n_seg, np.iinfo(np.int64).max)
        self.last = np.full(n_seg, np.iinfo(np.int64).min)
        np.minimum.at(self.first, self.seg, self.frame)
        np.maximum.at(self.last, self.seg, self.frame)

    def at(self, frame):
        return np.flatnonzero(self.frame == frame)

    def all_segments(self):
        """(k, 2, d) line pieces of every trajectory."""
        i = np.flatnonzero(self.prev >= 0)
        return np.stack([self.xy[self.prev[i]], self.xy[i]], axis=1)

    def tail_segments(self, frame, tail):
        """Pieces of the trajectories present at ``frame`` over their last ``tail`` frames."""
        live = (self.first[self.seg] <= frame) & (self.last[self.seg] >= frame)
        i = np.flatnonzero(live & (self.prev >= 0) & (self.frame <= frame) & (self.frame > frame - tail))
        return np.stack([self.xy[self.prev[i]], self.xy[i]], axis=1)

    def polylines(self):
        """List of (m, d) arrays, one per trajectory."""
        if len(self.seg) == 0:
            return []
        cut = np.flatnonzero(np.diff(self.seg)) + 1
        return [p for p in np.split(self.xy, cut) if len(p) >= 2]


def image_positions(table: pd.DataFrame, camera=None) -> np.ndarray:
    """(n, 2) image positions [px] of the rows: ``camera`` a camera name (``u_<name>, v_<name>`` columns), a
    :class:`~dapuzzo_nb.camera.Camera` (projects X, Y, Z), or None (the ``u, v`` columns of a 2-D table; else the
    first camera of the table; else the front view X, Z)."""
    if camera is not None and not isinstance(camera, str):
        xyz = table[list(T.XYZ)].to_numpy(float)
        uv = np.full((len(table), 2), np.nan)
        ok = np.isfinite(xyz).all(axis=1)
        if ok.any():
            uv[ok] = camera.project(xyz[ok])
        return uv
    if isinstance(camera, str):
        u, v = T.uv_columns(camera)
        if u not in table.columns or v not in table.columns:
            raise InputError(f"no image columns {u}, {v} in the table (cameras: {', '.join(T.camera_names(table))})")
        return table[[u, v]].to_numpy(float)
    if all(c in table.columns for c in T.UV_2D):
        return table[list(T.UV_2D)].to_numpy(float)
    cams = T.camera_names(table)
    if cams:
        return image_positions(table, cams[0])
    return project_view(table[list(T.XYZ)].to_numpy(float), "front")


class Trajectories2D:
    """A trajectory field drawn into a matplotlib axes (thesis A.2.6); :meth:`draw` updates it per frame.

    positions: (n, 2) per row of ``table`` (:func:`image_positions`). image_y_down: image convention (v down).
    """

    def __init__(self, ax, table: pd.DataFrame, positions: np.ndarray, *, image_y_down: bool = True, color="tab:red"):
        from matplotlib.collections import LineCollection

        self.ax = ax
        self.rows = _Rows(table, positions)
        if len(self.rows.seg) == 0:
            raise InputError("nothing to draw: no tracked row with an image position")
        self.frames = np.unique(self.rows.frame)
        self._lines = LineCollection([], colors=color, linewidths=0.8, alpha=0.8)
        ax.add_collection(self._lines)
        (self._points,) = ax.plot([], [], ".", color=color, ms=3)
        (self._crosses,) = ax.plot([], [], "x", color="yellow", ms=5, mew=1)
        self._image = None
        lo, hi = np.nanmin(self.rows.xy, axis=0), np.nanmax(self.rows.xy, axis=0)
        pad = 0.03 * max(float((hi - lo).max()), 1e-9)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim((hi[1] + pad, lo[1] - pad) if image_y_down else (lo[1] - pad, hi[1] + pad))
        ax.set_aspect("equal")
        self.state = {}

    def set_image(self, image):
        """Show ``image`` (2-D grey or RGB array, pixel centres at integers) behind the trajectories; None: hide."""
        if image is None:
            if self._image is not None:
                self._image.set_visible(False)
            return
        img = np.asarray(image)
        h, w = img.shape[:2]
        ext = (-0.5, w - 0.5, h - 0.5, -0.5)
        if self._image is None:
            self._image = self.ax.imshow(img, cmap="gray", extent=ext, zorder=0)
            self.ax.set_xlim(-0.5, w - 0.5)
            self.ax.set_ylim(h - 0.5, -0.5)
        else:
            self._image.set_data(img)
            self._image.set_extent(ext)
            self._image.set_visible(True)

    def draw(self, frame: int, mode: str = "actual points", tail: int = 1) -> dict:
        """Update the artists for ``frame``; returns what is shown (counts, for tests and status lines)."""
        _check_mode(mode)
        r = self.rows
        cur = r.at(frame)
        segs = np.empty((0, 2, 2))
        if mode in ("all trajs", "all trajs + actual crosses"):
            segs = r.all_segments()
        elif mode == "trajs with tail":
            segs = r.tail_segments(frame, max(int(tail), 1))
        self._lines.set_segments(list(segs))
        show_pts = mode in ("actual points", "trajs with tail")
        pts = r.xy[cur] if show_pts else np.empty((0, 2))
        self._points.set_data(pts[:, 0], pts[:, 1])
        cr = r.xy[cur] if mode == "all trajs + actual crosses" else np.empty((0, 2))
        self._crosses.set_data(cr[:, 0], cr[:, 1])
        self.state = {"frame": int(frame), "mode": mode, "points": len(pts), "crosses": len(cr), "segments": len(segs)}
        return self.state


# --- 3-D (PyVista) ------------------------------------------------------------------------------------


def _pv():
    import pyvista as pv

    return pv


def _lines_polydata(pieces: np.ndarray):
    pv = _pv()
    if len(pieces) == 0:
        return pv.PolyData()
    pts = pieces.reshape(-1, 3)
    n = len(pieces)
    cells = np.column_stack([np.full(n, 2), 2 * np.arange(n), 2 * np.arange(n) + 1]).ravel()
    return pv.PolyData(pts, lines=cells)


def _rows3d(table):
    return _Rows(table, table[list(T.XYZ)].to_numpy(float))


def trajectory_lines(table: pd.DataFrame):
    """pv.PolyData of every trajectory (line pieces between consecutive frames)."""
    return _lines_polydata(_rows3d(table).all_segments())


def tail_lines(table: pd.DataFrame, frame: int, tail: int):
    """pv.PolyData of the trajectories present at ``frame`` over their last ``tail`` frames."""
    return _lines_polydata(_rows3d(table).tail_segments(frame, max(int(tail), 1)))


def points_at(table: pd.DataFrame, frame: int) -> np.ndarray:
    """(n, 3) tracked positions at ``frame``."""
    t = table[table["frame"].to_numpy() == frame]
    if T.STATUS in t.columns:
        t = t[t[T.STATUS].to_numpy() == 0]
    return t[list(T.XYZ)].to_numpy(float)


def keypoint_lines(keypoints: pd.DataFrame, frame: int, connections) -> np.ndarray:
    """(k, 2, 3) connection segments between the key-points tracked at ``frame``."""
    kp = keypoints[(keypoints["frame"] == frame) & (keypoints.get("status", 0) == 0)]
    pos = {k: p for k, p in zip(kp["keypoint"], kp[list(T.XYZ)].to_numpy(float))}
    segs = [(pos[a], pos[b]) for a, b in connections if a in pos and b in pos]
    return np.asarray(segs, float).reshape(-1, 2, 3)


def displacements(table: pd.DataFrame, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(point_id (n,), position at ``frame`` − 1 (n, 3), displacement to ``frame`` (n, 3) [mm]) of the points
    tracked at both frames."""
    t = T.tracked_rows(table)
    a = t[t["frame"].to_numpy() == frame - 1].set_index("point_id")[list(T.XYZ)]
    b = t[t["frame"].to_numpy() == frame].set_index("point_id")[list(T.XYZ)]
    both = a.index.intersection(b.index)
    p0 = a.loc[both].to_numpy(float)
    return both.to_numpy(), p0, b.loc[both].to_numpy(float) - p0


def displacement_lines(table: pd.DataFrame, frame: int, exaggeration: float = 1.0):
    """pv.PolyData of the displacement vectors from ``frame`` − 1 to ``frame`` (fig. 7.7, 7.23): one line per point
    from its previous position, ``exaggeration`` times its length; point data "displacement_mm" (the true
    length)."""
    if not (float(exaggeration) > 0):
        raise InputError(f"displacement_lines: exaggeration must be > 0, got {exaggeration}")
    _, p0, d = displacements(table, frame)
    lines = _lines_polydata(np.stack([p0, p0 + float(exaggeration) * d], axis=1))
    if lines.n_points:
        lines.point_data["displacement_mm"] = np.repeat(np.linalg.norm(d, axis=1), 2)
    return lines


def draw_scene(
    plotter,
    table: pd.DataFrame,
    frame: int,
    mode: str = "actual points",
    tail: int = 1,
    *,
    keypoints: pd.DataFrame | None = None,
    connections=(),
    cube=None,
    highlight=None,
) -> dict:
    """Put the state of ``frame`` into a PyVista plotter (A.2.7): trajectories by ``mode``, key-point
    trajectories with their connections at the frame, an optional cube (centre, size) and highlighted
    points. Actors are named, so a second call replaces them. Returns the counts shown."""
    _check_mode(mode)
    pv = _pv()
    shown = {"frame": int(frame), "mode": mode}
    pts = points_at(table, frame)
    for name in ("traj", "points", "crosses", "kp_traj", "kp_points", "kp_links", "cube", "highlight"):
        plotter.remove_actor(name)
    if mode in ("all trajs", "all trajs + actual crosses"):
        lines = trajectory_lines(table)
    elif mode == "trajs with tail":
        lines = tail_lines(table, frame, tail)
    else:
        lines = pv.PolyData()
    shown["segments"] = int(lines.n_cells)
    if lines.n_cells:
        plotter.add_mesh(lines, color="tomato", line_width=1, name="traj")
    if mode in ("actual points", "trajs with tail") and len(pts):
        plotter.add_points(pts, color="black", point_size=3, render_points_as_spheres=False, name="points")
    if mode == "all trajs + actual crosses" and len(pts):
        plotter.add_points(pts, color="gold", point_size=6, name="crosses")
    shown["points"] = len(pts)
    if keypoints is not None and len(keypoints):
        kl = trajectory_lines(keypoints)
        if kl.n_cells:
            plotter.add_mesh(kl, color="royalblue", line_width=3, name="kp_traj")
        kp_now = keypoints[(keypoints["frame"] == frame) & (keypoints["status"] == 0)]
        if len(kp_now):
            plotter.add_points(kp_now[list(T.XYZ)].to_numpy(float), color="blue", point_size=10, name="kp_points")
        links = keypoint_lines(keypoints, frame, connections)
        if len(links):
            plotter.add_mesh(_lines_polydata(links), color="navy", line_width=4, name="kp_links")
        shown["keypoints"] = len(kp_now)
        shown["links"] = len(links)
    if cube is not None:
        c, s = cube
        plotter.add_mesh(
            pv.Cube(center=tuple(c), x_length=s, y_length=s, z_length=s),
            style="wireframe",
            color="green",
            line_width=2,
            name="cube",
        )
    if highlight is not None and len(highlight):
        plotter.add_points(np.asarray(highlight, float).reshape(-1, 3), color="lime", point_size=8, name="highlight")
    return shown


# --- three views (matplotlib) ---------------------------------------------------------------------------


def project_view(xyz: np.ndarray, view: str) -> np.ndarray:
    """(n, 2) coordinates of object points (Z up, the subject facing −Y) in a named view (:data:`VIEWS`)."""
    if view not in VIEWS:
        raise InputError(f"view must be one of {tuple(VIEWS)}, got {view!r}")
    az, el = np.radians(VIEWS[view])
    x, y, z = np.asarray(xyz, float).T
    # rotate about Z by the azimuth (front view looks along +Y), then tilt by the elevation
    xr = np.cos(az) * x + np.sin(az) * y
    yr = -np.sin(az) * x + np.cos(az) * y
    if el >= np.pi / 2 - 1e-9:
        return np.column_stack([xr, yr])
    return np.column_stack([xr, np.cos(el) * z - np.sin(el) * yr])


def plot_keypoint_views(
    keypoints: pd.DataFrame, connections=(), views=("front", "half", "lateral"), frame=None, axes=None, title=""
):
    """Key-point trajectories (and their connections at ``frame``, default the first frame where all are
    tracked) in named views, one axes each (fig. 7.28: front, half, lateral; fig. 7.30: top, front)."""
    import matplotlib.pyplot as plt

    ok = keypoints[keypoints["status"] == 0] if "status" in keypoints.columns else keypoints
    if len(ok) == 0:
        raise InputError("plot_keypoint_views: no tracked key-point")
    if axes is None:
        fig, axes = plt.subplots(1, len(views), figsize=(4 * len(views), 4))
        axes = np.atleast_1d(axes)
    else:
        fig = axes[0].figure
    if frame is None:
        counts = ok.groupby("frame")["keypoint"].nunique()
        frame = int(counts.idxmax())
    names = list(dict.fromkeys(ok["keypoint"]))
    cmap = plt.get_cmap("tab20")
    for ax, view in zip(axes, views):
        for i, name in enumerate(names):
            g = ok[ok["keypoint"] == name].sort_values("frame")
            xy = project_view(g[list(T.XYZ)].to_numpy(float), view)
            ax.plot(xy[:, 0], xy[:, 1], "-", color=cmap(i % 20), lw=1)
        segs = keypoint_lines(keypoints, frame, connections)
        for a, b in segs:
            xy = project_view(np.vstack([a, b]), view)
            ax.plot(xy[:, 0], xy[:, 1], "-", color="k", lw=2)
        now = ok[ok["frame"] == frame]
        xy = project_view(now[list(T.XYZ)].to_numpy(float), view)
        ax.plot(xy[:, 0], xy[:, 1], "o", color="k", ms=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{view} view" + (f" · {title}" if title else ""))
    return fig


def plot_before_after(before: pd.DataFrame, after: pd.DataFrame, view: str = "front", axes=None, region=None):
    """Trajectories before and after filtering side by side (fig. 7.9), in a named view.

    region: (centre (3,), edge) — only trajectories that enter this cube (as the thesis shows a part of the
    arm); default: a cube of a fifth of the scene's extent around the median position. The removed parts are
    drawn red in the left panel.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(10, 5), sharex=True, sharey=True)
    else:
        fig = axes[0].figure
    rb, ra = _rows3d(before), _rows3d(after)
    if region is None:
        lo, hi = rb.xy.min(axis=0), rb.xy.max(axis=0)
        region = (np.median(rb.xy, axis=0), 0.2 * float((hi - lo).max()))
    c, e = np.asarray(region[0], float), float(region[1])
    kept_keys = set(zip(*_keys(after)))

    def pieces(r):
        inside = np.all(np.abs(r.xy - c) <= e / 2, axis=1)
        segs_in = np.unique(r.seg[inside])
        i = np.flatnonzero((r.prev >= 0) & np.isin(r.seg, segs_in))
        return i, np.stack([r.xy[r.prev[i]], r.xy[i]], axis=1) if i.size else np.empty((0, 2, 3))

    ib, sb = pieces(rb)
    keys_b = list(zip(*_keys(before, rb)))
    removed = np.array([keys_b[j] not in kept_keys for j in ib], bool) if ib.size else np.zeros(0, bool)
    _, sa = pieces(ra)
    for ax, segs, colours, name, r in (
        (axes[0], sb, np.where(removed[:, None], [[0.85, 0.1, 0.1, 1.0]], [[0.12, 0.47, 0.71, 0.8]]), "before", rb),
        (axes[1], sa, [[0.12, 0.47, 0.71, 0.8]], "after", ra),
    ):
        xy = project_view(segs.reshape(-1, 3), view).reshape(-1, 2, 2) if len(segs) else np.empty((0, 2, 2))
        ax.add_collection(LineCollection(list(xy), linewidths=0.7, colors=colours))
        ax.autoscale()
        ax.set_aspect("equal")
        n = int(r.seg.max()) + 1 if len(r.seg) else 0
        ax.set_title(f"{name} filtering: {n} trajectories" + (" (removed parts red)" if name == "before" else ""))
    return fig


def _keys(table, rows: _Rows | None = None):
    """(point_id, frame) of the rows of ``_rows3d(table)`` in its order."""
    tr = table[T.STATUS].to_numpy() == 0 if T.STATUS in table.columns else np.ones(len(table), bool)
    xyz = table[list(T.XYZ)].to_numpy(float)
    ok = tr & np.isfinite(xyz).all(axis=1)
    f = table["frame"].to_numpy()[ok]
    pid = table["point_id"].to_numpy()[ok]
    order = np.lexsort((f, pid))
    return pid[order], f[order]
