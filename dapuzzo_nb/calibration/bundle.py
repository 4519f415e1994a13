"""Self-calibrating bundle adjustment (thesis ch. 3 / 8.1.1; Brown 1971, Fraser 1997; anchors.md §2).

Unknowns: per camera exterior orientation (X0 Y0 Z0 [mm], small rotation increments [rad] about the
object axes) and the switchable interior orientation c, xh, yh [mm], k1 k2 k3, p1 p2, sc, sh (the
camera model's units); object points (in a target frame) where they are not control; per-frame rigid
poses of a moved target (ChArUco board, moved field). Observations: image coordinates [px] (a priori
σ = 1 px, so σ̂0 is in px), and optional point-to-point distances (reference bar) with their σ [mm].

Gauss–Newton with Levenberg–Marquardt damping on the normal equations (scipy.sparse Jacobian);
Jacobians: analytic for object points and poses (``project_point_jac``), central differences of the
packed camera vector for the camera parameters (all in one numba kernel). Blunders: data snooping on
the normalized residuals, iterated. Covariance Qxx = N⁻¹, σ of each parameter = σ̂0 √q_jj.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numba import njit

from dapuzzo_nb.camera import Camera
from dapuzzo_nb.camera import kernels as K
from dapuzzo_nb.errors import InputError

EXTERIOR = ("X0", "Y0", "Z0", "rx", "ry", "rz")
INTERIOR = ("c", "xh", "yh", "k1", "k2", "k3", "p1", "p2", "sc", "sh")
CAMERA_PARAMS = EXTERIOR + INTERIOR
_PACK_INDEX = {
    "c": K.P_C,
    "xh": K.P_XH,
    "yh": K.P_YH,
    "k1": K.P_K1,
    "k2": K.P_K2,
    "k3": K.P_K3,
    "p1": K.P_P1,
    "p2": K.P_P2,
    "sc": K.P_SC,
    "sh": K.P_SH,
}
FIELD = {
    "c": "c_mm",
    "xh": "xh_mm",
    "yh": "yh_mm",
    "k1": "k1",
    "k2": "k2",
    "k3": "k3",
    "p1": "p1",
    "p2": "p2",
    "sc": "sc",
    "sh": "sh",
}
DEFAULT_FREE = ("c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh")


def rodrigues(v) -> np.ndarray:
    """Rotation matrix of the rotation vector v [rad] (axis · angle)."""
    v = np.asarray(v, float)
    th = float(np.linalg.norm(v))
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


@dataclass(frozen=True)
class BundleProblem:
    """Everything the adjustment needs, as plain arrays.

    obs_cam, obs_pose (−1: the point is in object coordinates), obs_point: (n,) int; obs_uv (n, 2) [px].
    points_mm (m, 3): coordinates in the frame of their pose (approximations where free).
    point_fixed (m,) bool: control points. poses_R (p, 3, 3), poses_t (p, 3) [mm]: target → object;
    pose_fixed (p,) bool. free: interior parameter names estimated (all cameras).
    camera_fixed (ncam,) bool: exterior orientation held (minimal datum of the bar method).
    distances: (d, 2) int point indices (object coordinates), distance_mm (d,), distance_sigma_mm.
    """

    cameras: tuple
    obs_cam: np.ndarray
    obs_pose: np.ndarray
    obs_point: np.ndarray
    obs_uv: np.ndarray
    points_mm: np.ndarray
    point_fixed: np.ndarray
    poses_R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    poses_t: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pose_fixed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    free: tuple = DEFAULT_FREE
    camera_fixed: np.ndarray | None = None
    distances: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    distance_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distance_sigma_mm: float = 0.01


@dataclass(frozen=True)
class BundleResult:
    """Adjusted cameras, points, poses; σ̂0 [px]; covariance (Qxx·σ̂0²) of the camera parameters."""

    cameras: list
    points_mm: np.ndarray
    poses_R: np.ndarray
    poses_t: np.ndarray
    sigma0_px: float
    redundancy: int
    residuals_px: np.ndarray  # (n, 2) predicted − observed (NaN where rejected)
    used: np.ndarray  # (n,) bool, False = rejected by data snooping
    camera_columns: dict  # (camera index, param name) -> column of the covariance
    point_columns: np.ndarray  # (m, 3) column or −1
    covariance: np.ndarray  # σ̂0² Qxx of all unknowns
    iterations: int
    converged: bool
    rank_deficient: bool
    distance_residuals_mm: np.ndarray


@njit(cache=True, nogil=True, fastmath=False)
def _obs_kernel(cams, pert, steps, poseR, poset, pts, oc, op, oi, uv, res, jc, jp, jpo, ok):
    n = oc.shape[0]
    for i in range(n):
        c = oc[i]
        p = op[i]
        q = oi[i]
        if p >= 0:
            vx = poseR[p, 0, 0] * pts[q, 0] + poseR[p, 0, 1] * pts[q, 1] + poseR[p, 0, 2] * pts[q, 2]
            vy = poseR[p, 1, 0] * pts[q, 0] + poseR[p, 1, 1] * pts[q, 1] + poseR[p, 1, 2] * pts[q, 2]
            vz = poseR[p, 2, 0] * pts[q, 0] + poseR[p, 2, 1] * pts[q, 1] + poseR[p, 2, 2] * pts[q, 2]
            X = vx + poset[p, 0]
            Y = vy + poset[p, 1]
            Z = vz + poset[p, 2]
        else:
            vx = pts[q, 0]
            vy = pts[q, 1]
            vz = pts[q, 2]
            X = vx
            Y = vy
            Z = vz
        r = K.project_point_jac(cams[c], X, Y, Z)
        if np.isnan(r[0]):
            ok[i] = False
            continue
        ok[i] = True
        res[i, 0] = r[0] - uv[i, 0]
        res[i, 1] = r[1] - uv[i, 1]
        J = np.empty((2, 3))
        J[0, 0], J[0, 1], J[0, 2] = r[2], r[3], r[4]
        J[1, 0], J[1, 1], J[1, 2] = r[5], r[6], r[7]
        for k in range(pert.shape[1]):
            up, vp = K.project_point(pert[c, k, 0], X, Y, Z)
            um, vm = K.project_point(pert[c, k, 1], X, Y, Z)
            jc[i, 0, k] = (up - um) / (2.0 * steps[c, k])
            jc[i, 1, k] = (vp - vm) / (2.0 * steps[c, k])
        for a in range(2):
            if p >= 0:
                for b in range(3):
                    jp[i, a, b] = J[a, 0] * poseR[p, 0, b] + J[a, 1] * poseR[p, 1, b] + J[a, 2] * poseR[p, 2, b]
                # translation
                jpo[i, a, 0] = J[a, 0]
                jpo[i, a, 1] = J[a, 1]
                jpo[i, a, 2] = J[a, 2]
                # rotation increment θ: dX = θ × v = −[v]× θ
                jpo[i, a, 3] = -J[a, 1] * vz + J[a, 2] * vy
                jpo[i, a, 4] = J[a, 0] * vz - J[a, 2] * vx
                jpo[i, a, 5] = -J[a, 0] * vy + J[a, 1] * vx
            else:
                for b in range(3):
                    jp[i, a, b] = J[a, b]
                for b in range(6):
                    jpo[i, a, b] = 0.0


def _steps(cam: Camera) -> np.ndarray:
    """Central-difference steps per camera parameter (≈ 1e-4 mm image displacement at the corner)."""
    w, h = cam.size
    r = 0.5 * np.hypot(w * cam.pixel_mm[0], h * cam.pixel_mm[1])
    d = 1e-4
    return np.array(
        [1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6, d, d, d, d / r**3, d / r**5, d / r**7, d / r**2, d / r**2, d / r, d / r]
    )


def _perturbed(cam: Camera, steps: np.ndarray) -> np.ndarray:
    base = np.array(cam.packed())
    out = np.empty((16, 2, K.N_PACKED))
    for k, name in enumerate(CAMERA_PARAMS):
        for s, sign in enumerate((1.0, -1.0)):
            p = base.copy()
            h = sign * steps[k]
            if k < 3:
                p[K.P_X0 + k] += h
            elif k < 6:
                v = np.zeros(3)
                v[k - 3] = h
                p[K.P_R : K.P_R + 9] = (rodrigues(v) @ cam.rotation).ravel()
            else:
                p[_PACK_INDEX[name]] += h
            out[k, s] = p
    return out


def _apply_camera(cam: Camera, d: np.ndarray) -> Camera:
    kw = {FIELD[name]: getattr(cam, FIELD[name]) + d[6 + j] for j, name in enumerate(INTERIOR) if d[6 + j] != 0.0}
    return cam.replace(
        projection_centre_mm=cam.projection_centre_mm + d[:3], rotation=rodrigues(d[3:6]) @ cam.rotation, **kw
    )


def _check(problem: BundleProblem):
    n = len(problem.obs_cam)
    if n == 0:
        raise InputError("bundle adjustment: no image observations")
    for name in problem.free:
        if name not in INTERIOR:
            raise InputError(f"unknown interior parameter {name!r}; choose from {', '.join(INTERIOR)}")
    if not np.isfinite(problem.obs_uv).all():
        raise InputError("bundle adjustment: non-finite image coordinates")


def adjust(
    problem: BundleProblem,
    *,
    max_iter: int = 100,
    snooping: bool = True,
    snoop_threshold: float = 4.5,
    max_snoop_rounds: int = 6,
) -> BundleResult:
    """Run the self-calibrating bundle adjustment; data snooping rejects observations whose
    normalized residual |v|/σ̂0 exceeds ``snoop_threshold`` (2-D, iterated)."""
    _check(problem)
    used = np.ones(len(problem.obs_cam), bool)
    res = None
    for _ in range(max_snoop_rounds + 1):
        res = _adjust_once(problem, used, max_iter)
        if not snooping:
            break
        v = res.residuals_px
        norm = np.hypot(v[:, 0], v[:, 1]) / max(res.sigma0_px, 1e-12)
        bad = used & (norm > snoop_threshold)
        if not bad.any():
            break
        # reject the worst in a batch (at most 5 % of the remaining observations per round)
        order = np.argsort(-np.where(bad, norm, -1))
        k = max(1, min(int(bad.sum()), int(0.05 * used.sum())))
        used = used.copy()
        used[order[:k]] = False
        problem = _with_initial(problem, res)
    return res


def _with_initial(problem: BundleProblem, res: BundleResult) -> BundleProblem:
    from dataclasses import replace

    return replace(
        problem, cameras=tuple(res.cameras), points_mm=res.points_mm, poses_R=res.poses_R, poses_t=res.poses_t
    )


def _adjust_once(problem: BundleProblem, used: np.ndarray, max_iter: int) -> BundleResult:
    cams = list(problem.cameras)
    nc = len(cams)
    oc = np.ascontiguousarray(problem.obs_cam, np.int64)
    op = np.ascontiguousarray(problem.obs_pose, np.int64)
    oi = np.ascontiguousarray(problem.obs_point, np.int64)
    uv = np.ascontiguousarray(problem.obs_uv, float)
    pts = np.array(problem.points_mm, float)
    poseR = np.array(problem.poses_R, float).reshape(-1, 3, 3)
    poset = np.array(problem.poses_t, float).reshape(-1, 3)
    npose = len(poset)
    if npose == 0:
        poseR = np.zeros((1, 3, 3))
        poset = np.zeros((1, 3))
    cam_fixed = np.zeros(nc, bool) if problem.camera_fixed is None else np.asarray(problem.camera_fixed, bool)
    # unknown columns
    col = 0
    cam_col = -np.ones((nc, 16), np.int64)
    cam_seen = np.bincount(oc[used], minlength=nc) > 0
    free_set = set(problem.free)
    for c in range(nc):
        if not cam_seen[c]:
            continue
        for k, name in enumerate(CAMERA_PARAMS):
            if (k < 6 and not cam_fixed[c]) or (k >= 6 and name in free_set):
                cam_col[c, k] = col
                col += 1
    m = len(pts)
    pt_seen = np.bincount(oi[used], minlength=m)
    pt_col = -np.ones((m, 3), np.int64)
    for j in range(m):
        if not problem.point_fixed[j] and pt_seen[j] >= 2:
            pt_col[j] = np.arange(col, col + 3)
            col += 3
    pose_col = -np.ones((max(npose, 1), 6), np.int64)
    pose_seen = np.bincount(op[used & (op >= 0)], minlength=max(npose, 1)) > 0
    for p in range(npose):
        if not problem.pose_fixed[p] and pose_seen[p]:
            pose_col[p] = np.arange(col, col + 6)
            col += 6
    nun = col
    # observations of free points without enough rays are unusable
    usable = used.copy()
    free_pt = ~np.asarray(problem.point_fixed, bool)
    usable &= ~(free_pt[oi] & (pt_col[oi, 0] < 0))
    dist = np.asarray(problem.distances, np.int64).reshape(-1, 2)
    dist_ok = (pt_col[dist[:, 0], 0] >= 0) & (pt_col[dist[:, 1], 0] >= 0) if len(dist) else np.zeros(0, bool)
    if len(dist) and (op[np.isin(oi, dist.ravel())] >= 0).any():
        raise InputError("distance observations need points in object coordinates (no pose)")
    n_img = int(usable.sum())
    n_obs = 2 * n_img + int(dist_ok.sum())
    redundancy = n_obs - nun
    if redundancy <= 0:
        raise InputError(f"bundle adjustment: {n_obs} observations for {nun} unknowns; too few targets measured")
    steps = np.array([_steps(c) for c in cams])
    lam = 1e-3
    n = len(oc)
    converged = False
    it = 0

    def evaluate(cams_, pts_, poseR_, poset_):
        packed = np.array([c.packed() for c in cams_])
        pert = np.array([_perturbed(c, s) for c, s in zip(cams_, steps)])
        r = np.zeros((n, 2))
        jc = np.zeros((n, 2, 16))
        jp = np.zeros((n, 2, 3))
        jpo = np.zeros((n, 2, 6))
        ok = np.zeros(n, bool)
        _obs_kernel(packed, pert, steps, poseR_, poset_, pts_, oc, op, oi, uv, r, jc, jp, jpo, ok)
        return r, jc, jp, jpo, ok

    def dist_terms(pts_):
        if not dist_ok.any():
            return np.zeros(0), np.zeros((0, 3))
        d = dist[dist_ok]
        diff = pts_[d[:, 0]] - pts_[d[:, 1]]
        L = np.linalg.norm(diff, axis=1)
        e = diff / L[:, None]
        return (L - np.asarray(problem.distance_mm)[dist_ok]) / problem.distance_sigma_mm, e / problem.distance_sigma_mm

    def build(r, jc, jp, jpo, ok, pts_):
        sel = np.flatnonzero(usable & ok)
        rows, cols, vals = [], [], []
        for a in range(2):
            rr = 2 * np.arange(len(sel)) + a
            for k in range(16):
                cc = cam_col[oc[sel], k]
                mk = cc >= 0
                rows.append(rr[mk])
                cols.append(cc[mk])
                vals.append(jc[sel[mk], a, k])
            for b in range(3):
                cc = pt_col[oi[sel], b]
                mk = cc >= 0
                rows.append(rr[mk])
                cols.append(cc[mk])
                vals.append(jp[sel[mk], a, b])
            pz = np.where(op[sel] >= 0, op[sel], 0)
            for b in range(6):
                cc = np.where(op[sel] >= 0, pose_col[pz, b], -1)
                mk = cc >= 0
                rows.append(rr[mk])
                cols.append(cc[mk])
                vals.append(jpo[sel[mk], a, b])
        rvec = [r[sel].ravel()]
        dr, de = dist_terms(pts_)
        if len(dr):
            base = 2 * len(sel)
            d = dist[dist_ok]
            for b in range(3):
                rows += [base + np.arange(len(dr)), base + np.arange(len(dr))]
                cols += [pt_col[d[:, 0], b], pt_col[d[:, 1], b]]
                vals += [de[:, b], -de[:, b]]
            rvec.append(dr)
        rvec = np.concatenate(rvec)
        J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(rvec), nun))
        return J, rvec, sel

    def step_state(d, cams_, pts_, poseR_, poset_):
        new_cams = []
        for c in range(nc):
            dc = np.zeros(16)
            mk = cam_col[c] >= 0
            dc[mk] = d[cam_col[c, mk]]
            new_cams.append(_apply_camera(cams_[c], dc) if mk.any() else cams_[c])
        pts2 = pts_.copy()
        mk = pt_col[:, 0] >= 0
        pts2[mk] += d[pt_col[mk]]
        R2 = poseR_.copy()
        t2 = poset_.copy()
        for p in range(npose):
            if pose_col[p, 0] >= 0:
                dp = d[pose_col[p]]
                t2[p] += dp[:3]
                R2[p] = rodrigues(dp[3:]) @ R2[p]
                # translation increment is applied after the rotation about the object origin
        return new_cams, pts2, R2, t2

    r, jc, jp, jpo, ok = evaluate(cams, pts, poseR, poset)
    J, rv, sel = build(r, jc, jp, jpo, ok, pts)
    cost = float(rv @ rv)
    for it_ in range(1, max_iter + 1):
        it = it_
        N = (J.T @ J).toarray()
        g = J.T @ rv
        dg = np.sqrt(np.maximum(np.diag(N), 1e-300))
        Ns = N / dg[:, None] / dg[None, :]
        gs = g / dg
        accepted = False
        for _ in range(12):
            try:
                y = sla.solve(Ns + lam * np.eye(nun), -gs, assume_a="pos", check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                lam *= 10
                continue
            d = y / dg
            if not np.isfinite(d).all():
                lam *= 10
                continue
            try:
                c2, p2, R2, t2 = step_state(d, cams, pts, poseR, poset)
                r2, jc2, jp2, jpo2, ok2 = evaluate(c2, p2, R2, t2)
            except ValueError:
                lam *= 10
                continue
            if (ok2 | ~usable).all() or (ok2[sel]).all():
                J2, rv2, sel2 = build(r2, jc2, jp2, jpo2, ok2, p2)
                cost2 = float(rv2 @ rv2)
                if cost2 <= cost and len(sel2) == len(sel):
                    accepted = True
                    break
            lam *= 10
        if not accepted:
            converged = True  # no further decrease possible
            break
        rel = (cost - cost2) / max(cost, 1e-300)
        cams, pts, poseR, poset = c2, p2, R2, t2
        r, jc, jp, jpo, ok = r2, jc2, jp2, jpo2, ok2
        J, rv, sel, cost = J2, rv2, sel2, cost2
        lam = max(lam / 10, 1e-9)
        if rel < 1e-12 or np.max(np.abs(y)) < 1e-9:
            converged = True
            break
    N = (J.T @ J).toarray()
    dg = np.sqrt(np.maximum(np.diag(N), 1e-300))
    Ns = N / dg[:, None] / dg[None, :]
    ev = sla.eigvalsh(Ns, check_finite=False)
    cond = ev[-1] / ev[0] if ev[0] > 0 else np.inf
    rank_def = not np.isfinite(cond) or cond > 1e13
    if rank_def:
        Qs = sla.pinvh(Ns, rtol=1e-13)
    else:
        Qs = sla.cho_solve(sla.cho_factor(Ns, check_finite=False), np.eye(nun), check_finite=False)
    Q = Qs / dg[:, None] / dg[None, :]
    sigma0 = float(np.sqrt(cost / redundancy))
    resid = np.full((n, 2), np.nan)
    resid[sel] = r[sel]
    camera_columns = {
        (c, CAMERA_PARAMS[k]): int(cam_col[c, k]) for c in range(nc) for k in range(16) if cam_col[c, k] >= 0
    }
    dres = dist_terms(pts)[0] * problem.distance_sigma_mm
    used_out = np.zeros(n, bool)
    used_out[sel] = True
    return BundleResult(
        cams,
        pts,
        poseR[:npose],
        poset[:npose],
        sigma0,
        int(redundancy),
        resid,
        used_out,
        camera_columns,
        pt_col,
        Q * sigma0**2,
        it,
        converged,
        bool(rank_def),
        dres,
    )
