"""Matching-result viewer (thesis A.2.4): the matched template points coloured by the affine
parameters a1 a2 b1 b2 of one search image, or by any LSM diagnostic (σ0, σx, σy, ZNCC, iterations),
and :class:`MatchViewer`, which picks a point: a click on the template shows where it was matched
in every search image and its LSM values (A.2.4: "the results of the matching process can be
checked point by point").

Thin over :class:`dapuzzo_nb.matching.dense.DenseResult`.
"""

from __future__ import annotations

import numpy as np

from dapuzzo_nb.errors import InputError

_FIELDS = {
    "a1": ("affine", 1),
    "a2": ("affine", 2),
    "b1": ("affine", 4),
    "b2": ("affine", 5),
    "sigma0": ("sigma0", None),
    "sigma_u": ("sigma_xy", 0),
    "sigma_v": ("sigma_xy", 1),
    "zncc": ("zncc", None),
    "iterations": ("iterations", None),
}


def parameter_values(result, search: int | str = 0, name: str = "a1") -> np.ndarray:
    """(m,) values of ``name`` (a1 a2 b1 b2 sigma0 sigma_u sigma_v zncc iterations) for one search image."""
    j = _search_index(result, search)
    if name not in _FIELDS:
        raise InputError(f"match viewer: parameter {name!r}, use one of {', '.join(_FIELDS)}")
    attr, col = _FIELDS[name]
    a = np.asarray(getattr(result.multi.per_image[j], attr), float)
    return a if col is None else a[:, col]


def _search_index(result, search) -> int:
    if isinstance(search, str):
        if search not in result.search_names:
            raise InputError(f"match viewer: no search camera {search!r} ({', '.join(result.search_names)})")
        return result.search_names.index(search)
    j = int(search)
    if not 0 <= j < len(result.search_names):
        raise InputError(f"match viewer: search index {j} out of range 0..{len(result.search_names) - 1}")
    return j


def plot_match_parameters(
    result, search: int | str = 0, names=("a1", "a2", "b1", "b2"), template_image=None, *, robust: bool = True
):
    """Figure with one panel per parameter: template points coloured by its value (2nd-98th percentile
    colour range when ``robust``). Returns the matplotlib Figure."""
    import matplotlib.pyplot as plt

    names = list(names)
    j = _search_index(result, search)
    n = len(names)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.6 * rows), squeeze=False)
    tp = result.template_points
    ok = result.multi.status[j] == 0
    for ax, name in zip(axes.ravel(), names):
        vals = parameter_values(result, j, name)
        if template_image is not None:
            ax.imshow(template_image, cmap="gray", interpolation="nearest")
        v = vals[ok]
        lo, hi = np.percentile(v, [2, 98]) if robust and len(v) else (None, None)
        sc = ax.scatter(tp[ok, 0], tp[ok, 1], c=v, s=2, marker="s", linewidths=0, cmap="coolwarm", vmin=lo, vmax=hi)
        ax.set_title(f"{name} ({result.search_names[j]})")
        if template_image is None:
            ax.invert_yaxis()
        ax.set_aspect("equal")
        fig.colorbar(sc, ax=ax, shrink=0.8)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    return fig


