"""Local motion statistics shared by the uniformity filter and the derivation of its thresholds.

Per frame, for every trajectory: its local velocity (thesis grid: the mean of its voxel; the "neighbours"
variant: the median of its nearest other trajectories), the magnitude difference [%] and angle [deg] to it,
and the variant's noise test (:mod:`dapuzzo_nb.tracking.filters` explains both methods).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import table as T
from .kinematics import finite_differences

__all__ = [
    "kinematics_of",
    "voxel_keys",
    "voxel_deviation",
    "neighbour_median",
    "noise_test",
    "normalised_deviation2",
    "frame_deviation",
]


def kinematics_of(tab: pd.DataFrame, alive, seg, with_cov: bool = False) -> dict:
    """Velocities/accelerations of the alive rows (ends recomputed after truncations); with ``with_cov`` and
    ``sigma_*`` columns also their variances ("var_v", "var_a")."""
    s = np.where(alive, seg, -1)
    cov = T.covariance_columns(tab) if with_cov else None
    if cov is not None:
        cov = np.where(alive[:, None, None], np.nan_to_num(cov), 0.0)
    return finite_differences(s, tab[list(T.XYZ)].to_numpy(float), cov)


def voxel_keys(xyz: np.ndarray, origin: np.ndarray, size: float) -> np.ndarray:
    """One int64 key per point for its cubic voxel of edge ``size`` on the grid starting at ``origin``."""
    ijk = np.floor((np.asarray(xyz, float) - origin) / size).astype(np.int64)
    ijk -= ijk.min(axis=0) if len(ijk) else 0
    dims = ijk.max(axis=0) + 1 if len(ijk) else np.ones(3, np.int64)
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def _deviation(v, m, counts, min_density, min_velocity, stationary_among_moving: bool = False):
    speed = np.linalg.norm(v, axis=1)
    ms = np.linalg.norm(m, axis=1)
    moving = np.maximum(speed, ms) if stationary_among_moving else speed
    checked = (counts >= min_density) & (moving >= min_velocity)
    denom = np.maximum(ms, min_velocity)
    with np.errstate(invalid="ignore", divide="ignore"):
        pct = np.where(checked, 100.0 * np.abs(speed - ms) / denom, np.nan)
        cosang = np.einsum("ij,ij->i", v, m) / (speed * ms)
    ang = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    ang = np.where(checked & (ms >= min_velocity), ang, np.nan)
    return pct, ang, ms, checked


def voxel_deviation(keys: np.ndarray, v: np.ndarray, min_density: int, min_velocity: float):
    """Thesis grid: per row the mean velocity m of its voxel (``keys``), the magnitude difference [%] and angle.

    Voxels with fewer than ``min_density`` rows and rows with |v| < min_velocity get NaN (not checked); where
    |m| < min_velocity the difference is relative to min_velocity and the angle NaN (module docstring).
    Returns (pct, angle_deg, mean_speed, checked).
    """
    if len(keys) == 0:
        e = np.empty(0)
        return e, e, e, np.empty(0, bool)
    uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    m = np.stack([np.bincount(inv, weights=v[:, i], minlength=len(uniq)) for i in range(3)], axis=1)
    m /= counts[:, None]
    return _deviation(v, m[inv], counts[inv], min_density, min_velocity)


def neighbour_median(xyz: np.ndarray, v: np.ndarray, k: int, reach: float):
    """Per point: the component-wise median velocity m of its ``k`` nearest *other* points within ``reach``
    (Euclidean), the spread of their velocities about m (mean over the axes of (1.4826 MAD)²) and whether it
    has k of them. Returns (m (n, 3), spread2 (n,), ok (n,))."""
    from scipy.spatial import cKDTree

    n = len(xyz)
    m = np.full((n, 3), np.nan)
    spread2 = np.full(n, np.nan)
    if n <= k:
        return m, spread2, np.zeros(n, bool)
    d, nb = cKDTree(xyz).query(xyz, k=k + 1, distance_upper_bound=reach)
    d, nb = d[:, 1:], nb[:, 1:]
    ok = np.isfinite(d).all(axis=1)
    if ok.any():
        vn = v[nb[ok]]
        med = np.median(vn, axis=1)
        m[ok] = med
        mad = 1.4826 * np.median(np.abs(vn - med[:, None, :]), axis=1)
        spread2[ok] = np.mean(mad**2, axis=1)
    return m, spread2, ok


def noise_test(v, m, sigma_v, spread2, k: int, noise_scale: float, significance: float):
    """The deviation of v from its neighbours' median m against the χ²(3) quantile 1 − significance.

    The variance of each component of v − m is max((noise_scale σ_v)², spread²) (1 + π / 2k): the velocity
    noise, or the spread of the neighbours' velocities where the motion itself is locally non-uniform
    (a mouth opening on a turning head) — an isolated wrong vector deviates from neighbours that agree;
    π / 2k is the variance of a median of k values relative to one value.
    Returns (normalised |v − m|², the χ² limit).
    """
    from scipy.stats import chi2

    var = np.maximum((noise_scale * sigma_v) ** 2, np.nan_to_num(spread2)) * (1.0 + np.pi / (2.0 * k))
    return np.sum((v - m) ** 2, axis=1) / var, float(chi2.isf(significance, 3))


def normalised_deviation2(v, m, sigma_v, k: int) -> np.ndarray:
    """|v − m|² / (σ_v² (1 + π / 2k)): χ²(3)-distributed for pure noise with the right σ_v."""
    return np.sum((v - m) ** 2, axis=1) / (sigma_v**2 * (1.0 + np.pi / (2.0 * k)))


def frame_deviation(method, xyz, v, keys, size, min_density, min_velocity):
    """The uniformity statistics of the rows of one frame by ``method`` (see :data:`UNIFORMITY_METHODS`).

    Returns (pct, angle_deg, local speed, checked, m, spread2): m the local velocity of each row, spread2 the
    neighbours' spread ("neighbours"; NaN for "grid")."""
    if method == "grid":
        if len(keys) == 0:
            e = np.empty(0)
            return e, e, e, np.empty(0, bool), np.empty((0, 3)), e
        uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        m = np.stack([np.bincount(inv, weights=v[:, i], minlength=len(uniq)) for i in range(3)], axis=1)
        m = (m / counts[:, None])[inv]
        return (*_deviation(v, m, counts[inv], min_density, min_velocity), m, np.full(len(v), np.nan))
    m, spread2, ok = neighbour_median(xyz, v, min_density, size)
    counts = np.where(ok, min_density, 0)
    return (*_deviation(v, np.nan_to_num(m), counts, min_density, min_velocity, True), m, spread2)
