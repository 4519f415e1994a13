"""The density check and refill of the surface tracking (thesis 7.2.1, fig. 7.6, 7.8).

The template image is cut into tessels (``tessel`` px); the tracked points are counted per tessel, and in the
tessels below the density threshold new points are imported from the latest surface measurement as new
trajectories. The threshold is a fraction of a tessel's full density at the measurement's pixel shift (table
C.2's "density threshold" 23 points of 25 for 10 px tessels at a 2 px shift: 0.92), so it keeps its meaning at
other tessel sizes and shifts. A measured point is imported only where no tracked point is nearer than half the
pixel shift (no duplicates of surface already tracked).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def tessel_counts(uv, size, tessel: int) -> np.ndarray:
    """(ty, tx) number of the points uv (n, 2) [px] (NaN rows ignored) in each tessel of an image of size (w, h)."""
    w, h = size
    tx, ty = int(np.ceil(w / tessel)), int(np.ceil(h / tessel))
    uv = np.asarray(uv, float)
    ok = np.isfinite(uv).all(axis=1)
    ix = np.clip((uv[ok, 0] // tessel).astype(int), 0, tx - 1)
    iy = np.clip((uv[ok, 1] // tessel).astype(int), 0, ty - 1)
    counts = np.zeros((ty, tx), np.int64)
    np.add.at(counts, (iy, ix), 1)
    return counts


def refill_candidates(tracked_uv, measured_uv, size, tessel: int, fraction: float, pixel_shift: float) -> np.ndarray:
    """Indices of the measured points (template image positions (m, 2)) to import: inside a tessel whose tracked
    count is below ``fraction`` of the full density (tessel / pixel_shift)², and farther than pixel_shift / 2
    from every tracked point."""
    measured_uv = np.asarray(measured_uv, float)
    if len(measured_uv) == 0:
        return np.zeros(0, np.int64)
    counts = tessel_counts(tracked_uv, size, tessel)
    full = (tessel / float(pixel_shift)) ** 2
    low = counts < fraction * full
    ok = np.isfinite(measured_uv).all(axis=1)
    ty, tx = counts.shape
    ix = np.clip((np.nan_to_num(measured_uv[:, 0]) // tessel).astype(int), 0, tx - 1)
    iy = np.clip((np.nan_to_num(measured_uv[:, 1]) // tessel).astype(int), 0, ty - 1)
    cand = ok & low[iy, ix]
    t = np.asarray(tracked_uv, float)
    t = t[np.isfinite(t).all(axis=1)]
    if cand.any() and len(t):
        d, _ = cKDTree(t).query(measured_uv[cand], k=1)
        keep = d > 0.5 * pixel_shift
        idx = np.nonzero(cand)[0]
        cand[idx[~keep]] = False
    return np.nonzero(cand)[0]


__all__ = ["tessel_counts", "refill_candidates"]
