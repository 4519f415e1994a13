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
    "relative_deviation",
    "window_deviation",
    "support_count",
    "mahalanobis2",
    "position_covariance",
    "velocity_covariance",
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


def neighbour_median(xyz: np.ndarray, v: np.ndarray, k: int, reach: float, *, return_neighbours: bool = False):
    """Per point: the component-wise median velocity m of its ``k`` nearest *other* points within ``reach``
    (Euclidean), the spread of their velocities about m (mean over the axes of (1.4826 MAD)²) and whether it
    has k of them. Returns (m (n, 3), spread2 (n,), ok (n,)) and, with ``return_neighbours``, the (n, k)
    neighbour indices (n where a point has fewer than k within reach)."""
    from scipy.spatial import cKDTree

    n = len(xyz)
    m = np.full((n, 3), np.nan)
    spread2 = np.full(n, np.nan)
    if n <= k:
        out = (m, spread2, np.zeros(n, bool))
        return (*out, np.full((n, k), n, np.int64)) if return_neighbours else out
    d, nb = cKDTree(xyz).query(xyz, k=k + 1, distance_upper_bound=reach)
    d, nb = d[:, 1:], nb[:, 1:]
    ok = np.isfinite(d).all(axis=1)
    if ok.any():
        vn = v[nb[ok]]
        med = np.median(vn, axis=1)
        m[ok] = med
        mad = 1.4826 * np.median(np.abs(vn - med[:, None, :]), axis=1)
        spread2[ok] = np.mean(mad**2, axis=1)
    return (m, spread2, ok, nb) if return_neighbours else (m, spread2, ok)


#: median of the χ²(3) distribution: calibrates a noise scale from the median of normalised squared deviations
#: median of the χ²(3) distribution: calibrates a noise scale from the median of normalised squared deviations
CHI2_3_MEDIAN = 2.365973884375338


