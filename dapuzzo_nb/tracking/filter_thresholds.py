"""Thresholds of the trajectory filters derived from the unfiltered data (thesis 7.5.4.1: "the two thresholds
can usually be determined considering the average and the maximal values occurred in the unfiltered data").

Every rule is scale-free (the same table in metres gives the same cuts) and shown to the user with the
statistics it comes from (average, median, 99th percentile, maximum):

- *max velocity*, *max acceleration*: the upper tail fence ``q99 + 3 (q99 − q50)`` of |v| and |a| over the
  tracked rows. The 99th percentile keeps fast body parts that are a minority (a hand among a torso's
  points: a quartile rule would cut them) while a blunder (a jump of many times the typical motion) lies
  far beyond it; the factor 3 is Tukey's "far out".
- *voxel size* ("grid"): the smallest edge (steps of 2^¼ from the median nearest-neighbour spacing) for
  which three quarters of the tracked points of a frame lie in voxels holding at least *min density*
  trajectories (median over up to 8 frames spread over the sequence): the finest grid on which the filter
  checks most points. ("neighbours": the reach of a neighbourhood, Tukey's far-out fence ``Q3 + 3 IQR`` of
  the distance to the min-density-th nearest other point: only isolated points go unchecked.)
- *min density*: a documented default of 10 trajectories (the thesis gives no value): with fewer, one
  wrong vector moves the local mean by more than a tenth of its error.
- *min velocity*: the speed below which a velocity is not significantly different from zero — a χ² test
  with 3 degrees of freedom at 99 %: ``√11.34 σ_v``, σ_v the median per-axis velocity σ propagated from the
  point covariances (kinematics; "neighbours": × the calibrated noise scale); a "grid" table without
  ``sigma_*`` uses the robust spread (1.4826 MAD) of the velocity vectors about their voxel means instead
  (an upper bound: it includes the true variation).
- *max difference magnitude* [%], *max angle* [deg] ("grid"): Tukey's far-out fence ``Q3 + 3 IQR`` of the
  magnitude differences and angles of all checked trajectory-frames (the filter's own statistics without
  truncation); an angle fence above 180° means no truncation by angle. ("neighbours": not used unless
  given; its noise test decides.)
- *noise scale* ("neighbours"): √(median(|v − m|² / σ²_(v−m)) / median of χ²(3)): the factor that makes the
  covariance-propagated velocity σ match the observed deviations (1 for honest covariances; without
  ``sigma_*`` columns σ_v = 1 and the scale is the noise itself).
- *significance* ("neighbours"): 1 % / (average trajectory length in frames) — a Bonferroni bound of 1 %
  false truncations per trajectory from noise alone.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

from . import table as T
from .kinematics import KIND_CENTRAL
from .local_motion import frame_deviation, kinematics_of, normalised_deviation2, velocity_covariance, voxel_keys

__all__ = [
    "DEFAULT_MIN_DENSITY",
    "CHI2_3DOF_99",
    "tail_fence",
    "tukey_fence",
    "suggest_velocity_thresholds",
    "suggest_uniformity_parameters",
    "check_voxel_size",
    "suggestions_table",
]

DEFAULT_MIN_DENSITY = 10
CHI2_3DOF_99 = 11.344866730144373  # scipy.stats.chi2.ppf(0.99, 3)
CHI2_3DOF_MEDIAN = 2.365973884375338  # scipy.stats.chi2.ppf(0.5, 3)
_VOXEL_STEP = 2.0**0.25
_MAX_SAMPLE_FRAMES = 8


def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": np.nan, "median": np.nan, "p99": np.nan, "max": np.nan}
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "p99": float(np.quantile(x, 0.99)),
        "max": float(x.max()),
    }


def tail_fence(x) -> float:
    """``q99 + 3 (q99 − q50)`` of the finite values of x (NaN when there are none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan")
    q50, q99 = np.quantile(x, [0.5, 0.99])
    return float(q99 + 3.0 * (q99 - q50))


def tukey_fence(x) -> float:
    """Tukey's far-out fence ``Q3 + 3 IQR`` of the finite values of x (NaN when there are none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan")
    q1, q3 = np.quantile(x, [0.25, 0.75])
    return float(q3 + 3.0 * (q3 - q1))


def suggest_velocity_thresholds(tab: pd.DataFrame, alive: np.ndarray, seg: np.ndarray) -> dict:
    """{"max_velocity": {stats…, "suggested"}, "max_acceleration": {…}} over the alive rows (module docstring)."""
    k = kinematics_of(tab, alive, seg)
    speed = np.linalg.norm(k["v"], axis=1)[alive]
    acc = np.linalg.norm(k["a"], axis=1)[alive]
    out = {}
    for key, x, unit in (("max_velocity", speed, "length/frame"), ("max_acceleration", acc, "length/frame²")):
        st = _stats(x)
        fence = tail_fence(x)
        if not np.isfinite(fence) or fence <= 0:
            raise InputError(
                f"cannot derive {key.replace('_', ' ')} from the data (no trajectory of 3 frames or all positions "
                "constant); give it explicitly"
            )
        out[key] = {**st, "suggested": fence, "unit": unit, "rule": "q99 + 3 (q99 - q50)"}
    return out


def _sample_frames(frame, alive):
    fr = np.unique(frame[alive])
    if fr.size <= _MAX_SAMPLE_FRAMES:
        return fr
    return fr[np.linspace(0, fr.size - 1, _MAX_SAMPLE_FRAMES).round().astype(int)]


def derive_voxel_size(xyz, frame, alive, min_density: int, method: str = "grid") -> dict:
    """The derived voxel size (module docstring): "grid": the smallest edge putting 3/4 of a frame's points
    into voxels of ≥ min density; "neighbours": Tukey's far-out fence of the distance to the min-density-th
    nearest other point (only isolated points get no neighbourhood). Median over up to 8 frames."""
    from scipy.spatial import cKDTree

    origin = xyz[alive].min(axis=0)
    extent = float(np.ptp(xyz[alive], axis=0).max())
    sizes, spacings = [], []
    for f in _sample_frames(frame, alive):
        p = xyz[alive & (frame == f)]
        if len(p) <= min_density:
            continue
        d, _ = cKDTree(p).query(p, k=min_density + 1)
        h = float(np.median(d[:, 1]))
        if not h > 0:
            continue
        spacings.append(h)
        if method == "neighbours":
            sizes.append(tukey_fence(d[:, -1]))
            continue
        size = h
        while size <= 2 * extent:
            _, inv, counts = np.unique(voxel_keys(p, origin, size), return_inverse=True, return_counts=True)
            if np.quantile(counts[inv], 0.25) >= min_density:
                sizes.append(size)
                break
            size *= _VOXEL_STEP
    if not sizes:
        raise InputError(
            f"cannot derive a voxel size: no frame has more than {min_density} (min density) trajectories in a "
            "voxel up to the scene size; give --uniformity values or a smaller min density"
        )
    rule = (
        "Q3 + 3 IQR of the distance to the min-density-th neighbour"
        if method == "neighbours"
        else "smallest edge with 3/4 of the points in voxels of >= min density"
    )
    return {
        "suggested": float(np.median(sizes)),
        "spacing_median": float(np.median(spacings)),
        "frames_used": len(sizes),
        "unit": "length",
        "rule": rule,
    }


def _frame_voxel_keys(xyz, frame, alive, size):
    """One key per row for its (frame, grid voxel) pair."""
    origin = xyz[alive].min(axis=0)
    k = voxel_keys(np.where(alive[:, None], xyz, origin), origin, size)
    _, fi = np.unique(frame, return_inverse=True)
    return k * (int(fi.max()) + 1) + fi


def _per_frame(method, xyz, frame, rows, v, vkeys, vs, md, mv, linear=False):
    """frame_deviation over every frame of ``rows``; returns full-length arrays (pct, ang, checked, m, ref_var)."""
    n = len(xyz)
    pct = np.full(n, np.nan)
    ang = np.full(n, np.nan)
    checked = np.zeros(n, bool)
    m = np.full((n, 3), np.nan)
    ref_var = np.full(n, np.nan)
    for f in np.unique(frame[rows]):
        idx = np.flatnonzero(rows & (frame == f))
        pct[idx], ang[idx], _, checked[idx], m[idx], _, ref_var[idx] = frame_deviation(
            method, xyz[idx], v[idx], vkeys[idx], vs, md, mv, linear=linear
        )
    return pct, ang, checked, m, ref_var


def suggest_uniformity_parameters(
    tab: pd.DataFrame,
    alive: np.ndarray,
    seg: np.ndarray,
    *,
    voxel_size=None,
    min_density=None,
    min_velocity=None,
    max_difference_pct=None,
    max_angle_deg=None,
    noise_scale=None,
    significance=None,
    method: str = "grid",
    velocity_model: str = "median",
) -> dict:
    """Derived uniformity parameters ({name: {"suggested", …}}); given values are used for the later steps.
    velocity_model ("neighbours"): the local velocity of the noise test whose noise is calibrated here."""
    xyz = tab[list(T.XYZ)].to_numpy(float)
    frame = tab["frame"].to_numpy()
    out: dict = {}
    md = DEFAULT_MIN_DENSITY
    out["min_density"] = {"suggested": md, "rule": "documented default (thesis gives no value)"}
    md = int(min_density) if min_density is not None else md
    out["voxel_size"] = derive_voxel_size(xyz, frame, alive, md, method)
    vs = float(voxel_size) if voxel_size is not None else out["voxel_size"]["suggested"]
    k = kinematics_of(tab, alive, seg, with_cov=True)
    v = k["v"]
    has_v = alive & (k["kind"] == KIND_CENTRAL)
    if int(has_v.sum()) < 20:
        raise InputError(
            "too few trajectory frames with a central velocity (trajectories of >= 3 frames) to derive "
            "the uniformity parameters; give them explicitly"
        )
    origin = xyz[alive].min(axis=0)
    vkeys = voxel_keys(np.where(alive[:, None], xyz, origin), origin, vs)
    row_sigma = np.sqrt(np.mean(k["var_v"], axis=1)) if "var_v" in k else np.ones(len(tab))
    lin = velocity_model == "linear"
    if method == "neighbours":
        # the local velocities once (min velocity 0), then the noise calibration from the normalised deviations
        _, _, _, m0, rv0 = _per_frame(method, xyz, frame, has_v, v, vkeys, vs, md, 0.0, lin)
        ok = has_v & np.isfinite(m0).all(axis=1)
        d2 = normalised_deviation2(v[ok], m0[ok], velocity_covariance(tab, alive, seg)[ok], rv0[ok])
        ns = float(np.sqrt(np.median(d2) / CHI2_3DOF_MEDIAN)) if d2.size else float("nan")
        if not (np.isfinite(ns) and ns > 0):
            raise InputError("cannot calibrate the velocity noise (no trajectory with neighbours); give noise_scale")
        out["noise_scale"] = {
            "suggested": ns,
            "rule": "sqrt(median(|v - m|^2 in the metric of the velocity covariance) / median of chi2_3)",
            "sigma_source": "point covariances" if "var_v" in k else "data only (no sigma columns)",
        }
        ns = float(noise_scale) if noise_scale is not None else ns
        sigma_v = ns * float(np.median(row_sigma[has_v]))
        source = out["noise_scale"]["sigma_source"] + " x noise scale"
        lengths = np.bincount(seg[alive])
        mean_len = float(lengths[lengths > 0].mean())
        out["significance"] = {
            "suggested": 0.01 / max(mean_len, 1.0),
            "mean_length_frames": mean_len,
            "rule": "1 % false alarms per trajectory of average length (Bonferroni)",
        }
    elif "var_v" in k:
        sigma_v = float(np.median(row_sigma[has_v]))
        source = "point covariances"
    else:
        keys = _frame_voxel_keys(xyz, frame, has_v, vs)
        sub = keys[has_v]
        uniq, inv, counts = np.unique(sub, return_inverse=True, return_counts=True)
        vv = v[has_v]
        mm = np.stack([np.bincount(inv, weights=vv[:, i], minlength=len(uniq)) for i in range(3)], axis=1)
        mm /= counts[:, None]
        dev = (vv - mm[inv])[counts[inv] >= md]
        sigma_v = float(1.4826 * np.median(np.abs(dev - np.median(dev, axis=0)))) if dev.size else float("nan")
        source = "spread about the voxel means (no sigma columns)"
    mv = float(np.sqrt(CHI2_3DOF_99) * sigma_v)
    if not (np.isfinite(mv) and mv > 0):
        raise InputError("cannot derive min velocity from the data (no velocity noise estimate); give it explicitly")
    out["min_velocity"] = {
        "suggested": mv,
        "sigma_v": sigma_v,
        "sigma_source": source,
        "unit": "length/frame",
        "rule": "sqrt(chi2_3(0.99)) * sigma_v",
    }
    mv = float(min_velocity) if min_velocity is not None else mv
    pct, ang, checked, _, _ = _per_frame(method, xyz, frame, has_v, v, vkeys, vs, md, mv, lin)
    n_checked = int(checked.sum())
    if n_checked < 20:
        raise InputError(
            f"cannot derive the uniformity thresholds: only {n_checked} trajectory-frames are checked with voxel "
            f"size {vs:.4g}, min density {md}, min velocity {mv:.4g}; give them explicitly"
        )
    if method == "neighbours":
        note = "not used by the neighbours variant unless given: its noise test decides"
        out["max_difference_pct"] = {**_stats(pct), "suggested": None, "unit": "%", "rule": note, "checked": n_checked}
        out["max_angle_deg"] = {**_stats(ang), "suggested": None, "unit": "deg", "rule": note}
        return out
    pf = tukey_fence(pct)
    af = tukey_fence(ang)
    out["max_difference_pct"] = {
        **_stats(pct),
        "suggested": pf,
        "unit": "%",
        "rule": "Q3 + 3 IQR",
        "checked": n_checked,
    }
    out["max_angle_deg"] = {
        **_stats(ang),
        "suggested": float(af) if np.isfinite(af) else 180.0,
        "unit": "deg",
        "rule": "Q3 + 3 IQR",
        "checked": int(np.isfinite(ang).sum()),
    }
    for key in ("max_difference_pct", "max_angle_deg"):
        if not out[key]["suggested"] > 0:
            raise InputError(f"cannot derive {key}: every checked deviation is zero; give it explicitly")
    return out


def check_voxel_size(tab: pd.DataFrame, alive: np.ndarray, size: float, name: str = "trajectories") -> None:
    """A voxel at least as large as the scene (every point in one voxel) is an input error."""
    xyz = tab[list(T.XYZ)].to_numpy(float)[alive]
    extent = float(np.ptp(xyz, axis=0).max()) if len(xyz) else 0.0
    if size >= extent:
        raise InputError(
            f"{name}: voxel size {size:.4g} is not smaller than the scene ({extent:.4g} in table units, the largest "
            "extent of the tracked points): the uniformity filter would compare every point with one mean"
        )


def suggestions_table(result_or_suggestions) -> pd.DataFrame:
    """The derived thresholds with the statistics they come from, one row per parameter (for display)."""
    sug = getattr(result_or_suggestions, "suggestions", result_or_suggestions)
    used = getattr(result_or_suggestions, "thresholds", {})
    rows = []
    for group, params in sug.items():
        for key, d in params.items():
            row = {"filter": group, "parameter": key}
            row.update({k: d.get(k) for k in ("n", "mean", "median", "p99", "max")})
            row["suggested"] = d.get("suggested")
            row["used"] = used.get(group, {}).get(key) if isinstance(used.get(group), dict) else None
            row["rule"] = d.get("rule")
            rows.append(row)
    return pd.DataFrame(rows)
