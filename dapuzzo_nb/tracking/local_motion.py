"""Local motion statistics shared by the uniformity filter and the derivation of its thresholds.

Per frame, for every trajectory: its local velocity (thesis grid: the mean of its voxel; the "neighbours"
variant: the median of the velocities of its nearest other trajectories, or a robust linear model of them,
:func:`local_reference`), the magnitude difference [%] and angle [deg] to it, and the variant's noise test
(:mod:`dapuzzo_nb.tracking.filters` explains both methods).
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
    "neighbour_velocity",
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


#: fewest usable neighbours for the local linear model (3 parameters per axis); fewer: the median
MIN_LINEAR = 6
#: residuals beyond this many robust σ are left out of the local fit (neighbours that are themselves wrong)
TRIM = 3.0
#: the first fit leaves out the neighbours beyond this many robust σ of the neighbours' median (gross outliers)
TRIM_START = 5.0


def _nanmedian1(a: np.ndarray) -> np.ndarray:
    """np.nanmedian(a, axis=1) of a (n, k, 3) (NaN: none; all-NaN rows give NaN), by one sort (NaNs last)."""
    s = np.sort(a, axis=1)
    cnt = np.isfinite(s).sum(axis=1)  # (n, 3)
    lo = np.maximum(cnt - 1, 0) // 2
    hi = cnt // 2
    lo_v = np.take_along_axis(s, lo[:, None, :], axis=1)[:, 0]
    hi_v = np.take_along_axis(s, np.minimum(hi, a.shape[1] - 1)[:, None, :], axis=1)[:, 0]
    return np.where(cnt > 0, 0.5 * (lo_v + hi_v), np.nan)


def _median_reference(vn, have):
    """Component-wise median of the neighbours' values vn (n, k, 3) (NaN: none) and their spread about it."""
    med = _nanmedian1(vn)
    mad = 1.4826 * _nanmedian1(np.abs(vn - med[:, None, :]))
    return med, np.mean(mad**2, axis=1), np.pi / (2.0 * np.maximum(have, 1))


