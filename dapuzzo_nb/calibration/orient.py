"""Automatic approximations for the bundle adjustment (thesis 8.2.1: "full automation").

- interior orientation: DLT on a 3-D field (one image), or OpenCV ``calibrateCamera`` on the coded
  points (planar boards, Zhang 2000), or the nominal focal length and pixel size;
- exterior orientation: spatial resection (PnP) per image, chained over cameras and frames through
  the target poses, so the user never has to guess ω φ κ;
- the reference bar: relative orientation of each camera to a reference camera from the essential
  matrix of the bar targets (both end assignments tried, RANSAC), scaled by the bar length.
Object space in mm; the world of a moved target is the target at its reference frame.
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.linalg

from dapuzzo_nb.camera import Camera, from_opencv, to_opencv
from dapuzzo_nb.errors import InputError


def dlt(xyz_mm: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Direct linear transformation: 3×4 projection matrix from ≥ 6 non-coplanar points (Abdel-Aziz & Karara 1971)."""
    X = np.asarray(xyz_mm, float)
    x = np.asarray(uv, float)
    if len(X) < 6:
        raise InputError(f"DLT needs at least 6 points, got {len(X)}")
    m = X.mean(0)
    s = np.sqrt(2) / np.mean(np.linalg.norm(X - m, axis=1))
    mu = x.mean(0)
    su = np.sqrt(2) / np.mean(np.linalg.norm(x - mu, axis=1))
    Xn = (X - m) * s
    xn = (x - mu) * su
    A = []
    for (a, b, c), (u, v) in zip(Xn, xn):
        A.append([a, b, c, 1, 0, 0, 0, 0, -u * a, -u * b, -u * c, -u])
        A.append([0, 0, 0, 0, a, b, c, 1, -v * a, -v * b, -v * c, -v])
    _, _, vt = scipy.linalg.svd(np.array(A), full_matrices=False)
    Pn = vt[-1].reshape(3, 4)
    T = np.array([[su, 0, -su * mu[0]], [0, su, -su * mu[1]], [0, 0, 1]])
    U = np.diag([s, s, s, 1.0])
    U[:3, 3] = -s * m
    return np.linalg.inv(T) @ Pn @ U


def camera_from_projection(name: str, size, P: np.ndarray, pixel_mm) -> Camera:
    """Thesis camera (no distortion) from a 3×4 projection matrix (RQ decomposition)."""
    Kc, Rc, t4 = cv2.decomposeProjectionMatrix(P)[:3]
    Kc = Kc / Kc[2, 2]
    C = (t4[:3] / t4[3]).ravel()
    # make fx, fy positive
    D = np.diag(np.sign(np.diag(Kc)))
    Kc = Kc @ D
    Rc = D @ Rc
    if np.linalg.det(Rc) < 0:
        Rc = -Rc
    Kc[0, 1] = 0.0
    t = -Rc @ C
    return from_opencv(name, size, Kc, np.zeros(5), Rc, t, pixel_mm=pixel_mm)


def nominal_camera(name: str, size, focal_mm: float, pixel_mm) -> Camera:
    """Distortion-free camera with the principal point at the sensor centre, at the origin."""
    if focal_mm <= 0:
        raise InputError(f"focal length must be positive, got {focal_mm}")
    px = pixel_mm if np.ndim(pixel_mm) else (pixel_mm, pixel_mm)
    return Camera(name, size, float(focal_mm), px, np.zeros(3), np.eye(3))


def opencv_calibrate(
    name, size, object_points, image_points, pixel_mm, guess: Camera | None = None
) -> tuple[Camera, float]:
    """Interior orientation by ``cv2.calibrateCamera`` from views of known points (k3 fixed, no skew).

    object_points / image_points: lists (per view) of (n, 3) [mm] / (n, 2) [px]. Non-planar views
    need ``guess``. Returns (camera at the origin, RMS reprojection error [px]).
    """
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o in object_points]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points]
    flags = cv2.CALIB_FIX_K3
    if guess is not None:
        ocv = to_opencv(guess)
        K0 = ocv.K.copy()
        K0[0, 1] = 0.0
        d0 = np.zeros(5)
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    else:
        K0 = None
        d0 = None
    rms, Kc, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(int(s) for s in size), K0, d0, flags=flags)
    cam = from_opencv(name, size, Kc, dist.ravel()[:5], np.eye(3), np.zeros(3), pixel_mm=pixel_mm)
    return cam, float(rms)


def resection(cam: Camera, xyz_mm, uv) -> tuple[np.ndarray, np.ndarray, float]:
    """Spatial resection (``cv2.solvePnP``, iterative after EPnP/SQPnP): target → camera R (3, 3), t (3,)
    in the OpenCV camera frame, and the RMS reprojection error [px]."""
    X = np.asarray(xyz_mm, float).reshape(-1, 3)
    x = np.asarray(uv, float).reshape(-1, 2)
    if len(X) < 4:
        raise InputError("resection needs at least 4 points")
    ocv = to_opencv(cam)
    Kc = ocv.K.copy()
    ok, rvec, tvec = cv2.solvePnP(X, x, Kc, ocv.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise InputError("resection failed")
    ok, rvec, tvec = cv2.solvePnP(X, x, Kc, ocv.dist, rvec, tvec, useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    proj, _ = cv2.projectPoints(X, rvec, tvec, Kc, ocv.dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - x) ** 2, axis=1))))
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), rms


_FLIP = np.diag([1.0, -1.0, -1.0])


def camera_with_pose(cam: Camera, R_world_to_cv: np.ndarray, t: np.ndarray) -> Camera:
    """Set the exterior orientation from OpenCV world → camera (R, t [mm])."""
    return cam.replace(rotation=(_FLIP @ R_world_to_cv).T, projection_centre_mm=-R_world_to_cv.T @ t)


