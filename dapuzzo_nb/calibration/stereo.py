"""Stereo quantities of a calibrated rig, camera pair by camera pair, with their precision.

For every pair (a, b) of adjusted cameras: the baseline length |C_b − C_a| [mm] and the relative
orientation in OpenCV's ``stereoCalibrate`` convention (R, T: camera-a frame → camera-b frame,
x right, y down, z forward; T [mm] in camera b), their σ from the covariance of the bundle
(σ̂0² Qxx, first-order propagation through a numerical Jacobian of the exterior orientations of both
cameras, cross-covariances included), and the epipolar error of the target points seen by both
cameras in the same frame: the distance [px] of each point from the epipolar line of its partner,
both directions, in the ideal (distortion-free) images of the adjusted cameras.

:func:`pose_jackknife` is the empirical counterpart of those σ for targets moved through several
poses: the adjustment repeated without each pose in turn (warm-started from the full solution, same
accepted observations), σ_J² = (n − 1)/n · Σ (q_i − q̄)² (Efron & Stein 1981). It holds what the
formal σ cannot: errors shared by the corners of one pose (a board that is not flat, a lens model
that does not fit, cameras not quite in sync).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from dapuzzo_nb.camera import Camera, to_opencv
from dapuzzo_nb.errors import InputError

from .bundle import EXTERIOR, FIELD, INTERIOR, BundleProblem, BundleResult, adjust, rodrigues

_FLIP = np.diag([1.0, -1.0, -1.0])

STEREO_COLUMNS = (
    "camera_a",
    "camera_b",
    "baseline_mm",
    "baseline_sigma_mm",
    "rotation_deg",
    "rotation_sigma_deg",
    "rx_deg",
    "ry_deg",
    "rz_deg",
    "tx_mm",
    "ty_mm",
    "tz_mm",
    "epipolar_rms_px",
    "epipolar_max_px",
    "n_epipolar",
)
JACKKNIFE_COLUMNS = ("baseline_sigma_jk_mm", "rotation_sigma_jk_deg")


def _cv_rotation(cam_rotation: np.ndarray) -> np.ndarray:
    return _FLIP @ cam_rotation.T


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of a rotation matrix (axis · angle), stable near 0 and π."""
    import cv2

    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def relative_orientation(cam_a: Camera, cam_b: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, T): camera-a (OpenCV frame) → camera-b, T [mm] in camera b, as ``cv2.stereoCalibrate`` returns them."""
    Ra = _cv_rotation(cam_a.rotation)
    Rb = _cv_rotation(cam_b.rotation)
    R = Rb @ Ra.T
    T = Rb @ (cam_a.projection_centre_mm - cam_b.projection_centre_mm)
    return R, T


def _quantities(Ca, Ra, Cb, Rb) -> np.ndarray:
    """baseline [mm], rotation angle [rad], rotation vector (3) [rad] of the pair (camera → object rotations)."""
    R = _cv_rotation(Rb) @ _cv_rotation(Ra).T
    v = _rotvec(R)
    return np.array([np.linalg.norm(Cb - Ca), np.linalg.norm(v), *v])


def _pair_covariance(ca: Camera, cb: Camera, cols_a, cols_b, covariance):
    """Covariance of (baseline, angle) by a numerical Jacobian over the 12 exterior parameters."""
    cols = list(cols_a) + list(cols_b)
    base = _quantities(ca.projection_centre_mm, ca.rotation, cb.projection_centre_mm, cb.rotation)
    J = np.zeros((len(base), 12))
    for k in range(12):
        if cols[k] < 0:
            continue
        h = 1e-4 if k % 6 < 3 else 1e-7  # mm, rad
        out = []
        for sign in (1.0, -1.0):
            C = [ca.projection_centre_mm.copy(), cb.projection_centre_mm.copy()]
            R = [ca.rotation, cb.rotation]
            cam, p = divmod(k, 6)
            if p < 3:
                C[cam][p] += sign * h
            else:
                v = np.zeros(3)
                v[p - 3] = sign * h
                R[cam] = rodrigues(v) @ R[cam]
            out.append(_quantities(C[0], R[0], C[1], R[1]))
        J[:, k] = (out[0] - out[1]) / (2 * h)
    idx = [c for c in cols if c >= 0]
    Jm = J[:, [k for k in range(12) if cols[k] >= 0]]
    Q = Jm @ covariance[np.ix_(idx, idx)] @ Jm.T if idx else np.zeros((len(base), len(base)))
    return base, Q


def _fundamental(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    """Fundamental matrix between the ideal (distortion-free) images: x_bᵀ F x_a = 0."""
    Ka = to_opencv(cam_a.without_distortion()).K
    Kb = to_opencv(cam_b.without_distortion()).K
    R, T = relative_orientation(cam_a, cam_b)
    Tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    return np.linalg.inv(Kb).T @ Tx @ R @ np.linalg.inv(Ka)


def epipolar_distances_px(cam_a: Camera, cam_b: Camera, uv_a, uv_b) -> np.ndarray:
    """Distances [px] (n, 2) of the measured points of b from the epipolar lines of a's points and vice versa
    (ideal images: distortion, affinity and shear of the adjusted cameras removed)."""
    xa = cam_a.undistort_points(np.asarray(uv_a, float).reshape(-1, 2))
    xb = cam_b.undistort_points(np.asarray(uv_b, float).reshape(-1, 2))
    ha = np.column_stack([xa, np.ones(len(xa))])
    hb = np.column_stack([xb, np.ones(len(xb))])
    F = _fundamental(cam_a, cam_b)
    lb = ha @ F.T  # lines in b
    la = hb @ F  # lines in a
    d_b = np.abs(np.sum(hb * lb, axis=1)) / np.hypot(lb[:, 0], lb[:, 1])
    d_a = np.abs(np.sum(ha * la, axis=1)) / np.hypot(la[:, 0], la[:, 1])
    return np.column_stack([d_a, d_b])


def stereo_table(cameras, covariance, camera_columns: dict, residuals: pd.DataFrame) -> pd.DataFrame:
    """One row per camera pair (a before b in the cameras' order): see the module docstring for the columns.

    cameras: adjusted cameras (bundle order); covariance: σ̂0² Qxx of the bundle; camera_columns:
    {(camera index, parameter): column}; residuals: camera, frame, point, u, v, used (observations).
    """
    rows = []
    used = residuals[residuals["used"]] if len(residuals) else residuals
    for a in range(len(cameras)):
        for b in range(a + 1, len(cameras)):
            ca, cb = cameras[a], cameras[b]
            cols_a = [camera_columns.get((a, p), -1) for p in EXTERIOR]
            cols_b = [camera_columns.get((b, p), -1) for p in EXTERIOR]
            q, Q = _pair_covariance(ca, cb, cols_a, cols_b, covariance)
            R, T = relative_orientation(ca, cb)
            v = np.rad2deg(_rotvec(R))
            ea = used[used["camera"] == ca.name]
            eb = used[used["camera"] == cb.name]
            m = ea.merge(eb, on=["frame", "point"], suffixes=("_a", "_b"))
            if len(m):
                d = epipolar_distances_px(ca, cb, m[["u_a", "v_a"]].to_numpy(), m[["u_b", "v_b"]].to_numpy())
                e_rms, e_max = float(np.sqrt(np.mean(d**2))), float(d.max())
            else:
                e_rms = e_max = np.nan
            rows.append(
                (
                    ca.name,
                    cb.name,
                    float(q[0]),
                    float(np.sqrt(max(Q[0, 0], 0.0))),
                    float(np.rad2deg(q[1])),
                    float(np.rad2deg(np.sqrt(max(Q[1, 1], 0.0)))),
                    *map(float, v),
                    *map(float, T),
                    e_rms,
                    e_max,
                    int(len(m)),
                )
            )
    return pd.DataFrame(rows, columns=list(STEREO_COLUMNS))


def with_jackknife(table: pd.DataFrame, cameras, jack: dict) -> pd.DataFrame:
    """The stereo table with the pose-jackknife σ of the baseline and the rotation angle."""
    idx = {c.name: k for k, c in enumerate(cameras)}
    t = table.copy()
    vals = [jack["pairs"].get((idx[r.camera_a], idx[r.camera_b]), (np.nan, np.nan)) for r in table.itertuples()]
    t["baseline_sigma_jk_mm"] = [v[0] for v in vals]
    t["rotation_sigma_jk_deg"] = [v[1] for v in vals]
    return t


def describe_stereo(table: pd.DataFrame) -> list[str]:
    """One summary line per camera pair; where the pose jackknife was run its σ comes first (it holds the
    errors a pose's corners share, which the σ from the covariance does not)."""
    out = []
    for r in table.itertuples():
        epi = (
            f", epipolar error RMS {r.epipolar_rms_px:.3f} px (max {r.epipolar_max_px:.3f}, {r.n_epipolar} points)"
            if r.n_epipolar
            else ""
        )
        if "baseline_sigma_jk_mm" in table and np.isfinite(r.baseline_sigma_jk_mm):
            sig = (
                f"baseline {r.baseline_mm:.3f} ± {r.baseline_sigma_jk_mm:.3f} mm, relative rotation "
                f"{r.rotation_deg:.3f} ± {r.rotation_sigma_jk_deg:.3f} deg (σ leave-one-pose-out; from the "
                f"covariance ± {r.baseline_sigma_mm:.3f} mm, ± {r.rotation_sigma_deg:.3f} deg)"
            )
        else:
            sig = (
                f"baseline {r.baseline_mm:.3f} ± {r.baseline_sigma_mm:.3f} mm, relative rotation "
                f"{r.rotation_deg:.3f} ± {r.rotation_sigma_deg:.3f} deg"
            )
        out.append(f"{r.camera_a}-{r.camera_b}: {sig}{epi}")
    return out


def pose_jackknife(problem: BundleProblem, result: BundleResult, *, max_iter: int = 30) -> dict:
    """Leave-one-pose-out jackknife of a moved-target adjustment (see the module docstring).

    Returns {"n_poses", "sigma0_px" (per left-out pose), "pairs": {(a, b): (σ_J baseline [mm], σ_J rotation
    angle [deg])}, "interior": {(camera index, parameter): σ_J}} with camera indices of ``result.cameras``.
    """
    n_pose = len(problem.poses_t)
    if n_pose < 3:
        raise InputError(f"a pose jackknife needs at least 3 poses, got {n_pose}")
    used = np.asarray(result.used, bool)
    counts = np.bincount(problem.obs_pose[used & (problem.obs_pose >= 0)], minlength=n_pose)
    base = replace(
        problem,
        cameras=tuple(result.cameras),
        points_mm=result.points_mm,
        poses_R=result.poses_R,
        poses_t=result.poses_t,
    )
    nc = len(result.cameras)
    q_pairs, q_int, s0 = [], [], []
    for g in np.flatnonzero(counts > 0):
        keep = used & (problem.obs_pose != g)
        fixed = np.asarray(problem.pose_fixed, bool).copy()
        if fixed[g]:  # the datum pose is left out: hold the best-seen other pose where it is
            fixed[g] = False
            c2 = counts.copy()
            c2[g] = -1
            fixed[int(np.argmax(c2))] = True
        sub = replace(
            base,
            obs_cam=problem.obs_cam[keep],
            obs_pose=problem.obs_pose[keep],
            obs_point=problem.obs_point[keep],
            obs_uv=problem.obs_uv[keep],
            pose_fixed=fixed,
        )
        try:
            r = adjust(sub, snooping=False, max_iter=max_iter)
        except InputError:
            continue
        seen = np.bincount(sub.obs_cam, minlength=nc) > 0
        s0.append(r.sigma0_px)
        qp = {}
        for a in range(nc):
            for b in range(a + 1, nc):
                if seen[a] and seen[b]:
                    ca, cb = r.cameras[a], r.cameras[b]
                    qp[(a, b)] = _quantities(ca.projection_centre_mm, ca.rotation, cb.projection_centre_mm, cb.rotation)
        q_pairs.append(qp)
        q_int.append({(c, p): getattr(r.cameras[c], FIELD[p]) for c in range(nc) if seen[c] for p in INTERIOR})

    def jk(values):
        v = np.asarray(values, float)
        n = len(v)
        return float(np.sqrt((n - 1) / n * np.sum((v - v.mean()) ** 2))) if n >= 3 else float("nan")

    pairs = {}
    for a in range(nc):
        for b in range(a + 1, nc):
            v = np.array([q[(a, b)][:2] for q in q_pairs if (a, b) in q]).reshape(-1, 2)
            pairs[(a, b)] = (jk(v[:, 0]), float(np.degrees(jk(v[:, 1]))))
    interior = {}
    for c in range(nc):
        for p in INTERIOR:
            if p in problem.free:
                interior[(c, p)] = jk([q[(c, p)] for q in q_int if (c, p) in q])
    return {"n_poses": len(q_pairs), "sigma0_px": s0, "pairs": pairs, "interior": interior}