def local_reference(x: np.ndarray, vals: np.ndarray, nb: np.ndarray, k_min: int, linear: bool = True):
    """The local value of ``vals`` (n, 3) at each point from its neighbours ``nb`` ((n, k) indices, n for none;
    neighbours whose value is NaN are not used): a robust linear model in the point's tangent plane.

    The neighbours' offsets from the point (positions ``x`` (n, 3)) are projected on their two principal
    directions (s, t), and v = a + b·s + c·t is fitted per axis by least squares: first without the gross
    outliers (beyond :data:`TRIM_START` robust σ of the neighbours' median), then again without the neighbours
    whose residual is beyond :data:`TRIM` robust σ of the first fit (neighbours that are themselves wrong). A
    smooth motion field that varies across the neighbourhood (a turning head, a bending arm: the velocity grows
    with the distance from the axis) is then no deviation, where a median or a mean would report its gradient
    times the neighbourhood's radius. The value at the point is a. Where fewer than
    :data:`MIN_LINEAR` neighbours are usable or they lie on a line, the median is the reference.

    Returns (m (n, 3), spread2 (n,): the mean over the axes of the squared robust σ (1.4826 MAD) of the kept
    neighbours' residuals, corrected for the 3 fitted parameters, ref_var (n,): the variance of m relative to
    that of one neighbour's value (the leverage [1, 0, 0] N⁻¹ [1, 0, 0]ᵀ; π / 2k' for the median of k'), have
    (n,): the neighbours used). m, spread2 and ref_var are NaN where fewer than ``k_min`` neighbours have a
    value. ``linear=False``: the median everywhere (the reference before this model).
    """
    n = len(x)
    kk = nb.shape[1] if nb.ndim == 2 else 0
    m = np.full((n, 3), np.nan)
    spread2 = np.full(n, np.nan)
    ref_var = np.full(n, np.nan)
    if n == 0 or kk == 0:
        return m, spread2, ref_var, np.zeros(n, np.int64)
    pad_v = np.vstack([np.asarray(vals, float), np.full((1, 3), np.nan)])
    pad_x = np.vstack([np.asarray(x, float), np.full((1, 3), np.nan)])
    c = np.minimum(nb, n)
    vn = pad_v[c]  # (n, k, 3)
    valid = np.isfinite(vn).all(axis=2)
    have = valid.sum(axis=1)
    ok = have >= max(1, k_min)
    if not ok.any():
        return m, spread2, ref_var, have
    vn, valid, hv = vn[ok], valid[ok], have[ok]
    med, sp_med, rv_med = _median_reference(vn, hv)
    mo, so, ro = med.copy(), sp_med.copy(), rv_med.copy()
    lin = (hv >= MIN_LINEAR) & linear
    if lin.any():
        V = np.where(valid[lin][..., None], vn[lin], 0.0)
        w = valid[lin].copy()
        P = np.where(w[..., None], pad_x[c[ok][lin]] - x[ok][lin][:, None, :], 0.0)
        cnt = w.sum(axis=1)
        mean = P.sum(axis=1) / cnt[:, None]
        Q = np.where(w[..., None], P - mean[:, None], 0.0)
        ev, evec = np.linalg.eigh(np.matmul(Q.transpose(0, 2, 1), Q))  # ascending eigenvalues
        planar = ev[:, 1] > 1e-6 * ev[:, 2]  # neighbours on a line: no tangent plane
        st = np.matmul(P, evec[:, :, 1:])  # offsets along the two principal directions (n, k, 2)
        A = np.concatenate([np.ones((*st.shape[:2], 1)), st], axis=2)  # (n, k, 3)
        At = A.transpose(0, 2, 1)
        # the start: without the gross outliers about the median (their pull on a least-squares fit would hide
        # them from the trimming that follows; the median's spread holds the motion gradient, so few go)
        r2m = np.sum((V - med[lin][:, None, :]) ** 2, axis=2) / 3.0
        w = valid[lin] & (r2m <= TRIM_START**2 * np.maximum(sp_med[lin], 1e-300)[:, None])
        for final in (False, True):
            fit_ok = planar & (w.sum(axis=1) >= MIN_LINEAR)
            Atw = At * w[:, None, :]
            N = np.matmul(Atw, A)
            N[~fit_ok] = np.eye(3)
            coef = np.linalg.solve(N, np.matmul(Atw, V))
            resid = V - np.matmul(A, coef)
            mad = 1.4826 * _nanmedian1(np.where(w[..., None], np.abs(resid), np.nan))
            used = w.sum(axis=1)
            sp = np.mean(mad**2, axis=1) * used / np.maximum(used - 3, 1)
            if not final:
                r2 = np.sum(resid**2, axis=2) / 3.0
                w = valid[lin] & (r2 <= TRIM**2 * np.maximum(sp, 1e-300)[:, None])
        rv = np.linalg.inv(N)[:, 0, 0]
        li = np.flatnonzero(lin)[fit_ok]
        mo[li] = coef[fit_ok, 0, :]
        so[li] = sp[fit_ok]
        ro[li] = rv[fit_ok]
        hv = hv.copy()
        hv[li] = used[fit_ok]
    m[ok], spread2[ok], ref_var[ok] = mo, so, ro
    have = have.copy()
    have[ok] = hv
    return m, spread2, ref_var, have