def chain_orientations(views: dict, n_cameras: int, reference_frame: int):
    """Exterior orientations and target poses from per-image resections (breadth-first over shared frames).

    views: {(camera, frame): (R, t)} target → camera (OpenCV frame). Returns
    (camera poses {camera: (R, t)} world → camera, target poses {frame: (R, t)} target → world), the
    world being the target at ``reference_frame``.
    """
    cam_pose = {}
    frame_pose = {reference_frame: (np.eye(3), np.zeros(3))}
    changed = True
    while changed:
        changed = False
        for (c, f), (R, t) in sorted(views.items()):
            if c not in cam_pose and f in frame_pose:
                Rf, tf = frame_pose[f]  # target → world
                # world → camera = (target → camera) ∘ (world → target)
                Rw = R @ Rf.T
                cam_pose[c] = (Rw, t - Rw @ tf)
                changed = True
            elif c in cam_pose and f not in frame_pose:
                Rw, tw = cam_pose[c]
                # target → world = (camera → world) ∘ (target → camera)
                frame_pose[f] = (Rw.T @ R, Rw.T @ (t - tw))
                changed = True
    return cam_pose, frame_pose


def triangulate(cameras, uv_list) -> np.ndarray:
    """Linear multi-image intersection of one point: cameras (k,), uv_list (k, 2) [px] → XYZ (3,) [mm]."""
    A = []
    for cam, uv in zip(cameras, uv_list):
        d = cam.rays(np.asarray(uv, float).reshape(1, 2))[0]
        C = cam.projection_centre_mm
        P = np.eye(3) - np.outer(d, d)
        A.append((P, P @ C))
    M = sum(a for a, _ in A)
    b = sum(v for _, v in A)
    return np.linalg.solve(M, b)


def bar_relative_orientation(cam0: Camera, camk: Camera, uv0: np.ndarray, uvk: np.ndarray, length_mm: float):
    """Relative orientation of camera k to camera 0 from bar targets (thesis 8.1.1).

    uv0, uvk: (F, 2, 2) [px] the two targets per frame in each camera (order arbitrary in camera k).
    Returns (R, t) camera-0 (OpenCV) → camera-k (OpenCV) with t in mm, swap (F,) bool (camera k's
    targets exchanged to match camera 0), inlier (F,) bool.
    """
    F = len(uv0)
    if F < 6:
        raise InputError(f"cameras {cam0.name!r} and {camk.name!r} see the bar together in only {F} frames (need ≥ 6)")
    n0 = cam0.without_distortion()
    nk = camk.without_distortion()

    def normalized(cam, uv):
        o = to_opencv(cam)
        return cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), o.K, o.dist).reshape(-1, 2)

    a = normalized(cam0, uv0.reshape(-1, 2)).reshape(F, 2, 2)
    b = normalized(camk, uvk.reshape(-1, 2)).reshape(F, 2, 2)
    p0 = np.concatenate([a[:, 0], a[:, 1], a[:, 0], a[:, 1]])
    pk = np.concatenate([b[:, 0], b[:, 1], b[:, 1], b[:, 0]])
    thr = 2.0 / max(n0.focal_px[0], nk.focal_px[0])
    E = None
    # the candidate set holds every target twice (both assignments); OpenCV's 5-point solver can hit a
    # degenerate sample and assert: retry with other random samples and methods
    for method, seed in (
        (cv2.USAC_MAGSAC, 0),
        (cv2.RANSAC, 1),
        (cv2.RANSAC, 2),
        (cv2.USAC_DEFAULT, 3),
        (cv2.RANSAC, 4),
    ):
        cv2.setRNGSeed(seed)
        try:
            E, _ = cv2.findEssentialMat(p0, pk, np.eye(3), method=method, prob=0.9999, threshold=thr)
        except cv2.error:
            E = None
        if E is not None and E.shape[0] >= 3:
            break
    if E is None or E.shape != (3, 3):
        if E is not None and E.shape[0] > 3:
            E = E[:3]
        else:
            raise InputError(f"no relative orientation between {cam0.name!r} and {camk.name!r} from the bar targets")

    def sampson(x0, x1):
        h0 = np.column_stack([x0, np.ones(len(x0))])
        h1 = np.column_stack([x1, np.ones(len(x1))])
        Ex0 = h0 @ E.T
        Etx1 = h1 @ E
        num = np.sum(h1 * Ex0, axis=1) ** 2
        return num / (Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2)

    e_keep = sampson(a[:, 0], b[:, 0]) + sampson(a[:, 1], b[:, 1])
    e_swap = sampson(a[:, 0], b[:, 1]) + sampson(a[:, 1], b[:, 0])
    swap = e_swap < e_keep
    bb = np.where(swap[:, None, None], b[:, ::-1], b)
    err = np.minimum(e_keep, e_swap)
    inl = err < (3 * thr) ** 2 * 2
    x0 = np.concatenate([a[inl, 0], a[inl, 1]])
    x1 = np.concatenate([bb[inl, 0], bb[inl, 1]])
    if len(x0) < 10:
        raise InputError(f"relative orientation {cam0.name!r}–{camk.name!r}: too few consistent bar frames")
    _, R, t, _ = cv2.recoverPose(E, x0, x1, np.eye(3))
    t = t.ravel()
    # scale from the bar length: triangulate in the cam0 frame
    P0 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = np.hstack([R, t.reshape(3, 1)])
    Xh = cv2.triangulatePoints(P0, P1, x0.T, x1.T)
    X = (Xh[:3] / Xh[3]).T
    n = int(inl.sum())
    lengths = np.linalg.norm(X[:n] - X[n:], axis=1)
    scale = length_mm / np.median(lengths)
    return R, t * scale, swap, inl