class MatchViewer:
    """Template image with the matched points (coloured by ``colour_by`` of ``search``) beside the search
    images; a click (or :meth:`pick`) on the template selects the nearest matched point and marks its
    match in every search image. ``images``: {camera: image} with the template and the search cameras."""

    def __init__(
        self,
        result,
        images: dict,
        *,
        colour_by: str = "zncc",
        search: int | str = 0,
        max_pick_px: float = 5.0,
        max_panel_px: int = 360,
        dpi: int = 100,
    ):
        import matplotlib.pyplot as plt

        names = [result.template_name, *result.search_names]
        missing = [n for n in names if n not in images]
        if missing:
            raise InputError(f"MatchViewer: no image for cameras {missing}")
        self.result = result
        self.names = names
        self.max_pick_px = float(max_pick_px)
        self.selected: int | None = None
        self.info: dict | None = None
        h, w = np.asarray(images[names[0]]).shape[:2]
        scale = min(1.0, max_panel_px / w)
        with plt.ioff():
            self.fig, axes = plt.subplots(
                1, len(names), figsize=(len(names) * w * scale / dpi, h * scale / dpi + 0.6), dpi=dpi, squeeze=False
            )
        self.axes = dict(zip(names, axes[0]))
        tp = result.template_points
        vals = parameter_values(result, search, colour_by)
        for n, ax in self.axes.items():
            ax.imshow(images[n], cmap="gray", interpolation="nearest")
            ax.set_title(n, fontsize=8)
            ax.set_axis_off()
        ok = np.isfinite(vals)
        self.ax = self.axes[names[0]]
        self.ax.scatter(tp[ok, 0], tp[ok, 1], c=vals[ok], s=1, marker="s", linewidths=0, cmap="viridis")
        self.ax.set_title(
            f"{names[0]}: {len(tp)} points, colour {colour_by} ({result.search_names[_search_index(result, search)]})",
            fontsize=8,
        )
        self._marks = {n: ax.plot([], [], "+", color="red", ms=14, mew=2)[0] for n, ax in self.axes.items()}
        self._text = self.fig.text(0.01, 0.01, "click a matched point in the template", fontsize=7, family="monospace")
        self.fig.canvas.mpl_connect("button_press_event", self._on_click)
        self._label = None

    def pick(self, u: float, v: float) -> dict | None:
        """Select the matched template point nearest to (u, v) [px] (within ``max_pick_px``); returns its
        position in every image and its LSM values per search image, or None."""
        tp = self.result.template_points
        if not len(tp):
            return None
        d = np.hypot(tp[:, 0] - u, tp[:, 1] - v)
        i = int(np.argmin(d))
        if d[i] > self.max_pick_px:
            self._say("no matched point there")
            return None
        self.selected = i
        info = {"index": i, self.names[0]: tuple(map(float, tp[i]))}
        self._marks[self.names[0]].set_data([tp[i, 0]], [tp[i, 1]])
        lines = [f"point {i}: {self.names[0]} ({tp[i, 0]:.2f}, {tp[i, 1]:.2f})"]
        for j, n in enumerate(self.result.search_names):
            r = self.result.multi.per_image[j]
            status = int(self.result.multi.status[j, i])
            p = r.points[i]
            info[n] = {
                "uv": (float(p[0]), float(p[1])),
                "status": status,
                **{k: float(parameter_values(self.result, j, k)[i]) for k in _FIELDS},
            }
            if np.isfinite(p).all() and status == 0:
                self._marks[n].set_data([p[0]], [p[1]])
            else:
                self._marks[n].set_data([], [])
            lines.append(
                f"{n}: ({p[0]:.2f}, {p[1]:.2f}) status {status} zncc {info[n]['zncc']:.3f} σ0 {info[n]['sigma0']:.2f} "
                f"a1 {info[n]['a1']:.3f} a2 {info[n]['a2']:.3f} b1 {info[n]['b1']:.3f} b2 {info[n]['b2']:.3f}"
            )
        self.info = info
        self._say("\n".join(lines))
        return info

    def _say(self, text: str) -> None:
        self._text.set_text(text)
        if self._label is not None:
            self._label.value = text.replace("\n", " | ")
        self.fig.canvas.draw_idle()

    def _on_click(self, ev) -> None:
        if ev.inaxes is self.ax and ev.xdata is not None and ev.button == 1:
            self.pick(ev.xdata, ev.ydata)

    def widget(self):
        import ipywidgets as W

        self._label = W.Label(value=self._text.get_text())
        canvas = self.fig.canvas
        if not isinstance(canvas, W.DOMWidget):
            canvas = W.Output()
            with canvas:
                from IPython.display import display

                display(self.fig)
        return W.VBox([canvas, self._label])


__all__ = ["MatchViewer", "plot_match_parameters", "parameter_values"]
