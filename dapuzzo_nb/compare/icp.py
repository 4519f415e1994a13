"""Rigid alignment of reference data (CMM profiles) to a measured point cloud (thesis §6.3.1).

Iterative closest point (Besl & McKay 1992) in its point-to-plane form (Chen & Medioni 1992):
each reference point p is paired with its closest measured point q and the cloud normal n there;
the rigid motion minimising Σ w (n·(R p + t − q))² is solved linearised (small rotation), applied
exactly (Rodrigues) and iterated. Robust: correspondences beyond the cloud's footprint are dropped,
the worst ``1 − trim`` share of residuals is trimmed and the rest get Tukey biweights with a
MAD-based scale. Start: a given 4×4 transform, or centroid + principal axes (the four proper sign
choices are tried and the best kept). Works for data sets of different structure and density with
no common points (profiles vs a dense cloud).

Also: :func:`detect_unit_mismatch` (reference in m/cm/in instead of mm) and, in :func:`align`, the
reflection check (the reference mirrored fits much better than every rotation: a mirrored axis).
All lengths in mm, the transform maps reference coordinates into the cloud's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from dapuzzo_nb.compare.distances import as_points, cloud_spacing_mm, estimate_normals, point_distances
from dapuzzo_nb.errors import InputError

UNIT_SCALE_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "um": 1e-3}


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`icp_point_to_plane`.

    ``transform`` (4×4) maps reference [mm] → cloud frame [mm]. ``rms_mm`` / ``mean_abs_mm``: the
    point-to-plane residuals of the inliers after the last iteration (the thesis's "average error
    of the alignment" is a mean absolute residual, 0.19 mm). ``inlier`` marks the reference points
    used in the last iteration; ``last_rotation_deg`` / ``last_translation_mm`` the size of the last
    update (convergence measure).
    """

    transform: np.ndarray
    rms_mm: float
    mean_abs_mm: float
    n_inliers: int
    n_points: int
    iterations: int
    converged: bool
    last_rotation_deg: float
    last_translation_mm: float
    inlier: np.ndarray
    residual_mm: np.ndarray


