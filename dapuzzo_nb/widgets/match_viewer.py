"""Matching-result viewer (thesis A.2.4): the matched template points coloured by the affine
parameters a1 a2 b1 b2 of one search image, or by any LSM diagnostic (σ0, σx, σy, ZNCC, iterations).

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


__all__ = ["plot_match_parameters", "parameter_values"]
