"""Seed and ROI picking on the template image (thesis A.2.4 GUI; ipympl with ``%matplotlib widget``).

A left click adds a seed, a click within ``pick_radius_px`` of a seed removes it (seed mode); in ROI
mode a matplotlib ``PolygonSelector`` draws the polygon. :meth:`SeedPicker.save` writes ``seeds.json``
/ ``roi.json`` (docs/formats.md), :meth:`SeedPicker.load` reads them back. Thin over
:mod:`dapuzzo_nb.acquisition.session`; every action is a method, so it runs headless too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dapuzzo_nb.acquisition.session import load_roi, load_seeds, save_roi, save_seeds
from dapuzzo_nb.errors import InputError


class SeedPicker:
    """Click seeds and draw an ROI on ``image`` (h, w) of camera ``template`` (pixels: u right, v down)."""

    def __init__(self, image, template: str, *, pick_radius_px: float = 5.0, ax=None):
        import matplotlib.pyplot as plt
        from matplotlib.widgets import PolygonSelector

        img = np.asarray(image)
        if img.ndim not in (2, 3):
            raise InputError(f"SeedPicker: expected an image (h, w) or (h, w, 3), got shape {img.shape}")
        self.image = img
        self.template = str(template)
        self.pick_radius_px = float(pick_radius_px)
        self.seeds: list[tuple[float, float]] = []
        self.polygon: np.ndarray | None = None
        self.mode = "seeds"
        if ax is None:
            self.fig, self.ax = plt.subplots(figsize=(6, 4.5))
        else:
            self.fig, self.ax = ax.figure, ax
        self.ax.imshow(img, cmap="gray", interpolation="nearest")
        self.ax.set_title(f"{self.template}: click = add/remove seed")
        (self._dots,) = self.ax.plot([], [], "r+", ms=10, mew=2)
        (self._roi_line,) = self.ax.plot([], [], "y-", lw=1.5)
        self._selector = PolygonSelector(self.ax, self._on_polygon, useblit=False)
        self._selector.set_active(False)
        self._cid = self.fig.canvas.mpl_connect("button_press_event", self._on_click)

    # --- actions -----------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        """ "seeds" (clicks add/remove seeds) or "roi" (the polygon selector draws the ROI)."""
        if mode not in ("seeds", "roi"):
            raise InputError(f"SeedPicker.set_mode: {mode!r}, use 'seeds' or 'roi'")
        self.mode = mode
        self._selector.set_active(mode == "roi")
        self.ax.set_title(
            f"{self.template}: " + ("draw the ROI polygon" if mode == "roi" else "click = add/remove seed")
        )

    def toggle_seed(self, u: float, v: float) -> None:
        """Remove the seed within the pick radius of (u, v) [px], else add one there."""
        h, w = self.image.shape[:2]
        if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
            return
        if self.seeds:
            s = np.asarray(self.seeds)
            d = np.hypot(s[:, 0] - u, s[:, 1] - v)
            i = int(np.argmin(d))
            if d[i] <= self.pick_radius_px:
                del self.seeds[i]
                self._redraw()
                return
        self.seeds.append((float(u), float(v)))
        self._redraw()

    def set_polygon(self, vertices) -> None:
        p = np.asarray(vertices, float).reshape(-1, 2)
        if len(p) < 3:
            raise InputError("SeedPicker: the ROI needs at least 3 vertices")
        self.polygon = p
        self._redraw()

    def save(self, folder, *, seeds_name: str = "seeds.json", roi_name: str = "roi.json") -> list[Path]:
        """Write seeds.json (semi-automatic: template only) and roi.json (if drawn) into ``folder``."""
        folder = Path(folder)
        written = []
        if self.seeds:
            written.append(
                save_seeds(
                    folder / seeds_name, self.template, {self.template: np.asarray(self.seeds)}, mode="semi-automatic"
                )
            )
        if self.polygon is not None:
            written.append(save_roi(folder / roi_name, self.template, self.polygon))
        return written

    def load(self, folder, *, seeds_name: str = "seeds.json", roi_name: str = "roi.json") -> None:
        folder = Path(folder)
        if (folder / seeds_name).exists():
            s = load_seeds(folder / seeds_name)
            if s.template != self.template:
                raise InputError(f"{folder / seeds_name}: template {s.template!r}, picker is for {self.template!r}")
            self.seeds = [tuple(map(float, p)) for p in s.points[s.template]]
        if (folder / roi_name).exists():
            r = load_roi(folder / roi_name)
            if r.camera != self.template:
                raise InputError(f"{folder / roi_name}: camera {r.camera!r}, picker is for {self.template!r}")
            self.polygon = np.asarray(r.polygon, float)
        self._redraw()

    @property
    def seed_array(self) -> np.ndarray:
        """(n, 2) seeds [px]."""
        return np.asarray(self.seeds, float).reshape(-1, 2)

    # --- events --------------------------------------------------------------------------------
    def _on_click(self, event) -> None:
        if self.mode != "seeds" or event.inaxes is not self.ax or event.button != 1 or event.xdata is None:
            return
        self.toggle_seed(event.xdata, event.ydata)

    def _on_polygon(self, verts) -> None:
        if len(verts) >= 3:
            self.set_polygon(verts)

    def _redraw(self) -> None:
        s = self.seed_array
        self._dots.set_data(s[:, 0], s[:, 1])
        if self.polygon is not None:
            p = np.vstack([self.polygon, self.polygon[:1]])
            self._roi_line.set_data(p[:, 0], p[:, 1])
        self.fig.canvas.draw_idle()


__all__ = ["SeedPicker"]