def mahalanobis2(dv: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """dvᵀ cov⁻¹ dv per row: dv (n, 3), cov (n, 3, 3)."""
    if len(dv) == 0:
        return np.empty(0)
    return np.einsum("ni,ni->n", dv, np.linalg.solve(cov, dv[:, :, None])[:, :, 0])


def _test_covariance(cov: np.ndarray, scale2, spread2) -> np.ndarray:
    """scale² Σ plus, isotropically, the part of the neighbours' spread² that the noise does not explain."""
    c = float(scale2) * np.asarray(cov, float)
    excess = np.maximum(np.nan_to_num(spread2) - np.trace(c, axis1=1, axis2=2) / 3.0, 0.0)
    return c + excess[:, None, None] * np.eye(3)


def relative_deviation(
    d: np.ndarray, cov_d: np.ndarray, nb: np.ndarray, k: int, scale2: float | None = None
) -> tuple[np.ndarray, float]:
    """How far each point's displacement ``d`` (n, 3) departs from its neighbours' (``nb``, (n, k) indices, n
    for none), normalised so that pure noise is χ²(3)-distributed.

    d may be NaN (no displacement over that span: the trajectory is younger). The local displacement m is the
    component-wise median over the neighbours with a displacement (at least ⌈k/2⌉ of them). The test
    covariance is s² Σ_d (Σ_d (n, 3, 3) from the point covariances, or the identity) plus, isotropically, the
    part of the neighbours' spread (1.4826 MAD)² that s² Σ_d does not explain (locally non-uniform motion),
    times 1 + π / 2k' (the variance of a median of k' values); s² = median(|d − m|²_Σ) / median χ²(3) is
    calibrated on this set of points (the data's own noise: white noise, drift, covariances too small or too
    large). Returns (normalised |d − m|² (NaN: not testable), s²).
    """
    n = len(d)
    out = np.full(n, np.nan)
    valid = np.isfinite(d).all(axis=1)
    if n == 0 or not valid.any():
        return out, float("nan")
    dd = np.vstack([np.where(valid[:, None], d, np.nan), np.full((1, 3), np.nan)])
    dn = dd[np.minimum(nb, n)]  # (n, k, 3), NaN where no neighbour or no displacement
    have = np.isfinite(dn[:, :, 0]).sum(axis=1)
    ok = valid & (have >= (k + 1) // 2)
    if not ok.any():
        return out, float("nan")
    with np.errstate(invalid="ignore"):
        med = np.nanmedian(dn[ok], axis=1)
        mad = 1.4826 * np.nanmedian(np.abs(dn[ok] - med[:, None, :]), axis=1)
    spread2 = np.mean(mad**2, axis=1)
    dv = d[ok] - med
    c = np.asarray(cov_d, float)[ok]
    s2 = float(np.median(mahalanobis2(dv, c)) / CHI2_3_MEDIAN) if scale2 is None else float(scale2)
    out[ok] = mahalanobis2(dv, _test_covariance(c, s2, spread2)) / (1.0 + np.pi / (2.0 * have[ok]))
    return out, s2


def window_deviation(x_now, x_back, cov_d, cand, k, scale2=None):
    """:func:`relative_deviation` of the displacement x_now − x_back over a window, against the ``k`` of each
    point's candidate neighbours ``cand`` ((n, m) indices, n for none) whose distance to it changed least over
    the window: neighbours on the same rigid or smoothly deforming part of the surface, not those of a part
    that moves past it (a forearm past the upper arm, the lower lip past the upper one). Returns
    (normalised |d − m|², the calibrated s²)."""
    n = len(x_now)
    d = x_now - x_back
    valid = np.isfinite(d).all(axis=1)
    if n == 0 or not valid.any():
        return np.full(n, np.nan), float("nan")
    pad_now = np.vstack([x_now, np.full((1, 3), np.nan)])
    pad_back = np.vstack([np.where(valid[:, None], x_back, np.nan), np.full((1, 3), np.nan)])
    c = np.minimum(cand, n)
    with np.errstate(invalid="ignore"):
        change = np.abs(
            np.linalg.norm(pad_now[c] - x_now[:, None, :], axis=2)
            - np.linalg.norm(pad_back[c] - x_back[:, None, :], axis=2)
        )
    change = np.where(np.isfinite(change), change, np.inf)
    order = np.argsort(change, axis=1, kind="stable")[:, :k]
    sel = np.take_along_axis(c, order, axis=1)
    sel = np.where(np.isfinite(np.take_along_axis(change, order, axis=1)), sel, n)
    return relative_deviation(d, cov_d, sel, k, scale2)


def noise_test(v, m, cov_v, spread2, k: int, noise_scale: float, significance: float):
    """The deviation of v from its neighbours' median m against the χ²(3) quantile 1 − significance.

    The test covariance of v − m is noise_scale² Σ_v (Σ_v (n, 3, 3) the velocity covariance from the point
    covariances, or the identity) plus, isotropically, the part of the neighbours' velocity spread² that the
    noise does not explain — where the motion itself is locally non-uniform (a mouth opening on a turning
    head) a deviation of that size is normal, while an isolated wrong vector deviates from neighbours that
    agree — times 1 + π / 2k, the variance of a median of k values relative to one value. The full Σ_v
    matters: with the depth axis 2× worse determined, a test on |v − m|² over the mean variance has several
    times its nominal false alarms.
    Returns (normalised |v − m|² (the squared Mahalanobis distance), the χ² limit).
    """
    from scipy.stats import chi2

    c = _test_covariance(cov_v, noise_scale**2, spread2)
    return mahalanobis2(v - m, c) / (1.0 + np.pi / (2.0 * k)), float(chi2.isf(significance, 3))


def normalised_deviation2(v, m, cov_v, k: int) -> np.ndarray:
    """|v − m|²_Σ / (1 + π / 2k): χ²(3)-distributed for pure noise with the right velocity covariance Σ_v."""
    return mahalanobis2(v - m, np.asarray(cov_v, float)) / (1.0 + np.pi / (2.0 * k))


def position_covariance(tab: pd.DataFrame) -> np.ndarray:
    """(n, 3, 3) point covariances, the identity for every row where the table has no ``sigma_*`` columns."""
    cov = T.covariance_columns(tab)
    return np.broadcast_to(np.eye(3), (len(tab), 3, 3)).copy() if cov is None else np.nan_to_num(cov)


def velocity_covariance(tab: pd.DataFrame, alive, seg) -> np.ndarray:
    """(n, 3, 3) covariance of the central velocity (Σ_k+1 + Σ_k−1) / 4 of every row with a previous and a
    next row in its trajectory; the identity elsewhere and for every row without ``sigma_*`` columns."""
    n = len(tab)
    out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    if T.covariance_columns(tab) is None or n < 3:
        return out
    cov = position_covariance(tab)
    s = np.where(alive, seg, -1)
    central = np.zeros(n, bool)
    central[1:-1] = (s[1:-1] >= 0) & (s[:-2] == s[1:-1]) & (s[2:] == s[1:-1])
    r = np.flatnonzero(central)
    out[r] = 0.25 * (cov[r + 1] + cov[r - 1])
    return out


def frame_deviation(method, xyz, v, keys, size, min_density, min_velocity, *, return_neighbours=False):
    """The uniformity statistics of the rows of one frame by ``method`` (see :data:`UNIFORMITY_METHODS`).

    Returns (pct, angle_deg, local speed, checked, m, spread2): m the local velocity of each row, spread2 the
    neighbours' spread ("neighbours"; NaN for "grid"); with ``return_neighbours`` ("neighbours" only) also the
    (n, min_density) neighbour indices of :func:`neighbour_median`."""
    if method == "grid":
        if len(keys) == 0:
            e = np.empty(0)
            return e, e, e, np.empty(0, bool), np.empty((0, 3)), e
        uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        m = np.stack([np.bincount(inv, weights=v[:, i], minlength=len(uniq)) for i in range(3)], axis=1)
        m = (m / counts[:, None])[inv]
        return (*_deviation(v, m, counts[inv], min_density, min_velocity), m, np.full(len(v), np.nan))
    m, spread2, ok, nb = neighbour_median(xyz, v, min_density, size, return_neighbours=True)
    counts = np.where(ok, min_density, 0)
    out = (*_deviation(v, np.nan_to_num(m), counts, min_density, min_velocity, True), m, spread2)
    return (*out, nb) if return_neighbours else out


def support_count(
    d: np.ndarray, cov_d: np.ndarray, nb: np.ndarray, scale2: float, limit: float, rows=None
) -> np.ndarray:
    """How many of each point's neighbours (``nb``, (n, k) indices into d, n for none) move like it: the squared
    Mahalanobis distance of the two displacements, with the covariance scale2 (Σ_i + Σ_j), below ``limit``.
    ``rows``: only for these points (indices; default all)."""
    n = len(d)
    rows = np.arange(n) if rows is None else np.asarray(rows, np.int64)
    if n == 0 or len(rows) == 0:
        return np.zeros(len(rows), np.int64)
    cov_d = np.asarray(cov_d, float)
    pad_d = np.vstack([d, np.full((1, 3), np.nan)])
    pad_c = np.concatenate([cov_d, np.eye(3)[None]], axis=0)
    c = np.minimum(nb[rows], n)
    diff = pad_d[c] - d[rows][:, None, :]  # (m, k, 3)
    cov = scale2 * (pad_c[c] + cov_d[rows][:, None])
    ok = np.isfinite(diff).all(axis=2)
    diff = np.where(ok[..., None], diff, 0.0)
    m2 = np.einsum("nki,nki->nk", diff, np.linalg.solve(cov, diff[..., None])[..., 0])
    return np.sum(ok & (m2 < limit), axis=1)
