"""Real-time view of the region growing (thesis A.2.4: "the automatic matching process can be
visualized in real-time"): the grower reports partial results in chunks through a callback; each
chunk's new points are drawn on the template image, with a progress bar.

    view = GrowingView(template_image)
    result = match_dense(..., callback=view.callback)

Thin over :func:`dapuzzo_nb.matching.dense.match_dense`; works headless (the figure is updated,
``view.history`` keeps (matched points, fraction) per chunk).
"""

from __future__ import annotations

import numpy as np


class GrowingView:
    """Template image with the matched grid nodes drawn chunk by chunk (colour = chunk) and a progress bar."""

    def __init__(self, template_image, *, ax=None, cmap: str = "viridis", show_bar: bool = True):
        import matplotlib.pyplot as plt

        img = np.asarray(template_image)
        if ax is None:
            with plt.ioff():  # shown by widget() / the notebook, not twice by pyplot
                self.fig, self.ax = plt.subplots(figsize=(6, 4.5))
        else:
            self.fig, self.ax = ax.figure, ax
        self.ax.imshow(img, cmap="gray", interpolation="nearest")
        self.ax.set_title("matching: 0 points")
        self.cmap = cmap
        self._drawn = None
        self.history: list[tuple[int, float]] = []
        self.bar = None
        if show_bar:
            try:
                import ipywidgets as W

                self.bar = W.FloatProgress(value=0.0, min=0.0, max=1.0, description="matching")
            except ImportError:  # pragma: no cover
                self.bar = None

    def callback(self, fraction: float, grid) -> None:
        """To pass as ``callback`` of ``match_dense``: draws the nodes matched since the last call."""
        m = grid.matched
        if self._drawn is None:
            self._drawn = np.zeros_like(m)
        new = m & ~self._drawn
        if new.any():
            vv, uu = np.nonzero(new)
            c = np.full(len(vv), float(len(self.history)))
            self.ax.scatter(
                grid.grid_u[uu],
                grid.grid_v[vv],
                s=1.0,
                c=c,
                cmap=self.cmap,
                vmin=0,
                vmax=max(8, len(self.history) + 1),
                marker="s",
                linewidths=0,
            )
        self._drawn = m.copy()
        self.history.append((int(m.sum()), float(fraction)))
        self.ax.set_title(f"matching: {int(m.sum())} points ({100 * fraction:.0f} %)")
        if self.bar is not None:
            self.bar.value = float(fraction)
        self.fig.canvas.draw_idle()

    def widget(self):
        """ipywidgets VBox of the progress bar and the (ipympl) canvas."""
        import ipywidgets as W

        items = [self.bar] if self.bar is not None else []
        canvas = self.fig.canvas
        if isinstance(canvas, W.DOMWidget):
            items.append(canvas)
        return W.VBox(items)


__all__ = ["GrowingView"]
