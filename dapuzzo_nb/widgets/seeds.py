"""Seed and ROI picking on the template image, with per-image seeds for the manual mode (thesis 8.1.2,
A.2.4 GUI; ipympl with ``%matplotlib widget``).

The template is the first panel; the other images (``others``), if given, sit beside it. In the
template a left click adds a seed (it becomes the *active* seed), a left click within
``pick_radius_px`` of a seed removes it, a right click near a seed makes it active; a left click in
another image puts the active seed there (the manual mode: "measured in every image by the user").
In ROI mode a matplotlib ``PolygonSelector`` draws the polygon in the template. Seeds are numbered
in every panel.

:meth:`SeedPicker.save` writes ``seeds.json`` (mode "manual" when every seed is given in every image,
"semi-automatic" otherwise: the missing positions are found by matching) and ``roi.json``
(docs/formats.md); :meth:`SeedPicker.load` reads them back. Thin over
:mod:`dapuzzo_nb.acquisition.session`; every action is a method, so it runs headless too.

The panels fill the figure exactly (axes off, image extents as limits, a title strip of
``TITLE_PX`` on top): figure pixel (x, y) from the top-left corner of panel k maps to the image pixel
u = x / scale − 0.5, v = (y − TITLE_PX) / scale − 0.5, which :meth:`SeedPicker.panel_box` states
for scripted clicks (the browser test).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dapuzzo_nb.acquisition.session import load_roi, load_seeds, save_roi, save_seeds
from dapuzzo_nb.errors import InputError

TITLE_PX = 24


class SeedPicker:
    """Click seeds and draw an ROI on ``image`` (h, w) of camera ``template`` (pixels: u right, v down).

    others: {camera: image} for per-image (manual) seeds; pick_radius_px: removal / selection radius;
    max_panel_px: the width of a panel on screen (the images are scaled to it, never enlarged);
    ax: draw the template into an existing axes instead (no other panels then)."""

    def __init__(
        self,
        image,
        template: str,
        *,
        others: dict | None = None,
        pick_radius_px: float = 5.0,
        max_panel_px: int = 480,
        dpi: int = 100,
        ax=None,
    ):
        import matplotlib.pyplot as plt
        from matplotlib.widgets import PolygonSelector

        img = np.asarray(image)
        if img.ndim not in (2, 3):
            raise InputError(f"SeedPicker: expected an image (h, w) or (h, w, 3), got shape {img.shape}")
        others = dict(others or {})
        if template in others:
            raise InputError(f"SeedPicker: the template {template!r} is also among the other images")
        for name, o in others.items():
            if np.asarray(o).ndim not in (2, 3):
                raise InputError(f"SeedPicker: image of {name!r} has shape {np.asarray(o).shape}")
        if ax is not None and others:
            raise InputError("SeedPicker: other images need the picker's own figure (ax=None)")
        self.image = img
        self.template = str(template)
        self.others = {k: np.asarray(v) for k, v in others.items()}
        self.pick_radius_px = float(pick_radius_px)
        self.seeds: list[tuple[float, float]] = []
        self.other_points: dict[str, list] = {k: [] for k in self.others}  # per seed: (u, v) or None
        self.active: int | None = None
        self.polygon: np.ndarray | None = None
        self.mode = "seeds"
        h, w = img.shape[:2]
        self.scale = min(1.0, float(max_panel_px) / w)
        names = [self.template, *self.others]
        self.panels = names
        if ax is None:
            n = len(names)
            pw, ph = w * self.scale, h * self.scale
            with plt.ioff():
                self.fig = plt.figure(figsize=(n * pw / dpi, (ph + TITLE_PX) / dpi), dpi=dpi)
            self.axes = {}
            for k, name in enumerate(names):
                a = self.fig.add_axes((k / n, 0.0, 1.0 / n, ph / (ph + TITLE_PX)))
                a.set_axis_off()
                self.axes[name] = a
            self.ax = self.axes[self.template]
        else:
            self.fig, self.ax = ax.figure, ax
            self.axes = {self.template: ax}
        for name, a in self.axes.items():
            im = self.image if name == self.template else self.others[name]
            a.imshow(im, cmap="gray", interpolation="nearest", aspect="auto")
            ih, iw = im.shape[:2]
            a.set_xlim(-0.5, iw - 0.5)
            a.set_ylim(ih - 0.5, -0.5)
            if name != self.template:
                a.set_title(name, fontsize=9)
        self._dots = {name: a.plot([], [], "r+", ms=10, mew=2)[0] for name, a in self.axes.items()}
        self._active_mark = {
            name: a.plot([], [], "o", mfc="none", mec="cyan", ms=12)[0] for name, a in self.axes.items()
        }
        self._labels: list = []
        (self._roi_line,) = self.ax.plot([], [], "y-", lw=1.5)
        self._selector = PolygonSelector(self.ax, self._on_polygon, useblit=False)
        self._selector.set_active(False)
        self._cid = self.fig.canvas.mpl_connect("button_press_event", self._on_click)
        self._status = None
        self._title()

    # --- geometry of the panels (for scripted clicks) ---------------------------------------------
    def panel_box(self, camera: str | None = None) -> dict:
        """Where panel ``camera`` (default the template) lies in the figure, in figure pixels from the
        top-left corner: {"x0", "y0", "width", "height", "scale", "figure_px": (w, h)}."""
        name = camera or self.template
        a = self.axes[name]
        fw, fh = self.fig.get_size_inches() * self.fig.dpi
        x0, y0, x1, y1 = a.get_position().extents
        return {
            "x0": x0 * fw,
            "y0": (1 - y1) * fh,
            "width": (x1 - x0) * fw,
            "height": (y1 - y0) * fh,
            "scale": self.scale,
            "figure_px": (float(fw), float(fh)),
        }

    # --- actions -----------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        """ "seeds" (clicks add/remove seeds) or "roi" (the polygon selector draws the ROI)."""
        if mode not in ("seeds", "roi"):
            raise InputError(f"SeedPicker.set_mode: {mode!r}, use 'seeds' or 'roi'")
        self.mode = mode
        self._selector.set_active(mode == "roi")
        self._title()
        if self._status is not None:
            self._status.value = self.summary()

    def _nearest(self, u: float, v: float) -> int | None:
        if not self.seeds:
            return None
        s = np.asarray(self.seeds)
        d = np.hypot(s[:, 0] - u, s[:, 1] - v)
        i = int(np.argmin(d))
        return i if d[i] <= self.pick_radius_px else None

    def toggle_seed(self, u: float, v: float) -> None:
        """Remove the seed within the pick radius of (u, v) [px], else add one there (it becomes active)."""
        h, w = self.image.shape[:2]
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            return
        i = self._nearest(u, v)
        if i is not None:
            del self.seeds[i]
            for pts in self.other_points.values():
                del pts[i]
            self.active = None if not self.seeds else min(i, len(self.seeds) - 1)
        else:
            self.seeds.append((float(u), float(v)))
            for pts in self.other_points.values():
                pts.append(None)
            self.active = len(self.seeds) - 1
        self._redraw()

    def set_active(self, index: int) -> None:
        if not 0 <= int(index) < len(self.seeds):
            raise InputError(f"SeedPicker: no seed {index} (there are {len(self.seeds)})")
        self.active = int(index)
        self._redraw()

    def place(self, camera: str, u: float, v: float, index: int | None = None) -> None:
        """Put seed ``index`` (default the active one) at (u, v) [px] in the other image ``camera``."""
        if camera not in self.other_points:
            raise InputError(f"SeedPicker: {camera!r} is not one of the other images ({', '.join(self.others)})")
        i = self.active if index is None else int(index)
        if i is None or not 0 <= i < len(self.seeds):
            raise InputError("SeedPicker: click a seed in the template first")
        h, w = self.others[camera].shape[:2]
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            return
        self.other_points[camera][i] = (float(u), float(v))
        self._redraw()

    def set_polygon(self, vertices) -> None:
        p = np.asarray(vertices, float).reshape(-1, 2)
        if len(p) < 3:
            raise InputError("SeedPicker: the ROI needs at least 3 vertices")
        self.polygon = p
        self._redraw()

    @property
    def complete(self) -> bool:
        """Every seed given in every image (manual mode)."""
        return bool(self.seeds) and all(p is not None for pts in self.other_points.values() for p in pts)

    def points_by_camera(self) -> dict:
        """{camera: (n, 2) [px]}, NaN rows where a seed is not given in that image."""
        out = {self.template: self.seed_array}
        for cam, pts in self.other_points.items():
            out[cam] = np.array([p if p is not None else (np.nan, np.nan) for p in pts], float).reshape(-1, 2)
        return out

    def save(self, folder, *, seeds_name: str = "seeds.json", roi_name: str = "roi.json") -> list[Path]:
        """Write seeds.json ("manual" when complete, else "semi-automatic") and roi.json (if drawn) into ``folder``."""
        folder = Path(folder)
        written = []
        if self.seeds:
            pts = self.points_by_camera()
            given = {k: v for k, v in pts.items() if k == self.template or np.isfinite(v).any()}
            mode = "manual" if self.others and self.complete else "semi-automatic"
            written.append(save_seeds(folder / seeds_name, self.template, given, mode=mode))
        if self.polygon is not None:
            written.append(save_roi(folder / roi_name, self.template, self.polygon))
        return written

    def load(self, folder, *, seeds_name: str = "seeds.json", roi_name: str = "roi.json") -> None:
        folder = Path(folder)
        if seeds_name and (folder / seeds_name).exists():
            s = load_seeds(folder / seeds_name)
            if s.template != self.template:
                raise InputError(f"{folder / seeds_name}: template {s.template!r}, picker is for {self.template!r}")
            self.seeds = [tuple(map(float, p)) for p in s.points[s.template]]
            for cam in self.other_points:
                arr = s.points.get(cam)
                self.other_points[cam] = [
                    None if arr is None or not np.isfinite(arr[i]).all() else (float(arr[i, 0]), float(arr[i, 1]))
                    for i in range(len(self.seeds))
                ]
            self.active = len(self.seeds) - 1 if self.seeds else None
        if roi_name and (folder / roi_name).exists():
            r = load_roi(folder / roi_name)
            if r.camera != self.template:
                raise InputError(f"{folder / roi_name}: camera {r.camera!r}, picker is for {self.template!r}")
            self.polygon = np.asarray(r.polygon, float)
        self._redraw()

    def load_files(self, seeds_json=None, roi_json=None) -> None:
        """Show a given seeds.json and / or roi.json in the picker (either may be None)."""
        for path, kind in ((seeds_json, "seeds"), (roi_json, "roi")):
            if path:
                p = Path(path)
                if not p.is_file():
                    raise InputError(f"{kind} file not found: {p}")
                self.load(p.parent, **{f"{kind}_name": p.name, f"{'roi' if kind == 'seeds' else 'seeds'}_name": ""})

    def choices(self, folder) -> dict:
        """The picker's seeds and ROI for the matching: written to ``folder`` (seeds.json / roi.json) when
        there are any, else "auto". Returns {"seeds": path or "auto", "roi": path or "auto", "mode",
        "n_seeds"} — what a notebook passes to ``measure_session`` whether or not anybody clicked."""
        folder = Path(folder)
        files = {p.name: p for p in self.save(folder)}
        seeds = files.get("seeds.json", "auto")
        mode = load_seeds(seeds).mode if seeds != "auto" else "automatic"
        return {"seeds": seeds, "roi": files.get("roi.json", "auto"), "mode": mode, "n_seeds": len(self.seeds)}

    @property
    def seed_array(self) -> np.ndarray:
        """(n, 2) seeds in the template [px]."""
        return np.asarray(self.seeds, float).reshape(-1, 2)

    # --- events --------------------------------------------------------------------------------
    def _on_click(self, event) -> None:
        if self.mode != "seeds" or event.xdata is None:
            return
        if event.inaxes is self.ax:
            if event.button == 1:
                self.toggle_seed(event.xdata, event.ydata)
            elif event.button == 3:
                i = self._nearest(event.xdata, event.ydata)
                if i is not None:
                    self.set_active(i)
            return
        for cam, a in self.axes.items():
            if a is event.inaxes and cam != self.template and event.button == 1 and self.active is not None:
                self.place(cam, event.xdata, event.ydata)

    def _on_polygon(self, verts) -> None:
        if len(verts) >= 3:
            self.set_polygon(verts)

    def _title(self) -> None:
        if self.mode == "roi":
            t = "draw the ROI polygon (click the vertices, close it on the first)"
        else:
            t = "click = add/remove seed"
            if self.others:
                t += "; then click it in the other images (right click: choose a seed)"
        self.ax.set_title(f"{self.template}: {t}", fontsize=8, loc="left")

    def _redraw(self) -> None:
        for t in self._labels:
            t.remove()
        self._labels = []
        pts = self.points_by_camera()
        for cam, a in self.axes.items():
            arr = pts[cam]
            self._dots[cam].set_data(arr[:, 0], arr[:, 1])
            for i, (u, v) in enumerate(arr):
                if np.isfinite(u):
                    self._labels.append(a.text(u + 4, v - 4, str(i), color="yellow", fontsize=8))
            if self.active is not None and self.active < len(arr) and np.isfinite(arr[self.active]).all():
                self._active_mark[cam].set_data([arr[self.active, 0]], [arr[self.active, 1]])
            else:
                self._active_mark[cam].set_data([], [])
        if self.polygon is not None:
            p = np.vstack([self.polygon, self.polygon[:1]])
            self._roi_line.set_data(p[:, 0], p[:, 1])
        if self._status is not None:
            self._status.value = self.summary()
        self.fig.canvas.draw_idle()

    def summary(self) -> str:
        n = len(self.seeds)
        given = ", ".join(f"{c} {sum(p is not None for p in pts)}/{n}" for c, pts in self.other_points.items())
        roi = f"ROI {len(self.polygon)} vertices" if self.polygon is not None else "no ROI"
        return f"{self.mode} mode: {n} seeds" + (f" (given in {given})" if given else "") + f"; {roi}"

    # --- ipywidgets UI ---------------------------------------------------------------------------
    def widget(self, save_folder=None):
        """Mode buttons, the (ipympl) canvas, a status line and a save button (into ``save_folder``)."""
        import ipywidgets as W

        mode = W.ToggleButtons(options=["seeds", "roi"], value=self.mode, description="click")
        mode.observe(lambda ch: self.set_mode(ch["new"]), names="value")
        self._status = W.Label(value=self.summary())
        items = [mode]
        canvas = self.fig.canvas
        if isinstance(canvas, W.DOMWidget):
            items.append(canvas)
        else:
            out = W.Output()
            with out:
                from IPython.display import display

                display(self.fig)
            items.append(out)
        items.append(self._status)
        if save_folder is not None:
            btn = W.Button(description="save seeds.json / roi.json")

            def _save(_):
                files = self.save(save_folder)
                self._status.value = self.summary() + "; saved " + ", ".join(p.name for p in files)

            btn.on_click(_save)
            items.append(btn)
        return W.VBox(items)


__all__ = ["TITLE_PX", "SeedPicker"]