def apply_transform(transform, xyz) -> np.ndarray:
    """Apply a 4×4 rigid transform to (n, 3) points [mm]."""
    T = check_transform(transform, "transform")
    pts = np.asarray(xyz, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def check_transform(transform, name: str = "initial_transform", proper: bool = True) -> np.ndarray:
    """Validate a 4×4 rigid transform (orthonormal rotation, last row 0 0 0 1)."""
    try:
        T = np.asarray(transform, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not a numeric 4x4 matrix") from None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"{name}: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError(f"{name}: the upper-left 3x3 block must be a rotation and the last row 0 0 0 1")
    if proper and np.linalg.det(R) < 0:
        raise InputError(f"{name}: the 3x3 block is a reflection (det = -1), not a rotation")
    return T


def rotation_angle_deg(R) -> float:
    """Angle of a rotation matrix [deg]."""
    c = (np.trace(np.asarray(R)[:3, :3]) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _rodrigues(w) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-300:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)


@njit(cache=True, nogil=True, fastmath=False)
def _normal_equations(src, tgt, nrm, w, centre):
    """6×6 normal equations of the linearised point-to-plane problem (rotation about ``centre``)."""
    A = np.zeros((6, 6))
    b = np.zeros(6)
    row = np.empty(6)
    for i in range(src.shape[0]):
        wi = w[i]
        if wi <= 0.0:
            continue
        px = src[i, 0] - centre[0]
        py = src[i, 1] - centre[1]
        pz = src[i, 2] - centre[2]
        nx = nrm[i, 0]
        ny = nrm[i, 1]
        nz = nrm[i, 2]
        row[0] = py * nz - pz * ny
        row[1] = pz * nx - px * nz
        row[2] = px * ny - py * nx
        row[3] = nx
        row[4] = ny
        row[5] = nz
        r = (src[i, 0] - tgt[i, 0]) * nx + (src[i, 1] - tgt[i, 1]) * ny + (src[i, 2] - tgt[i, 2]) * nz
        for a in range(6):
            b[a] -= wi * row[a] * r
            for c in range(a, 6):
                A[a, c] += wi * row[a] * row[c]
    for a in range(6):
        for c in range(a):
            A[a, c] = A[c, a]
    return A, b


def _robust_weights(r: np.ndarray, valid: np.ndarray, trim: float, tukey_c: float) -> np.ndarray:
    w = np.zeros_like(r)
    idx = np.flatnonzero(valid)
    if len(idx) == 0:
        return w
    a = np.abs(r[idx])
    keep = idx
    if trim < 1.0:
        n_keep = max(6, int(math.ceil(trim * len(idx))))
        if n_keep < len(idx):
            keep = idx[np.argpartition(a, n_keep - 1)[:n_keep]]
    ak = np.abs(r[keep])
    scale = 1.4826 * float(np.median(ak))
    if tukey_c > 0 and scale > 0:
        u = ak / (tukey_c * scale)
        w[keep] = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    else:
        w[keep] = 1.0
    return w


def icp_point_to_plane(
    reference_xyz,
    cloud_xyz,
    *,
    initial_transform=None,
    cloud_normals=None,
    trim: float = 0.9,
    tukey_c: float = 4.685,
    max_iterations: int = 100,
    tol_rotation_deg: float = 1e-4,
    tol_translation_mm: float = 1e-4,
    max_pair_distance_mm: float | None = None,
    edge_factor: float = 2.0,
    surface: str = "quadric",
    k: int = 20,
    tree: cKDTree | None = None,
    callback=None,
) -> Alignment:
    """Point-to-plane ICP of reference points onto a measured cloud (thesis §6.3.1).

    Pairs whose lateral offset from the closest measured point exceeds ``edge_factor`` × the cloud
    spacing lie outside the cloud's footprint and are ignored; so are pairs farther than
    ``max_pair_distance_mm`` (default: none). ``surface`` is the local surface each reference
    point is paired with: ``"point"`` (tangent plane at the closest point, the classic form),
    ``"3nn"`` (plane through the three closest points) or ``"plane"`` (least-squares plane of the
    ``k`` closest points) or ``"quadric"`` (least-squares quadric of the ``k`` closest points: no
    curvature bias on exact data, averages cloud noise; the default). Stops when the last update is below
    ``tol_rotation_deg`` and ``tol_translation_mm`` (converged) or after ``max_iterations``.
    callback(fraction): called after each iteration with iterations / max_iterations.
    """
    ref = as_points(reference_xyz, "reference", min_points=6)
    pts = as_points(cloud_xyz, "cloud", min_points=6)
    if not 0.2 <= trim <= 1.0:
        raise InputError(f"trim: share of correspondences kept must be in [0.2, 1], got {trim}")
    T = np.eye(4) if initial_transform is None else check_transform(initial_transform).copy()
    tree = tree if tree is not None else cKDTree(pts)
    nrm = estimate_normals(pts, tree=tree) if cloud_normals is None else as_points(cloud_normals, "cloud_normals")
    if len(nrm) != len(pts):
        raise InputError(f"cloud_normals: expected {len(pts)} rows, got {len(nrm)}")
    spacing = cloud_spacing_mm(pts, tree=tree)
    lat_max = edge_factor * max(spacing, 1e-12)
    converged = False
    drot = dtra = float("inf")
    it = 0
    r = np.zeros(len(ref))
    w = np.zeros(len(ref))
    if surface not in ("point", "3nn", "plane", "quadric"):
        raise InputError(f"surface: expected 'point', '3nn', 'plane' or 'quadric', got {surface!r}")

    def pairs(T):
        src = ref @ T[:3, :3].T + T[:3, 3]
        if surface == "point":
            dist, j = tree.query(src)
            tgt, n = pts[j], nrm[j]
            r = np.einsum("ij,ij->i", src - tgt, n)
            valid = np.sqrt(np.maximum(dist * dist - r * r, 0.0)) <= lat_max
        else:
            pdist = point_distances(
                src, pts, method=surface, k=k, normals=nrm, edge_factor=edge_factor, spacing_mm=spacing, tree=tree
            )
            valid = pdist.ok
            tgt = np.where(valid[:, None], pdist.foot_mm, src)
            n = np.where(valid[:, None], pdist.normal, 0.0)
            r = np.where(valid, -pdist.distance_mm, 0.0)
        if max_pair_distance_mm is not None:
            valid &= np.abs(r) <= max_pair_distance_mm
        return src, np.ascontiguousarray(tgt), np.ascontiguousarray(n), r, valid

    for _ in range(int(max_iterations)):
        it += 1
        src, tgt, n, r, valid = pairs(T)
        if np.count_nonzero(valid) < 6:
            raise InputError(
                f"alignment: only {int(np.count_nonzero(valid))} reference points overlap the cloud "
                "(need >= 6); check the initial transform, units and that both data sets show the same part"
            )
        w = _robust_weights(r, valid, trim, tukey_c)
        centre = (src * w[:, None]).sum(axis=0) / max(w.sum(), 1e-300)
        A, b = _normal_equations(src, tgt, n, w, centre)
        try:
            x = np.linalg.solve(A + 1e-12 * np.trace(A) * np.eye(6), b)
        except np.linalg.LinAlgError:
            raise InputError("alignment: the overlap does not constrain all six degrees of freedom") from None
        dR = _rodrigues(x[:3])
        dT = np.eye(4)
        dT[:3, :3] = dR
        dT[:3, 3] = centre - dR @ centre + x[3:]
        T = dT @ T
        drot = math.degrees(float(np.linalg.norm(x[:3])))
        dtra = float(np.linalg.norm(dT[:3, 3]))
        if callback is not None:
            callback(it / max(1, int(max_iterations)))
        if drot < tol_rotation_deg and dtra < tol_translation_mm:
            converged = True
            break
    # final residuals with the final transform
    _, _, _, r, valid = pairs(T)
    w = _robust_weights(r, valid, trim, tukey_c)
    inl = w > 0
    ri = r[inl]
    return Alignment(
        transform=T,
        rms_mm=float(np.sqrt(np.mean(ri * ri))) if len(ri) else float("nan"),
        mean_abs_mm=float(np.mean(np.abs(ri))) if len(ri) else float("nan"),
        n_inliers=int(inl.sum()),
        n_points=len(ref),
        iterations=it,
        converged=converged,
        last_rotation_deg=drot,
        last_translation_mm=dtra,
        inlier=inl,
        residual_mm=r,
    )


def principal_axes(xyz) -> tuple[np.ndarray, np.ndarray]:
    """Centroid [mm] and principal axes (rows, decreasing variance, right-handed) of ``xyz``."""
    pts = as_points(xyz, "points", min_points=3)
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    if np.linalg.det(vt) < 0:
        vt[2] *= -1
    return c, vt


def _signed_permutations(improper: bool) -> list[np.ndarray]:
    """The 24 rotations (or 24 reflections) that map coordinate axes onto signed coordinate axes."""
    out = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for s0 in (1, -1):
            for s1 in (1, -1):
                for s2 in (1, -1):
                    M = np.zeros((3, 3))
                    M[0, perm[0]] = s0
                    M[1, perm[1]] = s1
                    M[2, perm[2]] = s2
                    if (np.linalg.det(M) < 0) == improper:
                        out.append(M)
    return out


def _pca_candidates(ref, pts, improper: bool) -> list[np.ndarray]:
    """Start transforms mapping the reference's principal axes onto the cloud's, for every signed
    permutation (partial overlap can reorder the axes), centroids matched."""
    cr, Ar = principal_axes(ref)
    cc, Ac = principal_axes(pts)
    out = []
    for M in _signed_permutations(improper):
        R = Ac.T @ M @ Ar
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = cc - R @ cr
        out.append(T)
    return out


def _quick_fit(ref, pts, T0, tree, bound, n_iter, improper=False):
    """Trimmed point-to-point ICP (Besl & McKay 1992; Horn/Kabsch step) with a proper or improper
    orthogonal map; returns (T, trimmed RMS of the closest-point distances [mm])."""
    T = T0.copy()
    for _ in range(n_iter + 1):
        src = ref @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(src, distance_upper_bound=bound)
        ok = np.isfinite(d)
        if ok.sum() < 6:
            return T, float("inf")
        dk = d[ok]
        cut = np.partition(dk, int(0.8 * (len(dk) - 1)))[int(0.8 * (len(dk) - 1))]
        keep = np.flatnonzero(ok)[dk <= cut]
        # unmatched points count as far: penalise starts that leave the reference off the cloud
        rms = float(
            np.sqrt(np.mean(np.minimum(d, bound)[np.argsort(np.minimum(d, bound))[: max(6, int(0.8 * len(d)))]] ** 2))
        )
        if _ == n_iter:
            return T, rms
        a, b = src[keep], pts[j[keep]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        U, _s, Vt = np.linalg.svd((a - ca).T @ (b - cb))
        D = np.eye(3)
        if (np.linalg.det(Vt.T @ U.T) < 0) != improper:
            D[2, 2] = -1
        R = Vt.T @ D @ U.T
        dT = np.eye(4)
        dT[:3, :3] = R
        dT[:3, 3] = cb - R @ ca
        T = dT @ T
    return T, float("inf")  # pragma: no cover


def _best_start(sub, pts_sub, tree, bound, improper=False):
    fits = [_quick_fit(sub, pts_sub, T0, tree, bound, 12, improper) for T0 in _pca_candidates(sub, pts_sub, improper)]
    fits.sort(key=lambda f: f[1])
    fits = [_quick_fit(sub, pts_sub, T, tree, bound, 40, improper) for T, _ in fits[:4]]
    return min(fits, key=lambda f: f[1])


def coarse_alignment(
    reference_xyz,
    cloud_xyz,
    *,
    max_points: int = 500,
    max_cloud_points: int = 5000,
    seed: int = 0,
    improper: bool = False,
) -> np.ndarray:
    """Start transform from centroids + principal axes: the 24 signed axis permutations are each
    refined by a short trimmed point-to-point ICP on subsamples, the four best longer, the best kept.
    ``improper=True`` searches reflections instead (used to diagnose a mirrored reference)."""
    ref = as_points(reference_xyz, "reference", min_points=6)
    pts = as_points(cloud_xyz, "cloud", min_points=6)
    rng = np.random.default_rng(seed)
    sub = ref if len(ref) <= max_points else ref[rng.choice(len(ref), max_points, replace=False)]
    psub = pts if len(pts) <= max_cloud_points else pts[rng.choice(len(pts), max_cloud_points, replace=False)]
    tree = cKDTree(psub)
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    T, _ = _best_start(sub, psub, tree, 0.25 * extent, improper=improper)
    return T


def align(
    reference_xyz,
    cloud_xyz,
    *,
    initial_transform=None,
    check_reflection: bool = True,
    reflection_ratio: float = 2.0,
    callback=None,
    **icp_options,
) -> Alignment:
    """Coarse start (or ``initial_transform``) + :func:`icp_point_to_plane` (thesis §6.3.1).

    Without an initial transform and with ``check_reflection``, the reference mirrored in x is
    aligned too; if it fits ``reflection_ratio``× better (mean absolute residual) the reference has
    a mirrored axis (left- vs right-handed coordinates) and InputError says so.
    callback(stage, fraction): progress, stage "coarse start", "icp" or "reflection check", fraction in 0..1.
    """
    ref = as_points(reference_xyz, "reference", min_points=6)
    pts = as_points(cloud_xyz, "cloud", min_points=6)
    tree = icp_options.pop("tree", None) or cKDTree(pts)
    if icp_options.get("cloud_normals") is None:
        icp_options["cloud_normals"] = estimate_normals(pts, tree=tree)

    def report(stage):
        return None if callback is None else (lambda f: callback(stage, f))

    if initial_transform is not None:
        return icp_point_to_plane(
            ref, pts, initial_transform=initial_transform, tree=tree, callback=report("icp"), **icp_options
        )
    start = coarse_alignment(ref, pts)
    if callback is not None:
        callback("coarse start", 1.0)
    proper = icp_point_to_plane(ref, pts, initial_transform=start, tree=tree, callback=report("icp"), **icp_options)
    if check_reflection:
        mirrored = ref * np.array([-1.0, 1.0, 1.0])
        try:
            imp = icp_point_to_plane(
                mirrored,
                pts,
                initial_transform=coarse_alignment(mirrored, pts),
                tree=tree,
                callback=report("reflection check"),
                **icp_options,
            )
        except InputError:
            imp = None
        if (
            imp is not None
            and imp.n_inliers >= 0.5 * proper.n_inliers
            and imp.mean_abs_mm * reflection_ratio < proper.mean_abs_mm
        ):
            raise InputError(
                f"reference: looks mirrored (one axis flipped): the best rotation leaves a mean residual of "
                f"{proper.mean_abs_mm:.3g} mm, the reference mirrored in x fits with {imp.mean_abs_mm:.3g} mm; "
                "check the sign of one reference axis (left- vs right-handed coordinates), or, where the cloud covers "
                "only a part of the reference (a mirrored part then fits the other side of a symmetric surface), give "
                "a start transform"
            )
    return proper


def detect_unit_mismatch(reference_xyz, cloud_xyz, *, tolerance: float = 7.0) -> str | None:
    """Compare the extents (bounding-box diagonals) of reference and cloud; return a message naming
    the likely unit of the reference when they differ by more than ``tolerance``×, else None."""
    ref = as_points(reference_xyz, "reference", min_points=2)
    pts = as_points(cloud_xyz, "cloud", min_points=2)
    dr = float(np.linalg.norm(ref.max(axis=0) - ref.min(axis=0)))
    dc = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    if dr <= 0 or dc <= 0:
        return "reference or cloud has zero extent"
    ratio = dc / dr
    if 1.0 / tolerance <= ratio <= tolerance:
        return None
    guess = min(UNIT_SCALE_TO_MM, key=lambda u: abs(math.log(ratio / UNIT_SCALE_TO_MM[u])))
    return (
        f"reference extent {dr:.4g} vs cloud extent {dc:.4g} (ratio {ratio:.4g}): the reference seems to be "
        f"in '{guess}' rather than mm; give the reference unit explicitly (--reference-unit {guess})"
    )
