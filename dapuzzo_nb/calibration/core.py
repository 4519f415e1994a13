"""Calibration from image observations, fully automatic (thesis 8.1.1, 8.2.1, B.4).

:class:`Observations` (image measurements of target points), the automatic approximations and the
self-calibrating bundle for rigid targets (:func:`calibrate_rigid`: field, boards) and the reference
bar (:func:`calibrate_bar`), and the :class:`CalibrationResult` that tells the user what was determined
and how well: σ̂0 [px, µm], σ of every parameter, strong correlations, residuals per image and per
target, check-point errors and the frames that were skipped and why. The session folders and target
specifications are read one layer up (``calibration.session``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from dapuzzo_nb.camera import Camera, angles_from_rotation
from dapuzzo_nb.errors import InputError

from . import orient as O
from .bundle import CAMERA_PARAMS, DEFAULT_FREE, FIELD, INTERIOR, BundleProblem, adjust, rodrigues
from .stereo import STEREO_COLUMNS, describe_stereo, pose_jackknife, stereo_table, with_jackknife

# ---------------------------------------------------------------------------------------------
# observations


@dataclass(frozen=True)
class Observations:
    """Image measurements: per observation camera index, frame, point id, uv [px]; skipped images."""

    camera_names: tuple
    image_sizes: tuple
    cam: np.ndarray
    frame: np.ndarray
    point: np.ndarray
    uv: np.ndarray
    skipped: tuple = ()  # (camera, frame, reason)

    def subset(self, mask) -> Observations:
        m = np.asarray(mask, bool)
        return Observations(
            self.camera_names, self.image_sizes, self.cam[m], self.frame[m], self.point[m], self.uv[m], self.skipped
        )

    @staticmethod
    def build(names, sizes, rows, skipped=()) -> Observations:
        """rows: list of (cam, frame, ids (k,), uv (k, 2))."""
        cam, frame, point, uv = [], [], [], []
        for c, f, ids, xy in rows:
            cam.append(np.full(len(ids), c, np.int64))
            frame.append(np.full(len(ids), f, np.int64))
            point.append(np.asarray(ids, np.int64))
            uv.append(np.asarray(xy, float).reshape(-1, 2))
        cat = (lambda a, dt: np.concatenate(a).astype(dt)) if rows else (lambda a, dt: np.zeros(0, dt))
        uvs = np.concatenate(uv) if rows else np.zeros((0, 2))
        return Observations(
            tuple(names),
            tuple(sizes),
            cat(cam, np.int64),
            cat(frame, np.int64),
            cat(point, np.int64),
            uvs,
            tuple(skipped),
        )


def session_images(folder) -> tuple[list, list, dict]:
    """Cameras (sorted folder names under images/), frames (sorted ints) and {(cam, frame): path}."""
    folder = Path(folder)
    root = folder / "images"
    if not root.is_dir():
        raise InputError(f"{folder}: no images/ folder (expected images/<camera>/<frame:06d>.png)")
    cams = sorted(p.name for p in root.iterdir() if p.is_dir())
    if not cams:
        raise InputError(f"{root}: no camera folders")
    paths = {}
    for c in cams:
        for p in sorted((root / c).iterdir()):
            if p.suffix.lower() in (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp") and p.stem.isdigit():
                paths[(c, int(p.stem))] = p
    frames = sorted({f for _, f in paths})
    if not frames:
        raise InputError(f"{root}: no images named <frame:06d>.png")
    return cams, frames, paths


def detect_in_session(folder, detect, keep_images: bool = False):
    """Run ``detect(img, camera, frame, skipped) -> (ids, uv) | str`` on every image of a session; a str is
    the reason the image is skipped (``detect`` may add notes to ``skipped`` itself). Returns (camera
    names, rows (cam index, frame, ids, uv), skipped (camera, frame, reason), image sizes (w, h) per
    camera, {(cam index, frame): image} (empty unless ``keep_images``))."""
    names, frames, paths = session_images(folder)
    rows, skipped, sizes, images = [], [], [], {}
    for c, name in enumerate(names):
        size = None
        for f in frames:
            p = paths.get((name, f))
            if p is None:
                skipped.append((name, f, "image missing"))
                continue
            img = _read(p)
            if keep_images:
                images[(c, f)] = img
            size = (img.shape[1], img.shape[0])
            found = detect(img, name, f, skipped)
            if isinstance(found, str):
                skipped.append((name, f, found))
                continue
            rows.append((c, f, *found))
        sizes.append(size or (0, 0))
    return names, rows, skipped, sizes, images


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"cannot read image {path} (missing or corrupt)")
    return img


# ---------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True)
class CalibrationResult:
    """What the calibration determined and how well (units in the column names / docstrings).

    cameras: calibrated cameras (folder names kept). sigma0_px / sigma0_um: a-posteriori σ̂0 of the
    image coordinates. parameters: camera, parameter, value, sigma, estimated (+ truth when known).
    correlations: |ρ| > 0.9 pairs of one camera. residuals: camera, frame, point, u, v, du, dv [px], used.
    check_points: point, dX dY dZ [mm], error_mm (points held out of the adjustment). skipped:
    camera, frame, reason. stereo: one row per camera pair (baseline [mm] and its σ, relative rotation,
    epipolar error [px]; :mod:`dapuzzo_nb.calibration.stereo`).
    """

    cameras: list
    sigma0_px: float
    sigma0_um: float
    parameters: pd.DataFrame
    correlations: pd.DataFrame
    residuals: pd.DataFrame
    check_points: pd.DataFrame
    skipped: pd.DataFrame
    target: str
    redundancy: int
    iterations: int
    converged: bool
    rank_deficient: bool
    notes: tuple = ()
    extras: dict = field(default_factory=dict)
    stereo: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=list(STEREO_COLUMNS)))

    def per_image(self) -> pd.DataFrame:
        """RMS residual [px] and number of targets per camera and frame."""
        r = self.residuals[self.residuals["used"]]
        g = r.groupby(["camera", "frame"])
        return pd.DataFrame(
            {
                "n": g.size(),
                "rms_px": g.apply(lambda d: float(np.sqrt(np.mean(d.du**2 + d.dv**2))), include_groups=False),
            }
        ).reset_index()

    def per_target(self) -> pd.DataFrame:
        """RMS residual [px] and number of images per target point."""
        r = self.residuals[self.residuals["used"]]
        g = r.groupby("point")
        return pd.DataFrame(
            {
                "n": g.size(),
                "rms_px": g.apply(lambda d: float(np.sqrt(np.mean(d.du**2 + d.dv**2))), include_groups=False),
            }
        ).reset_index()

    def summary(self) -> str:
        lines = [
            f"target: {self.target}",
            f"cameras: {', '.join(c.name for c in self.cameras)}",
            f"sigma0 = {self.sigma0_px:.4f} px = {self.sigma0_um:.3f} um, redundancy {self.redundancy}, "
            f"{self.iterations} iterations" + ("" if self.converged else " (NOT converged)"),
            f"observations used {int(self.residuals['used'].sum())} of {len(self.residuals)} (rest rejected by "
            "data snooping)",
        ]
        if self.rank_deficient:
            lines.append("WARNING: normal equations near singular: some parameters are not determinable (see sigma)")
        if len(self.correlations):
            lines.append(f"{len(self.correlations)} parameter pairs with |rho| > 0.9")
        if len(self.check_points):
            e = self.check_points["error_mm"]
            lines.append(f"check points: {len(e)}, RMS 3-D error {np.sqrt(np.mean(e**2)):.4f} mm, max {e.max():.4f} mm")
        lines += describe_stereo(self.stereo)
        if len(self.skipped):
            lines.append(f"skipped images: {len(self.skipped)} (see .skipped)")
        lines += list(self.notes)
        return "\n".join(lines)

    def with_truth(self, true_cameras) -> pd.DataFrame:
        """The parameter table with a truth column and the error in σ units."""
        lut = {c.name: c for c in true_cameras}
        truth = [
            (_param_value(lut[r.camera], r.parameter) if r.camera in lut else np.nan)
            for r in self.parameters.itertuples()
        ]
        df = self.parameters.copy()
        df["truth"] = truth
        df["error_sigma"] = (df["value"] - df["truth"]) / df["sigma"]
        return df


def _param_value(cam: Camera, name: str) -> float:
    if name in ("X0", "Y0", "Z0"):
        return float(cam.projection_centre_mm["XYZ".index(name[0])])
    if name in ("omega", "phi", "kappa"):
        return float(cam.angles[("omega", "phi", "kappa").index(name)])
    return float(getattr(cam, FIELD.get(name, name)))


def _angles_jacobian(R: np.ndarray) -> np.ndarray:
    """d(ω, φ, κ)/d(rotation increment about the object axes) by central differences (3×3)."""
    J = np.zeros((3, 3))
    h = 1e-7
    for k in range(3):
        v = np.zeros(3)
        v[k] = h
        a = np.array(angles_from_rotation(rodrigues(v) @ R))
        b = np.array(angles_from_rotation(rodrigues(-v) @ R))
        J[:, k] = (a - b) / (2 * h)
    return J


def _result_tables(bres, cam_index, names_out):
    rows, corr = [], []
    for ci, cam in zip(cam_index, bres.cameras):
        cols = {p: bres.camera_columns.get((ci, p), -1) for p in CAMERA_PARAMS}
        C = bres.covariance
        for p in ("X0", "Y0", "Z0"):
            j = cols[p]
            rows.append((cam.name, p, _param_value(cam, p), np.sqrt(C[j, j]) if j >= 0 else np.nan, j >= 0))
        jr = [cols["rx"], cols["ry"], cols["rz"]]
        if min(jr) >= 0:
            Ja = _angles_jacobian(cam.rotation)
            Ca = Ja @ C[np.ix_(jr, jr)] @ Ja.T
            sig = np.sqrt(np.diag(Ca))
        else:
            sig = [np.nan] * 3
        for k, p in enumerate(("omega", "phi", "kappa")):
            rows.append((cam.name, p, _param_value(cam, p), sig[k], min(jr) >= 0))
        for p in INTERIOR:
            j = cols[p]
            rows.append((cam.name, p, _param_value(cam, p), np.sqrt(C[j, j]) if j >= 0 else np.nan, j >= 0))
        est = [(p, j) for p, j in cols.items() if j >= 0]
        for a in range(len(est)):
            for b in range(a + 1, len(est)):
                ja, jb = est[a][1], est[b][1]
                rho = C[ja, jb] / np.sqrt(C[ja, ja] * C[jb, jb])
                if abs(rho) > 0.9:
                    corr.append((cam.name, est[a][0], est[b][0], float(rho)))
    params = pd.DataFrame(rows, columns=["camera", "parameter", "value", "sigma", "estimated"])
    corr = pd.DataFrame(corr, columns=["camera", "parameter_a", "parameter_b", "rho"])
    return params, corr


# ---------------------------------------------------------------------------------------------
# approximations and adjustment: rigid targets (field, board)


def _rigid_views(obs: Observations, local: dict, min_points: int):
    views = {}
    for c in range(len(obs.camera_names)):
        for f in np.unique(obs.frame[obs.cam == c]):
            m = (obs.cam == c) & (obs.frame == f)
            ids = obs.point[m]
            keep = np.array([i in local for i in ids])
            if keep.sum() >= min_points:
                views[(c, int(f))] = (np.array([local[i] for i in ids[keep]]), obs.uv[m][keep], ids[keep])
    return views


def approximate_rigid(obs: Observations, local: dict, pixel_mm, focal_mm=None, initial=None, fit_px: float = 8.0):
    """Approximate cameras and target poses from a rigid target of known local coordinates [mm].

    Interior orientation: ``initial`` cameras, else DLT (3-D targets) / ``calibrateCamera``.
    Returns (cameras {index: Camera}, poses {frame: (R, t)} target → world, reference frame, skipped).
    """
    skipped = []
    views = _rigid_views(obs, local, 6)
    if not views:
        counts = [
            int(((obs.cam == c) & (obs.frame == f)).sum()) for c, f in set(zip(obs.cam.tolist(), obs.frame.tolist()))
        ]
        raise InputError(
            f"too few targets seen: at most {max(counts, default=0)} identified target points in any image (need "
            "at least 6)"
        )
    cams = {}
    for c, name in enumerate(obs.camera_names):
        mine = {f: v for (cc, f), v in views.items() if cc == c}
        if not mine:
            skipped.append((name, -1, "camera never sees enough targets (≥ 6): not calibrated"))
            continue
        size = obs.image_sizes[c]
        if initial is not None and name in initial:
            cams[c] = initial[name]
            continue
        best = max(mine, key=lambda f: len(mine[f][0]))
        X, x, _ = mine[best]
        planar = np.linalg.svd(X - X.mean(0), compute_uv=False)[-1] < 1e-3 * np.ptp(X, axis=0).max()
        guess = None
        if focal_mm is not None:
            guess = O.nominal_camera(name, size, focal_mm, pixel_mm)
        elif not planar:
            try:
                guess = O.camera_from_projection(name, size, O.dlt(X, x), pixel_mm)
            except (InputError, ValueError, np.linalg.LinAlgError):
                guess = None
        fr = sorted(mine, key=lambda f: -len(mine[f][0]))[:25]
        try:
            if planar or guess is not None:
                cam, rms = O.opencv_calibrate(
                    name, size, [mine[f][0] for f in fr], [mine[f][1] for f in fr], pixel_mm, guess
                )
            else:
                raise InputError("no approximation")
        except (cv2.error, InputError, ValueError) as exc:
            if guess is None:
                skipped.append((name, -1, f"no approximate interior orientation ({exc}); give --focal-mm"))
                continue
            cam = guess
        cams[c] = cam.replace(projection_centre_mm=np.zeros(3), rotation=np.eye(3))
    # resections
    res = {}
    for (c, f), (X, x, _) in views.items():
        if c not in cams:
            continue
        try:
            R, t, rms = O.resection(cams[c], X, x)
        except (cv2.error, InputError):
            skipped.append((obs.camera_names[c], f, "resection failed"))
            continue
        if rms > fit_px:
            skipped.append(
                (
                    obs.camera_names[c],
                    f,
                    f"target geometry does not fit the image (resection RMS {rms:.1f} px): wrong target spec or "
                    "misidentified codes?",
                )
            )
            continue
        res[(c, f)] = (R, t)
    if not res:
        raise InputError(
            "no image fits the target geometry; check the target specification (board size, dictionary, legacy "
            "layout, field file)"
        )
    count = {}
    for _, f in res:
        count[f] = count.get(f, 0) + 1
    ref = max(sorted(count), key=lambda f: count[f])
    cam_pose, frame_pose = O.chain_orientations(res, len(obs.camera_names), ref)
    out = {}
    for c, cam in cams.items():
        if c in cam_pose:
            out[c] = O.camera_with_pose(cam, *cam_pose[c])
        else:
            skipped.append((obs.camera_names[c], -1, "camera shares no frame with the others: not oriented"))
    return out, frame_pose, ref, skipped


def adjust_rigid(
    obs: Observations, local: dict, cams: dict, poses: dict, ref: int, free=DEFAULT_FREE, check_ids=(), skipped=(), **kw
):
    """Self-calibrating bundle with a rigid target: control points fixed (datum), check points and the
    target poses of all frames but the reference one estimated. Returns (BundleResult, the observations
    adjusted, camera indices, point ids, the BundleProblem)."""
    cam_ids = sorted(cams)
    cmap = {c: k for k, c in enumerate(cam_ids)}
    frames = sorted(poses)
    fmap = {f: k for k, f in enumerate(frames)}
    check_ids = {int(i) for i in check_ids}
    pids = sorted(set(int(i) for i in obs.point) & set(local))
    pmap = {i: k for k, i in enumerate(pids)}
    m = np.array(
        [(c in cmap) and (int(f) in fmap) and (int(i) in pmap) for c, f, i in zip(obs.cam, obs.frame, obs.point)], bool
    )
    o = obs.subset(m)
    pts = np.array([local[i] for i in pids], float).reshape(-1, 3)
    fixed = np.array([i not in check_ids for i in pids], bool)
    # approximate check points: intersection of their rays in the target frame
    for i in check_ids & set(pids):
        sel = np.flatnonzero(o.point == i)
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for s in sel:
            cam = cams[int(o.cam[s])]
            R, t = poses[int(o.frame[s])]
            d = R.T @ cam.rays(o.uv[s])[0]
            C = R.T @ (cam.projection_centre_mm - t)
            P = np.eye(3) - np.outer(d, d)
            A += P
            b += P @ C
        if len(sel) >= 2 and np.linalg.cond(A) < 1e8:
            pts[pmap[i]] = np.linalg.solve(A, b)
    problem = BundleProblem(
        tuple(cams[c] for c in cam_ids),
        np.array([cmap[int(c)] for c in o.cam], np.int64),
        np.array([fmap[int(f)] for f in o.frame], np.int64),
        np.array([pmap[int(i)] for i in o.point], np.int64),
        o.uv,
        pts,
        fixed,
        np.array([poses[f][0] for f in frames]),
        np.array([poses[f][1] for f in frames]),
        np.array([f == ref for f in frames], bool),
        tuple(free),
    )
    return adjust(problem, **kw), o, cam_ids, pids, problem


def _finish(bres, o: Observations, cam_ids, pids, target: str, skipped, check_truth=None, notes=()):
    names = [o.camera_names[c] for c in cam_ids]
    params, corr = _result_tables(bres, range(len(cam_ids)), names)
    n = len(o.cam)
    resid = pd.DataFrame(
        {
            "camera": [o.camera_names[c] for c in o.cam],
            "frame": o.frame,
            "point": o.point,
            "u": o.uv[:, 0],
            "v": o.uv[:, 1],
            "du": bres.residuals_px[:n, 0],
            "dv": bres.residuals_px[:n, 1],
            "used": bres.used[:n],
        }
    )
    chk = pd.DataFrame(columns=["point", "dX", "dY", "dZ", "error_mm", "sigma_mm"])
    if check_truth:
        rows = []
        for pid, xyz in check_truth.items():
            if pid not in pids:
                continue
            j = pids.index(pid)
            cols = bres.point_columns[j]
            if cols[0] < 0:
                continue
            d = bres.points_mm[j] - np.asarray(xyz)
            s = float(np.sqrt(np.trace(bres.covariance[np.ix_(cols, cols)])))
            rows.append((pid, d[0], d[1], d[2], float(np.linalg.norm(d)), s))
        chk = pd.DataFrame(rows, columns=["point", "dX", "dY", "dZ", "error_mm", "sigma_mm"])
    px = np.mean([np.mean(c.pixel_mm) for c in bres.cameras])
    sk = pd.DataFrame(list(skipped), columns=["camera", "frame", "reason"])
    return CalibrationResult(
        list(bres.cameras),
        bres.sigma0_px,
        bres.sigma0_px * px * 1000.0,
        params,
        corr,
        resid,
        chk,
        sk,
        target,
        bres.redundancy,
        bres.iterations,
        bres.converged,
        bres.rank_deficient,
        tuple(notes),
        {
            "points_mm": bres.points_mm,
            "point_ids": pids,
            "poses_R": bres.poses_R,
            "poses_t": bres.poses_t,
            "bundle": bres,
        },
        stereo_table(bres.cameras, bres.covariance, bres.camera_columns, resid),
    )


def calibrate_rigid(
    obs: Observations,
    local: dict,
    pixel_mm,
    *,
    free=DEFAULT_FREE,
    focal_mm=None,
    check_ids=(),
    initial=None,
    target="rigid target",
    adjust_ids=None,
    extra_skipped=(),
    jackknife: bool = False,
    **kw,
) -> CalibrationResult:
    """Approximations + self-calibrating bundle for a rigid target (field or board) from observations.

    ``adjust_ids``: the point ids used in the adjustment (default all); ``check_ids``: known points
    held out as unknowns, their known coordinates only used to report the check-point errors;
    ``jackknife``: with ≥ 4 target poses, add the leave-one-pose-out σ of the stereo quantities and the
    interior parameters (:func:`~dapuzzo_nb.calibration.stereo.pose_jackknife`).
    """
    cams, poses, ref, skipped = approximate_rigid(obs, local, pixel_mm, focal_mm, initial)
    if not cams:
        raise InputError("no camera could be oriented: " + "; ".join(r for _, _, r in skipped))
    o = obs if adjust_ids is None else obs.subset(np.isin(obs.point, np.asarray(list(adjust_ids), np.int64)))
    local_adj = {i: x for i, x in local.items()}
    bres, o2, cam_ids, pids, problem = adjust_rigid(o, local_adj, cams, poses, ref, free, check_ids, **kw)
    check_truth = {int(i): local[int(i)] for i in check_ids if int(i) in local}
    res = _finish(bres, o2, cam_ids, pids, target, list(obs.skipped) + list(extra_skipped) + skipped, check_truth)
    if jackknife and len(poses) >= 4:
        jack = pose_jackknife(problem, bres)
        params = res.parameters.copy()
        idx = {c.name: k for k, c in enumerate(bres.cameras)}
        params["sigma_jackknife"] = [
            jack["interior"].get((idx[r.camera], r.parameter), np.nan) for r in params.itertuples()
        ]
        res = replace(res, parameters=params, stereo=with_jackknife(res.stereo, bres.cameras, jack))
        res.extras["jackknife"] = jack
    res.extras["reference_frame"] = ref
    res.extras["frames"] = sorted(poses)
    # what a repeat of the adjustment needs (calibration.validate.leave_one_pose_out)
    res.extras.update(
        observations=obs,
        local=local,
        pixel_mm=pixel_mm,
        free=tuple(free),
        adjust_ids=adjust_ids,
        check_ids=tuple(check_ids),
    )
    return res


# ---------------------------------------------------------------------------------------------
# reference bar


def calibrate_bar(
    obs: Observations,
    length_mm: float,
    pixel_mm,
    focal_mm=None,
    *,
    free=DEFAULT_FREE,
    initial=None,
    sigma_mm: float = 0.01,
    **kw,
) -> CalibrationResult:
    """Reference-bar calibration (thesis 8.1.1): obs.point is the target index (0, 1) in each image,
    in arbitrary order; exactly two targets per used image. The datum: the reference camera's
    exterior orientation (world = its OpenCV camera frame, or its ``initial`` pose) and the bar length."""
    names = obs.camera_names
    skipped = list(obs.skipped)
    good = {}
    for c in range(len(names)):
        for f in np.unique(obs.frame[obs.cam == c]):
            m = (obs.cam == c) & (obs.frame == f)
            if m.sum() == 2:
                good[(c, int(f))] = obs.uv[m][np.argsort(obs.point[m])]
    nper = [sum(1 for (c, _) in good if c == k) for k in range(len(names))]
    ref = int(np.argmax(nper))
    if nper[ref] < 6:
        raise InputError(f"the bar is seen in at most {nper[ref]} frames by one camera; need ≥ 6")

    def approx(k):
        if initial is not None and names[k] in initial:
            return initial[names[k]]
        if focal_mm is None:
            raise InputError(
                "the bar method needs an approximate focal length: give --focal-mm (or an initial calibration.toml)"
            )
        return O.nominal_camera(names[k], obs.image_sizes[k], focal_mm, pixel_mm)

    cams = {}
    c0 = approx(ref)
    if initial is not None and names[ref] in initial:
        cams[ref] = c0
        R0 = (c0.rotation @ np.diag([1.0, -1.0, -1.0])).T
        t0 = -R0 @ c0.projection_centre_mm
    else:
        R0, t0 = np.eye(3), np.zeros(3)
        cams[ref] = O.camera_with_pose(c0, R0, t0)
    swaps = {}
    for k in range(len(names)):
        if k == ref:
            continue
        fr = sorted(f for (c, f) in good if c == k and (ref, f) in good)
        if len(fr) < 6:
            skipped.append(
                (names[k], -1, f"sees the bar together with {names[ref]} in {len(fr)} frames (< 6): not calibrated")
            )
            continue
        try:
            R, t, swap, inl = O.bar_relative_orientation(
                cams[ref],
                approx(k),
                np.array([good[(ref, f)] for f in fr]),
                np.array([good[(k, f)] for f in fr]),
                length_mm,
            )
        except (InputError, cv2.error) as exc:
            skipped.append((names[k], -1, f"no relative orientation: {exc}"))
            continue
        Rw = R @ R0
        tw = R @ t0 + t
        cams[k] = O.camera_with_pose(approx(k), Rw, tw)
        for f, s, ok in zip(fr, swap, inl):
            swaps[(k, f)] = bool(s) if ok else None
    if len(cams) < 2:
        why = (
            "; ".join(f"{c}: {r}" for c, _, r in skipped if _ == -1) or "no other camera sees the bar together with it"
        )
        raise InputError(f"only camera {names[ref]!r} could be oriented from the bar ({why})")
    # consistent point numbering: 2·frame + end (end order of the reference camera)
    rows = []
    frames = sorted({f for (c, f) in good if c == ref})
    for f in frames:
        for k in cams:
            if (k, f) not in good:
                continue
            uv = good[(k, f)]
            if k != ref:
                s = swaps.get((k, f))
                if s is None:
                    if (k, f) in swaps:
                        skipped.append((names[k], f, "bar targets inconsistent with the epipolar geometry"))
                    continue
                if s:
                    uv = uv[::-1]
            rows.append((k, f, np.array([2 * f, 2 * f + 1]), uv))
    for k, f in good:
        if f not in frames:
            skipped.append((names[k], f, f"the reference camera {names[ref]} does not see both bar targets"))
    o = Observations.build(names, obs.image_sizes, rows)
    cam_ids = sorted(cams)
    cmap = {c: i for i, c in enumerate(cam_ids)}
    pids = sorted(set(int(i) for i in o.point))
    pmap = {p: i for i, p in enumerate(pids)}
    pts = np.zeros((len(pids), 3))
    for p in pids:
        sel = np.flatnonzero(o.point == p)
        if len(sel) >= 2:
            pts[pmap[p]] = O.triangulate([cams[int(o.cam[s])] for s in sel], o.uv[sel])
    dist = np.array(
        [[pmap[2 * f], pmap[2 * f + 1]] for f in frames if 2 * f in pmap and 2 * f + 1 in pmap], np.int64
    ).reshape(-1, 2)
    problem = BundleProblem(
        tuple(cams[c] for c in cam_ids),
        np.array([cmap[int(c)] for c in o.cam], np.int64),
        -np.ones(len(o.cam), np.int64),
        np.array([pmap[int(p)] for p in o.point], np.int64),
        o.uv,
        pts,
        np.zeros(len(pids), bool),
        free=tuple(free),
        camera_fixed=np.array([c == ref for c in cam_ids]),
        distances=dist,
        distance_mm=np.full(len(dist), float(length_mm)),
        distance_sigma_mm=sigma_mm,
    )
    bres = adjust(problem, **kw)
    notes = [
        f"datum: exterior orientation of {names[ref]} held, scale from {len(dist)} bar lengths of {length_mm} mm "
        f"(σ {sigma_mm} mm)"
    ]
    if len(bres.distance_residuals_mm):
        notes.append(f"bar length residuals: RMS {np.sqrt(np.mean(bres.distance_residuals_mm**2)):.4f} mm")
    return _finish(bres, o, cam_ids, pids, f"reference bar {length_mm} mm", skipped, notes=notes)
