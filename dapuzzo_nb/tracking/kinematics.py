"""Velocity and acceleration of every trajectory point (thesis 7.1.2, 8.1 step 6; anchors.md §6).

Per trajectory (the rows of one ``point_id`` tracked at consecutive frames; a gap or a non-tracked row ends
it, see :func:`dapuzzo_nb.tracking.table.segment_ids`), with Δt = 1 frame:

- inside: central differences ``v_k = (X_k+1 − X_k−1) / 2`` and ``a_k = X_k+1 − 2 X_k + X_k−1``;
- at the first / last frame: the one-sided velocity ``X_k+1 − X_k`` / ``X_k − X_k−1``, acceleration NaN;
- a trajectory of one frame: velocity and acceleration NaN.

Their covariances, with independent point covariances Σ (the forward intersection's, thesis 5.1.1):
``Σ_v = (Σ_k+1 + Σ_k−1) / 4`` (central), ``Σ_k+1 + Σ_k`` (one-sided), ``Σ_a = Σ_k+1 + 4 Σ_k + Σ_k−1``; the
``sigma_V* / sigma_A*`` columns are the square roots of their diagonals. With a frame rate f [Hz] the same
quantities in mm/s (× f) and mm/s² (× f²) are added, and ``time_s = frame / f``.

Everything is vectorised over the rows (no Python loop over trajectories).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

from . import table as T

__all__ = ["finite_differences", "add_kinematics", "kinematics_summary"]

# velocity kinds per row (returned by finite_differences)
KIND_NONE = 0  #: no velocity (single-frame trajectory or not tracked)
KIND_FORWARD = 1  #: first frame: X_k+1 − X_k
KIND_BACKWARD = 2  #: last frame: X_k − X_k−1
KIND_CENTRAL = 3  #: inside: (X_k+1 − X_k−1) / 2


def finite_differences(seg: np.ndarray, xyz: np.ndarray, cov: np.ndarray | None = None) -> dict:
    """Velocity and acceleration [per frame] of rows sorted by (point_id, frame) with segment numbers ``seg``.

    seg: (n,) trajectory number of each row (-1: not tracked), rows of one trajectory contiguous and in
    frame order. xyz: (n, 3). cov: optional (n, 3, 3) point covariances.
    Returns {"v": (n, 3), "a": (n, 3), "kind": (n,) int8} and, with ``cov``, "var_v", "var_a" (n, 3) (the
    diagonals of Σ_v, Σ_a).
    """
    seg = np.asarray(seg, np.int64)
    x = np.asarray(xyz, float)
    n = len(seg)
    if x.shape != (n, 3):
        raise InputError(f"finite_differences: xyz must be ({n}, 3), got {x.shape}")
    ok = seg >= 0
    has_prev = np.zeros(n, bool)
    has_next = np.zeros(n, bool)
    if n > 1:
        same = (seg[1:] == seg[:-1]) & ok[1:]
        has_prev[1:] = same
        has_next[:-1] = same
    xp = np.empty_like(x)
    xn = np.empty_like(x)
    xp[1:], xp[:1] = x[:-1], np.nan
    xn[:-1], xn[-1:] = x[1:], np.nan
    central = has_prev & has_next
    fwd = has_next & ~has_prev
    bwd = has_prev & ~has_next
    v = np.full((n, 3), np.nan)
    v[central] = 0.5 * (xn[central] - xp[central])
    v[fwd] = xn[fwd] - x[fwd]
    v[bwd] = x[bwd] - xp[bwd]
    a = np.full((n, 3), np.nan)
    a[central] = xn[central] - 2.0 * x[central] + xp[central]
    kind = np.zeros(n, np.int8)
    kind[fwd], kind[bwd], kind[central] = KIND_FORWARD, KIND_BACKWARD, KIND_CENTRAL
    out = {"v": v, "a": a, "kind": kind}
    if cov is not None:
        c = np.asarray(cov, float)
        if c.shape != (n, 3, 3):
            raise InputError(f"finite_differences: cov must be ({n}, 3, 3), got {c.shape}")
        d = np.stack([c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]], axis=1)
        dp = np.empty_like(d)
        dn = np.empty_like(d)
        dp[1:], dp[:1] = d[:-1], np.nan
        dn[:-1], dn[-1:] = d[1:], np.nan
        var_v = np.full((n, 3), np.nan)
        var_v[central] = 0.25 * (dn[central] + dp[central])
        var_v[fwd] = dn[fwd] + d[fwd]
        var_v[bwd] = d[bwd] + dp[bwd]
        var_a = np.full((n, 3), np.nan)
        var_a[central] = dn[central] + 4.0 * d[central] + dp[central]
        out["var_v"], out["var_a"] = var_v, var_a
    return out


def _check_rate(frame_rate_hz):
    if frame_rate_hz is None:
        return None
    try:
        f = float(frame_rate_hz)
    except (TypeError, ValueError):
        raise InputError(f"frame_rate_hz must be a number, got {frame_rate_hz!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise InputError(f"frame_rate_hz must be > 0, got {frame_rate_hz!r}")
    return f


def add_kinematics(table: pd.DataFrame, frame_rate_hz: float | None = None, *, name: str = "trajectories"):
    """The table (validated, sorted by point_id and frame) with the velocity and acceleration columns.

    Adds (or replaces) ``VX VY VZ`` [mm/frame], ``AX AY AZ`` [mm/frame²], ``V_abs``, ``A_abs`` and, when the
    table has ``sigma_X/Y/Z`` (and optionally ``cov_*``), ``sigma_VX … sigma_AZ``; with ``frame_rate_hz`` also
    ``time_s`` and the mm/s, mm/s² columns. Rows that are not tracked (``status`` ≠ 0) get NaN. Other columns
    are carried unchanged. The table passed in is not modified.
    """
    rate = _check_rate(frame_rate_hz)
    out = T.validate_table(table, name=name)
    tracked = out[T.STATUS].to_numpy() == 0 if T.STATUS in out.columns else np.ones(len(out), bool)
    seg = T.segment_ids(out["point_id"].to_numpy(), out["frame"].to_numpy(), tracked)
    cov = T.covariance_columns(out)
    if cov is not None and not np.isfinite(cov[tracked]).all():
        raise InputError(f"{name}: NaN or infinite sigma_X/Y/Z or cov_* in tracked rows")
    res = finite_differences(seg, out[list(T.XYZ)].to_numpy(float), cov)
    cols: dict[str, np.ndarray] = {}
    for i in range(3):
        cols[T.VELOCITY[i]] = res["v"][:, i]
    for i in range(3):
        cols[T.ACCELERATION[i]] = res["a"][:, i]
    cols[T.SPEED] = np.linalg.norm(res["v"], axis=1)
    cols[T.ACCEL_MAGNITUDE] = np.linalg.norm(res["a"], axis=1)
    if cov is not None:
        for i in range(3):
            cols[T.SIGMA_VELOCITY[i]] = np.sqrt(res["var_v"][:, i])
        for i in range(3):
            cols[T.SIGMA_ACCELERATION[i]] = np.sqrt(res["var_a"][:, i])
    if rate is not None:
        cols[T.TIME] = out["frame"].to_numpy(float) / rate
        for i in range(3):
            cols[T.VELOCITY_PER_S[i]] = res["v"][:, i] * rate
        for i in range(3):
            cols[T.ACCELERATION_PER_S2[i]] = res["a"][:, i] * rate**2
        if cov is not None:
            for i in range(3):
                cols[T.SIGMA_VELOCITY_PER_S[i]] = np.sqrt(res["var_v"][:, i]) * rate
            for i in range(3):
                cols[T.SIGMA_ACCELERATION_PER_S2[i]] = np.sqrt(res["var_a"][:, i]) * rate**2
    keep = [c for c in out.columns if c not in cols]
    return pd.concat([out[keep], pd.DataFrame(cols, index=out.index)], axis=1)


def kinematics_summary(table: pd.DataFrame, frame_rate_hz: float | None = None) -> pd.DataFrame:
    """Average, median, 99th percentile and maximum of |v| and |a| over the tracked rows (thesis 7.5.4.1).

    Index: "velocity [mm/frame]", "acceleration [mm/frame²]" (and the per-second rows with a frame rate).
    """
    rate = _check_rate(frame_rate_hz)
    k = add_kinematics(table) if T.SPEED not in table.columns else table
    rows = {}
    for label, col, p in (("velocity [mm/frame]", T.SPEED, 1), ("acceleration [mm/frame²]", T.ACCEL_MAGNITUDE, 2)):
        x = k[col].to_numpy(float)
        x = x[np.isfinite(x)]
        stats = _stats(x)
        rows[label] = stats
        if rate is not None:
            unit = "mm/s" if p == 1 else "mm/s²"
            scaled = {key: val * rate**p for key, val in stats.items() if key != "n"}
            rows[f"{label.split(' ')[0]} [{unit}]"] = {"n": stats["n"], **scaled}
    return pd.DataFrame(rows).T[["n", "mean", "median", "p99", "max"]]


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"n": 0, "mean": np.nan, "median": np.nan, "p99": np.nan, "max": np.nan}
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "p99": float(np.quantile(x, 0.99)),
        "max": float(x.max()),
    }
