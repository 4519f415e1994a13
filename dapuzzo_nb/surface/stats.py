"""Theoretical-precision statistics of point clouds as in thesis table 6.1 (section 6.2, eq. 6.1).

For each cloud: number of points, mean / standard deviation / maximum of the Helmert point error σ
[mm], the same over the points with σ ≤ ``blunder_mm`` (1.5 mm in table 6.1, 4.0 mm in table 7.2),
and the number of blunders σ > ``blunder_mm``. Standard deviations are sample values (ddof = 1, 0 for a single
point), as
``dapuzzo_nb.compare.stats``.
Where a cloud has no blunders the thesis prints "-"; here the numbers are given (equal to the
all-points ones) and the blunder count is 0.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dapuzzo_nb.errors import InputError

from .cloud import PointCloud

if TYPE_CHECKING:  # imported where a table is made (the measuring path never needs pandas)
    import pandas as pd

__all__ = ["precision_table", "precision_row", "precision_columns", "precision_rows", "precision_text", "shift_label"]


def shift_label(step: int) -> str:
    """The row label of tables 6.1 / 6.4 ("1 pixel", "2 pixels", …)."""
    return f"{step} pixel" if step == 1 else f"{step} pixels"


def precision_columns(blunder_mm: float = 1.5, columns: str = "thesis") -> list[str]:
    """The column names of table 6.1: ``"thesis"`` (the thesis's headings) or ``"data"`` (those of
    ``data/thesis/table_6.1.csv``)."""
    b = f"{blunder_mm:g}"
    if columns == "thesis":
        return ["points", "σ̄", "std.dev.", "max σ", f"σ̄<{b}", f"std.dev.<{b}", f"max σ<{b}", "- pt"]
    if columns == "data":  # as data/thesis/table_6.1.csv (dapuzzo_nb.thesis_tables)
        return [
            "points",
            "sigma_mean_mm",
            "sigma_std_mm",
            "sigma_max_mm",
            f"sigma_mean_lt{b}_mm",
            f"sigma_std_lt{b}_mm",
            f"sigma_max_lt{b}_mm",
            "blunders",
        ]
    raise InputError(f"precision_table: 'columns' must be 'thesis' or 'data', not {columns!r}")


def precision_row(sigma_mm, blunder_mm: float = 1.5) -> tuple:
    """(points, mean, std, max, mean≤b, std≤b, max≤b, blunders) of Helmert σ values [mm]."""
    s = np.asarray(sigma_mm, dtype=np.float64).reshape(-1)
    if s.size == 0:
        raise InputError("precision_table: a cloud has no points")
    if not np.isfinite(s).all() or (s < 0).any():
        raise InputError("precision_table: σ values must be finite and ≥ 0 (keep only intersected points)")
    good = s[s <= blunder_mm]

    def sd(a):
        return float(a.std(ddof=1)) if a.size > 1 else 0.0

    nan = float("nan")  # every point a blunder: the "below the threshold" columns stay empty (thesis: "-")
    return (
        int(s.size),
        float(s.mean()),
        sd(s),
        float(s.max()),
        float(good.mean()) if good.size else nan,
        sd(good) if good.size else nan,
        float(good.max()) if good.size else nan,
        int(s.size - good.size),
    )


def precision_table(
    clouds_by_label: dict, blunder_mm: float = 1.5, *, columns: str = "thesis", decimals: int | None = None
) -> pd.DataFrame:
    """Table 6.1 for clouds by label (e.g. {"1 pixel": cloud, "2 pixels": sigma_array}), one row each.

    Values are :class:`PointCloud` (its ``sigma``) or arrays of σ [mm]. ``columns="thesis"`` gives the
    thesis headings (points, σ̄, std.dev., max σ, σ̄<1.5, std.dev.<1.5, max σ<1.5, - pt);
    ``"data"`` the names of ``data/thesis/table_6.1.csv``. ``decimals`` rounds the σ columns.
    """
    names = precision_columns(blunder_mm, columns)
    rows = precision_rows(clouds_by_label, blunder_mm)
    import pandas as pd

    df = pd.DataFrame(list(rows.values()), columns=names, index=pd.Index(list(rows), name="surface"))
    if decimals is not None:
        sig = [n for n in names if n not in (names[0], names[-1])]
        df[sig] = df[sig].round(decimals)
    return df


def precision_rows(clouds_by_label: dict, blunder_mm: float = 1.5) -> dict[str, tuple]:
    """{label: :func:`precision_row`} for clouds by label (:class:`PointCloud` or arrays of σ [mm]), checked: the
    rows of :func:`precision_table` and :func:`precision_text`."""
    if not clouds_by_label:
        raise InputError("precision_table: no clouds given")
    if not blunder_mm > 0:
        raise InputError("precision_table: 'blunder_mm' must be > 0")
    rows = {}
    for label, c in clouds_by_label.items():
        if isinstance(c, PointCloud):
            if c.sigma is None:
                raise InputError(f"precision_table: cloud {label!r} carries no σ")
            c = c.sigma
        try:
            rows[str(label)] = precision_row(c, blunder_mm)
        except InputError as e:
            raise InputError(f"{e} (cloud {label!r})") from None
    return rows


def precision_text(rows_by_label: dict, blunder_mm: float = 1.5) -> str:
    """Table 6.1 rows (:func:`precision_rows`) as plain text, the thesis's headings, "-" where a value is empty:
    what ``dapuzzo measure`` prints, without pandas (the measuring process never imports it)."""
    names = precision_columns(blunder_mm, "thesis")
    lines = [["surface", *names]]
    for label, row in rows_by_label.items():
        lines.append([label, *("-" if v != v else f"{v:.6g}" if isinstance(v, float) else str(v) for v in row)])
    widths = [max(len(r[i]) for r in lines) for i in range(len(names) + 1)]
    return "\n".join(
        "  ".join(x.ljust(w) if i == 0 else x.rjust(w) for i, (x, w) in enumerate(zip(r, widths))) for r in lines
    )