def neighbour_velocity(
    xyz: np.ndarray, v: np.ndarray, k: int, reach: float, *, linear: bool = False, return_neighbours: bool = False
):
    """Per point the local velocity m of its ``k`` nearest *other* points within ``reach`` (Euclidean) by
    :func:`local_reference` (the component-wise median; ``linear``: the robust linear model in the tangent plane),
    the spread of their velocities about it, the variance factor of m and whether it has k neighbours. Returns
    (m (n, 3), spread2 (n,), ref_var (n,), ok (n,)) and, with ``return_neighbours``, the (n, k) neighbour indices
    (n where a point has fewer than k within reach)."""
    from scipy.spatial import cKDTree

    n = len(xyz)
    m = np.full((n, 3), np.nan)
    spread2 = np.full(n, np.nan)
    ref_var = np.full(n, np.nan)
    if n <= k:
        out = (m, spread2, ref_var, np.zeros(n, bool))
        return (*out, np.full((n, k), n, np.int64)) if return_neighbours else out
    d, nb = cKDTree(xyz).query(xyz, k=k + 1, distance_upper_bound=reach)
    d, nb = d[:, 1:], nb[:, 1:]
    ok = np.isfinite(d).all(axis=1)
    nb = np.where(np.isfinite(d), nb, n)
    if ok.any():
        sub = np.where(ok[:, None], nb, n)
        mm, ss, rv, _ = local_reference(xyz, v, sub, k, linear)
        m[ok], spread2[ok], ref_var[ok] = mm[ok], ss[ok], rv[ok]
    return (m, spread2, ref_var, ok, nb) if return_neighbours else (m, spread2, ref_var, ok)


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
    x: np.ndarray,
    d: np.ndarray,
    cov_d: np.ndarray,
    nb: np.ndarray,
    k: int,
    scale2: float | None = None,
    linear: bool = True,
) -> tuple[np.ndarray, float]:
    """How far each point's displacement ``d`` (n, 3) departs from its neighbours' (``nb``, (n, k) indices, n
    for none), normalised so that pure noise is χ²(3)-distributed.

    x: the points' positions (n, 3); d may be NaN (no displacement over that span: the trajectory is younger).
    The local displacement m is :func:`local_reference` over the neighbours with a displacement (at least
    ⌈k/2⌉ of them). The test covariance is s² Σ_d (Σ_d (n, 3, 3) from the point covariances, or the identity)
    plus, isotropically, the part of the neighbours' spread about m that s² Σ_d does not explain (locally
    non-uniform motion), times 1 + the variance factor of m; s² = median(|d − m|²_Σ) / median χ²(3) is
    calibrated on this set of points (the data's own noise: white noise, drift, covariances too small or too
    large). Returns (normalised |d − m|² (NaN: not testable), s²).
    """
    n = len(d)
    out = np.full(n, np.nan)
    valid = np.isfinite(d).all(axis=1)
    if n == 0 or not valid.any():
        return out, float("nan")
    m, spread2, ref_var, _ = local_reference(x, np.where(valid[:, None], d, np.nan), nb, (k + 1) // 2, linear)
    ok = valid & np.isfinite(m).all(axis=1)
    if not ok.any():
        return out, float("nan")
    dv = d[ok] - m[ok]
    c = np.asarray(cov_d, float)[ok]
    s2 = float(np.median(mahalanobis2(dv, c)) / CHI2_3_MEDIAN) if scale2 is None else float(scale2)
    out[ok] = mahalanobis2(dv, _test_covariance(c, s2, spread2[ok])) / (1.0 + ref_var[ok])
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
    return relative_deviation(x_now, d, cov_d, sel, k, scale2)


def noise_test(v, m, cov_v, spread2, ref_var, noise_scale: float, significance: float):
    """The deviation of v from its neighbours' local velocity m against the χ²(3) quantile 1 − significance.

    The test covariance of v − m is noise_scale² Σ_v (Σ_v (n, 3, 3) the velocity covariance from the point
    covariances, or the identity) plus, isotropically, the part of the neighbours' velocity spread² about m
    that the noise does not explain — where the motion itself is locally non-uniform beyond the linear model
    a deviation of that size is normal, while an isolated wrong vector deviates from neighbours that agree —
    times 1 + ref_var, the variance of m relative to one value (:func:`local_reference`). The full Σ_v
    matters: with the depth axis 2× worse determined, a test on |v − m|² over the mean variance has several
    times its nominal false alarms.
    Returns (normalised |v − m|² (the squared Mahalanobis distance), the χ² limit).
    """
    from scipy.stats import chi2

    c = _test_covariance(cov_v, noise_scale**2, spread2)
    return mahalanobis2(v - m, c) / (1.0 + ref_var), float(chi2.isf(significance, 3))


def normalised_deviation2(v, m, cov_v, ref_var) -> np.ndarray:
    """|v − m|²_Σ / (1 + ref_var): χ²(3)-distributed for pure noise with the right velocity covariance Σ_v."""
    return mahalanobis2(v - m, np.asarray(cov_v, float)) / (1.0 + ref_var)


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


def frame_deviation(
    method, xyz, v, keys, size, min_density, min_velocity, *, linear: bool = False, return_neighbours=False
):
    """The uniformity statistics of the rows of one frame by ``method`` (see :data:`UNIFORMITY_METHODS`).

    Returns (pct, angle_deg, local speed, checked, m, spread2, ref_var): m the local velocity of each row,
    spread2 the neighbours' spread about it and ref_var the variance factor of m ("neighbours", see
    :func:`local_reference`; NaN for "grid"); ``linear``: m by the linear model (else the neighbours' median);
    with ``return_neighbours`` ("neighbours" only) also the (n, min_density) neighbour indices of
    :func:`neighbour_velocity`."""
    if method == "grid":
        if len(keys) == 0:
            e = np.empty(0)
            return e, e, e, np.empty(0, bool), np.empty((0, 3)), e, e
        uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        m = np.stack([np.bincount(inv, weights=v[:, i], minlength=len(uniq)) for i in range(3)], axis=1)
        m = (m / counts[:, None])[inv]
        nan = np.full(len(v), np.nan)
        return (*_deviation(v, m, counts[inv], min_density, min_velocity), m, nan, nan)
    m, spread2, ref_var, ok, nb = neighbour_velocity(xyz, v, min_density, size, linear=linear, return_neighbours=True)
    counts = np.where(ok, min_density, 0)
    out = (*_deviation(v, np.nan_to_num(m), counts, min_density, min_velocity, True), m, spread2, ref_var)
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
