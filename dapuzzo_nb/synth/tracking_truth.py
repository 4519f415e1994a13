"""Ground truth of tracked dummy-head sequences: the error of every tracked point-frame.

A trajectory starts on the material point its template-camera pixel sees at its first frame (``truth/<camera>/
material_<frame>.npy``: the rest-head point); its true position at a later frame is where that material point is
then (:func:`dapuzzo_nb.synth.head_motion.material_positions`). The error of a tracked row is its distance to that
position — what the thesis could not measure (section 7.6).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.tracking import table as T

from .head import DummyHead
from .head_motion import material_positions


def _bilinear(img, u, v):
    h, w = img.shape[:2]
    j0 = np.clip(np.floor(u).astype(int), 0, w - 2)
    i0 = np.clip(np.floor(v).astype(int), 0, h - 2)
    fx = (u - j0)[:, None]
    fy = (v - i0)[:, None]
    a = img[i0, j0] * (1 - fx) + img[i0, j0 + 1] * fx
    b = img[i0 + 1, j0] * (1 - fx) + img[i0 + 1, j0 + 1] * fx
    return a * (1 - fy) + b * fy


def start_materials(table: pd.DataFrame, session_dir, template: str) -> pd.Series:
    """The material point (rest-head, mm) of every trajectory: at its first tracked row, the template pixel's
    material point (bilinear between pixel centres; NaN off the head). Index: point_id; values (3,) arrays."""
    tab = T.tracked_rows(table)
    first = tab.sort_values(["point_id", "frame"]).groupby("point_id", sort=False).head(1)
    uc, vc = T.uv_columns(template)
    if uc not in first:
        raise InputError(f"trajectory table: no {uc}, {vc} columns for the template camera {template!r}")
    out = np.full((len(first), 3), np.nan)
    for f, rows in first.groupby("frame"):
        p = Path(session_dir) / "truth" / template / f"material_{int(f):06d}.npy"
        if not p.is_file():
            raise InputError(f"{p}: no material truth for frame {f} (not a synthetic session?)")
        mat = np.load(p).astype(np.float64)
        sel = first.index.get_indexer(rows.index)
        out[sel] = _bilinear(mat, rows[uc].to_numpy(), rows[vc].to_numpy())
    return pd.Series(list(out), index=first["point_id"].to_numpy())


def tracking_errors(table: pd.DataFrame, session_dir, template: str) -> pd.DataFrame:
    """Every tracked row with its true position and error: columns point_id, frame, X, Y, Z, X_true, Y_true,
    Z_true, error_mm (3-D distance), age (frames since the trajectory started)."""
    session_dir = Path(session_dir)
    rest = DummyHead.from_json((session_dir / "truth" / "head.json").read_text())
    frames = {int(m["frame"]): m for m in json.loads((session_dir / "truth" / "frames.json").read_text())["frames"]}
    tab = T.tracked_rows(table)[["point_id", "frame", *T.XYZ]].copy()
    mats = start_materials(table, session_dir, template)
    m = np.stack(mats.reindex(tab["point_id"].to_numpy()).to_numpy())
    truth = np.full((len(tab), 3), np.nan)
    for f, idx in tab.groupby("frame").indices.items():
        if int(f) not in frames:
            raise InputError(f"{session_dir}: frame {f} is not in truth/frames.json")
        truth[idx] = material_positions(rest, frames[int(f)], m[idx])
    tab[["X_true", "Y_true", "Z_true"]] = truth
    tab["error_mm"] = np.linalg.norm(tab[list(T.XYZ)].to_numpy() - truth, axis=1)
    start = tab.groupby("point_id")["frame"].transform("min")
    tab["age"] = tab["frame"] - start
    return tab


def body_tracking_errors(table: pd.DataFrame, session_dir, template: str) -> pd.DataFrame:
    """:func:`tracking_errors` for a full-body session of :func:`~dapuzzo_nb.synth.body_session.write_body_session`:
    a trajectory starts on the point its template pixel sees at its first tracked frame (the per-pixel truth,
    bilinear between pixel centres). On the body that point is rigidly attached to one part's bone (the dominant
    part) and its true position at a later frame is where the bone takes it; on the static background (wall,
    floor) it stays where it is. Points in a joint's blend zone (not rigidly attached to one bone), on pixels
    that mix body and background, or off everything get NaN truth. Columns as :func:`tracking_errors` plus
    ``on_body`` (the trajectory started on the body) and ``judged`` (its truth is defined)."""
    from .body import HumanBody
    from .body_motion import motion_pose
    from .body_session import read_body_truth

    session_dir = Path(session_dir)
    settings = json.loads((session_dir / "truth" / "settings.json").read_text())
    spec = json.loads((session_dir / "truth" / "body.json").read_text())
    body = HumanBody(**{k: spec[k] for k in ("height_mm", "girth", "margin_mm", "min_step_mm")})
    motion = settings["motion"]
    uc, vc = T.uv_columns(template)
    if uc not in table:
        raise InputError(f"trajectory table: no {uc}, {vc} columns for the template camera {template!r}")
    tab = T.tracked_rows(table)[["point_id", "frame", *T.XYZ]].copy()
    first = T.tracked_rows(table).sort_values(["point_id", "frame"]).groupby("point_id", sort=False).head(1)
    n = len(first)
    start_xyz = np.full((n, 3), np.nan)
    material = np.full((n, 3), np.nan)
    part = np.zeros(n, np.int64)
    on_body = np.zeros(n, bool)
    judged = np.zeros(n, bool)
    for f, rows in first.groupby("frame"):
        truth = read_body_truth(session_dir, template, int(f))
        u, v = rows[uc].to_numpy(), rows[vc].to_numpy()
        sel = first.index.get_indexer(rows.index)
        body_px = _bilinear(np.where(truth["body"] & ~truth["blend"], 1.0, 0.0)[..., None], u, v)[:, 0]
        back_px = _bilinear(np.where(~truth["body"] & ~truth["blend"], 1.0, 0.0)[..., None], u, v)[:, 0]
        xyz = _bilinear(truth["xyz_mm"], u, v)
        finite = np.isfinite(xyz).all(axis=1)
        b = finite & (body_px == 1.0)
        g = finite & (back_px == 1.0)
        start_xyz[sel] = xyz
        on_body[sel[b]] = True
        judged[sel[g]] = True
        if b.any():
            m, p, w = motion_pose(body, motion, int(f)).material_points(xyz[b])
            material[sel[b]], part[sel[b]], judged[sel[b]] = m, p, w == 1.0
    k = pd.Series(np.arange(n), index=first["point_id"].to_numpy()).loc[tab["point_id"].to_numpy()].to_numpy()
    true_xyz = np.full((len(tab), 3), np.nan)
    for f, idx in tab.groupby("frame").indices.items():
        kk = k[idx]
        static = judged[kk] & ~on_body[kk]
        true_xyz[idx[static]] = start_xyz[kk[static]]
        moving = judged[kk] & on_body[kk]
        if moving.any():
            true_xyz[idx[moving]] = motion_pose(body, motion, int(f)).to_world(material[kk[moving]], part[kk[moving]])
    tab[["X_true", "Y_true", "Z_true"]] = true_xyz
    tab["error_mm"] = np.linalg.norm(tab[list(T.XYZ)].to_numpy() - true_xyz, axis=1)
    tab["on_body"] = on_body[k]
    tab["judged"] = judged[k]
    tab["age"] = tab["frame"] - tab.groupby("point_id")["frame"].transform("min")
    return tab


def error_summary(errors: pd.DataFrame, blunder_mm: float = 1.0) -> dict:
    """Median, 95th percentile and blunder share (> ``blunder_mm``) of the errors, and the drift ratio: the median
    error at the last frame over the median error at the second frame."""
    e = errors["error_mm"].to_numpy()
    e = e[np.isfinite(e)]
    frames = np.sort(errors["frame"].unique())
    by_frame = errors.groupby("frame")["error_mm"].median()
    second = by_frame.loc[frames[1]] if len(frames) > 1 else np.nan
    return {
        "point_frames": int(len(e)),
        "median_mm": float(np.median(e)),
        "p95_mm": float(np.percentile(e, 95)),
        "blunders_pct": float(100 * np.mean(e > blunder_mm)),
        "median_second_frame_mm": float(second),
        "median_last_frame_mm": float(by_frame.loc[frames[-1]]),
        "drift_ratio": float(by_frame.loc[frames[-1]] / second) if second > 0 else np.nan,
    }


__all__ = ["start_materials", "tracking_errors", "body_tracking_errors", "error_summary"]
