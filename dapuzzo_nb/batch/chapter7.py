"""Thesis chapter 7 tables for a measured and tracked sequence (section 7.7: the walking and baseball sequences).

:func:`table_7_1` (image format, images, frames, pixel shift, matched points), :func:`table_7_2` (the Helmert
precision of the first frame, eq. 6.1, with the columns that ignore points above a limit) and, with the
trajectory filters' :func:`~dapuzzo_nb.tracking.filters.table_7_3`, table 7.3 — each with the column names of
``dapuzzo_nb/data/thesis/table_7.*.csv``, so :func:`beside_thesis` puts the thesis's rows above ours. What the
thesis could not measure on its sequences (7.6) comes from the synthetic truth: :func:`body_tracking_table`
(the 3-D error of the tracked body points and the share of the visible body surface tracked per frame).
Notebook 08 calls these; nothing here opens a session folder except through the synthetic truth readers.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dapuzzo_nb import thesis_tables
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import PointCloud
from dapuzzo_nb.surface.stats import precision_row
from dapuzzo_nb.tracking import table as T

#: table 7.2's limit: points with σ above it are ignored in the *_lt columns (the thesis's value, baseball 7.7.3)
THESIS_SIGMA_LIMIT_MM = 4.0


def table_7_1(name: str, image_size, n_images: int, n_frames: int, pixel_shift: int, matched_points) -> pd.DataFrame:
    """One row of table 7.1: image format [px], number of images (cameras), processed frames, pixel shift and
    the average number of matched points per frame (``matched_points``: one count or the counts per frame)."""
    counts = np.atleast_1d(np.asarray(matched_points, dtype=float))
    if counts.size == 0 or not np.isfinite(counts).all():
        raise InputError("table_7_1: matched_points must hold at least one finite count")
    w, h = (int(v) for v in image_size)
    return pd.DataFrame(
        [
            {
                "sequence": name,
                "width_px": w,
                "height_px": h,
                "images": int(n_images),
                "frames": int(n_frames),
                "pixel_shift_px": int(pixel_shift),
                "matched_points": int(round(float(counts.mean()))),
            }
        ]
    )


def table_7_2(name: str, cloud, limit_mm: float = THESIS_SIGMA_LIMIT_MM) -> pd.DataFrame:
    """One row of table 7.2: points, mean / std / max of the Helmert σ [mm] of the first frame's cloud (a
    :class:`PointCloud` or its σ), the same over the points with σ ≤ ``limit_mm``, and how many were ignored.
    The limit is a documented parameter: the thesis's 4 mm for a full body at about 3 m."""
    sigma = cloud.sigma if isinstance(cloud, PointCloud) else cloud
    if sigma is None:
        raise InputError("table_7_2: the cloud carries no σ")
    pts, mean, sd, mx, mean_l, sd_l, max_l, ignored = precision_row(sigma, float(limit_mm))
    lim = f"{float(limit_mm):.1f}"
    return pd.DataFrame(
        [
            {
                "sequence": name,
                "points": pts,
                "sigma_mean_mm": mean,
                "sigma_std_mm": sd,
                "sigma_max_mm": mx,
                f"sigma_mean_lt{lim}_mm": mean_l,
                f"sigma_std_lt{lim}_mm": sd_l,
                f"sigma_max_lt{lim}_mm": max_l,
                "ignored_points": ignored,
            }
        ]
    )


def beside_thesis(table_name: str, ours: pd.DataFrame) -> pd.DataFrame:
    """The thesis's rows of table ``table_name`` ("7.1", "7.2", "7.3") above ours, on the thesis's columns."""
    thesis = thesis_tables.load(table_name)
    cols = [c for c in thesis.columns if c in ours.columns]
    missing = [c for c in thesis.columns if c not in ours.columns]
    if missing:
        raise InputError(f"beside_thesis: our table {table_name} lacks the columns {missing}")
    return pd.concat([thesis[cols].assign(source="thesis"), ours[cols].assign(source="ours")], ignore_index=True)


def body_tracking_table(errors: pd.DataFrame, table: pd.DataFrame, body_pixels, pixel_shift: int) -> pd.DataFrame:
    """Per frame, what section 7.6 could not measure: tracked body points, their median and 95th-percentile 3-D
    error against the truth [mm], and the share of the visible body surface that is tracked — tracked body
    points × pixel shift² over the template camera's body pixels (``body_pixels``: frame → count).

    ``errors``: :func:`~dapuzzo_nb.synth.tracking_truth.body_tracking_errors` of ``table``."""
    if not {"on_body", "judged", "error_mm", "frame"} <= set(errors.columns):
        raise InputError("body_tracking_table: errors must come from body_tracking_errors")
    body = errors[errors["on_body"]]
    judged = body[body["judged"]]
    rows = []
    frames = sorted(T.tracked_rows(table)["frame"].unique())
    for f in frames:
        e = judged.loc[judged["frame"] == f, "error_mm"]
        n_body = int((body["frame"] == f).sum())
        px = float(body_pixels.get(int(f), np.nan))
        rows.append(
            {
                "frame": int(f),
                "body_points": n_body,
                "median_error_mm": float(e.median()) if len(e) else np.nan,
                "p95_error_mm": float(e.quantile(0.95)) if len(e) else np.nan,
                "body_tracked_share": min(1.0, n_body * pixel_shift**2 / px) if px > 0 else np.nan,
            }
        )
    return pd.DataFrame(rows).set_index("frame")


__all__ = ["THESIS_SIGMA_LIMIT_MM", "beside_thesis", "body_tracking_table", "table_7_1", "table_7_2"]
