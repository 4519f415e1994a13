"""The session layer of calibration: a target specification and a session folder → :class:`CalibrationResult`.

``calibrate_session(folder, target)`` measures the target in every image (coded reference field,
ChArUco board, chessboard or reference bar), computes the approximate orientations itself (no ω φ κ
to guess), runs the self-calibrating bundle adjustment and returns a :class:`CalibrationResult` that
tells the user what was determined and how well (thesis 8.1.1, 8.2.1, B.4). Only this module and the
target modules under it open session folders; ``core`` holds the observations, the result and the
adjustments.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

from . import measure as M
from .bundle import DEFAULT_FREE
from .chessboard import Chessboard, ChessboardOptions, calibrate_chessboard, parse_chessboard
from .core import CalibrationResult, Observations, approximate_rigid, calibrate_bar, calibrate_rigid, detect_in_session

# ---------------------------------------------------------------------------------------------
# target specification


@dataclass(frozen=True)
class TargetSpec:
    """kind 'field' (FieldPoints), 'charuco' (cols, rows, square_mm, marker_mm, dictionary), 'chessboard'
    (:class:`~dapuzzo_nb.calibration.chessboard.Chessboard`) or 'bar' (length_mm)."""

    kind: str
    field: M.FieldPoints | None = None
    charuco: tuple | None = None
    chessboard: Chessboard | None = None
    bar_length_mm: float | None = None
    bar_sigma_mm: float = 0.01
    charuco_legacy: bool = False  # OpenCV < 4.6 board layout (even row counts)

    def describe(self) -> str:
        if self.kind == "field":
            return f"reference field, {len(self.field.ids)} points, size {self.field.size_mm:.1f} mm"
        if self.kind == "charuco":
            c, r, s, m, d = self.charuco
            return f"ChArUco {c}x{r}, square {s} mm, marker {m} mm, {d}"
        if self.kind == "chessboard":
            return self.chessboard.describe()
        return f"reference bar {self.bar_length_mm} mm"


def parse_target(text: str, session=None) -> TargetSpec:
    """``field:FILE`` | ``charuco:COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY[,legacy]`` |
    ``chessboard:COLSxROWS,SQUARE_MM`` (inner corners) | ``bar:LENGTH_MM``."""
    kind, _, arg = str(text).partition(":")
    kind = kind.strip().lower()
    if kind == "field":
        path = Path(arg or "reference_field.csv")
        if not path.is_absolute() and session is not None and not path.exists():
            path = Path(session) / path
        return TargetSpec("field", field=M.read_reference_field(path))
    if kind == "charuco":
        m = re.fullmatch(
            r"\s*(\d+)\s*[xX]\s*(\d+)\s*,\s*([\d.eE+-]+)\s*,\s*([\d.eE+-]+)\s*(?:,\s*(\w+))?\s*(,\s*legacy\s*)?",
            arg,
            flags=re.IGNORECASE,
        )
        if not m:
            raise InputError(
                f"--target {text!r}: expected charuco:COLSxROWS,SQUARE_MM,MARKER_MM,DICTIONARY (e.g. "
                "charuco:7x5,30,22,DICT_4X4_250)"
            )
        cols, rows, sq, mk, d = int(m[1]), int(m[2]), float(m[3]), float(m[4]), (m[5] or "DICT_4X4_250")
        M.charuco_board(cols, rows, sq, mk, d)  # validates
        dname = d.upper() if d.upper().startswith("DICT_") else "DICT_" + d.upper()
        return TargetSpec("charuco", charuco=(cols, rows, sq, mk, dname), charuco_legacy=bool(m[6]))
    if kind == "chessboard":
        return TargetSpec("chessboard", chessboard=parse_chessboard(arg, text))
    if kind == "bar":
        try:
            L = float(arg)
        except ValueError:
            raise InputError(f"--target {text!r}: expected bar:LENGTH_MM") from None
        if not L > 0:
            raise InputError(f"--target {text!r}: the bar length must be positive [mm]")
        return TargetSpec("bar", bar_length_mm=L)
    raise InputError(f"--target {text!r}: kind must be field, charuco, chessboard or bar")


# ---------------------------------------------------------------------------------------------
# sessions


def measure_charuco(folder, spec: TargetSpec):
    """ChArUco corners in every image: (Observations, local board coordinates {id: xyz [mm]})."""
    cols, rows_, sq, mk, d = spec.charuco
    board = M.charuco_board(cols, rows_, sq, mk, d)
    if spec.charuco_legacy:
        board.setLegacyPattern(True)
    local = {i: np.asarray(x, float) for i, x in enumerate(board.getChessboardCorners())}

    def detect(img, name, f, skipped):
        ids, uv = M.detect_charuco(img, board)
        return (ids, uv) if len(ids) >= 6 else f"board not seen ({len(ids)} corners)"

    names, rows, skipped, sizes, _ = detect_in_session(folder, detect)
    if not rows:
        raise InputError(
            f"{folder}: no ChArUco corners found in any image; check COLSxROWS, the dictionary ({d}) and the images"
        )
    return Observations.build(names, sizes, rows, skipped), local


def measure_field(folder, spec: TargetSpec, pixel_mm, focal_mm=None, initial=None):
    """Coded targets, approximate orientation, then the circular targets identified by back-projection."""
    fp = spec.field
    dictionary = M.aruco_dictionary(fp.dictionary)

    def detect(img, name, f, skipped):
        ids, corners, dup = M.detect_markers(img, dictionary, return_duplicates=True)
        if len(dup):
            skipped.append((name, f, f"duplicate code(s) {dup.tolist()} in one image: those markers ignored"))
        pid, uv = M.marker_points(ids, corners, fp)
        return (pid, uv) if len(pid) >= 6 else f"too few coded targets identified ({len(pid)} points)"

    names, rows, skipped, sizes, images = detect_in_session(folder, detect, keep_images=True)
    if not rows:
        raise InputError(f"{folder}: no coded targets of the field found in any image (dictionary {fp.dictionary})")
    obs = Observations.build(names, sizes, rows, skipped)
    local = {int(i): x for i, x in zip(fp.ids, fp.xyz_mm)}
    coded = {i: x for i, x in local.items() if fp.kind[fp.lookup()[i]] != "circle"}
    cams, poses, ref, sk2 = approximate_rigid(obs, coded, pixel_mm, focal_mm, initial)
    circ = np.flatnonzero(fp.kind == "circle")
    if len(circ) == 0 or not cams:
        return obs, local, sk2, np.zeros(len(obs.cam))
    rows2 = list(rows)
    areas = []
    for (c, f), img in images.items():
        if c not in cams or f not in poses:
            continue
        R, t = poses[f]
        X = fp.xyz_mm[circ] @ R.T + t
        cam = cams[c]
        uvp = cam.project(X)
        vis = cam.in_image(uvp, 3) & (cam.depth(X) > 0)
        if not vis.any():
            continue
        uv, st, area = M.measure_circles(
            img, uvp[vis], max_radius_px=max(40.0, 0.08 * max(img.shape)), return_area=True
        )
        ok = st == 0
        rows2.append((c, f, fp.ids[circ][vis][ok], uv[ok]))
        areas.append(area[ok])
    obs2 = Observations.build(names, sizes, rows2, skipped)
    area_all = np.concatenate([np.zeros(len(obs.cam))] + areas) if areas else np.zeros(len(obs2.cam))
    return obs2, local, sk2, area_all


def _correct_eccentricity(obs: Observations, area: np.ndarray, fp: M.FieldPoints, res: CalibrationResult):
    """Observations of circles with the eccentricity (centroid − image of the centre) removed, using the
    adjusted cameras and target poses of a first adjustment."""
    normals = M.plane_normals(fp.xyz_mm)
    lut = fp.lookup()
    cams = {c.name: c for c in res.cameras}
    frames = res.extras.get("frames", [])
    pose = {f: (res.extras["poses_R"][k], res.extras["poses_t"][k]) for k, f in enumerate(frames)}
    circ = np.array([fp.kind[lut[int(i)]] == "circle" if int(i) in lut else False for i in obs.point])
    # radius per point from the blob areas: area ≈ π r² (f/Z)² cos θ
    r_est = {}
    for i in np.flatnonzero(circ & (area > 0)):
        name = obs.camera_names[obs.cam[i]]
        j = lut[int(obs.point[i])]
        if name not in cams or int(obs.frame[i]) not in pose or not np.isfinite(normals[j]).all():
            continue
        cam = cams[name]
        R, t = pose[int(obs.frame[i])]
        X = R @ fp.xyz_mm[j] + t
        n = R @ normals[j]
        d = X - cam.projection_centre_mm
        cos_t = abs(n @ d) / np.linalg.norm(d)
        Z = float(cam.depth(X[None])[0])
        if cos_t > 0.2 and Z > 0:
            r_est.setdefault(j, []).append(np.sqrt(area[i] / (np.pi * cos_t)) * Z / cam.focal_px[0])
    if not r_est:
        return None, "eccentricity of the circular targets not corrected (no planar neighbourhoods)"
    radius = {j: float(np.median(v)) for j, v in r_est.items()}
    uv = obs.uv.copy()
    n_corr = 0
    for i in np.flatnonzero(circ):
        j = lut[int(obs.point[i])]
        name = obs.camera_names[obs.cam[i]]
        if j not in radius or name not in cams or int(obs.frame[i]) not in pose:
            continue
        R, t = pose[int(obs.frame[i])]
        uv[i] -= M.eccentricity_px(cams[name], R @ fp.xyz_mm[j] + t, R @ normals[j], radius[j])
        n_corr += 1
    med_r = float(np.median(list(radius.values())))
    obs_c = Observations(obs.camera_names, obs.image_sizes, obs.cam, obs.frame, obs.point, uv, obs.skipped)
    return (
        obs_c,
        f"eccentricity of {n_corr} circle observations corrected (median target radius from the blobs {med_r:.2f} mm)",
    )


def calibrate_session(
    folder,
    target: TargetSpec | str,
    *,
    free=DEFAULT_FREE,
    pixel_um: float | None = None,
    focal_mm: float | None = None,
    initial=None,
    check_ids=(),
    correct_eccentricity: bool = True,
    chessboard: ChessboardOptions | None = None,
) -> CalibrationResult:
    """Calibrate the cameras of a session folder (images/<camera>/<frame:06d>.png) from a target.

    pixel_um: pixel size [µm] (default: from ``initial`` cameras, else 7.4 µm, as the thesis cameras);
    focal_mm: approximate camera constant (needed by the bar method without ``initial``);
    initial: {camera name: Camera} approximations (e.g. a previous calibration.toml);
    check_ids: field points held out of the adjustment and reported as check points;
    chessboard: options of the chessboard target (detector, blur rule; default ``ChessboardOptions()``);
    correct_eccentricity: for circular targets, remove the perspective offset of the blob centroid
    (disc normal from the neighbouring field points, radius from the blob areas) and adjust again.
    """
    folder = Path(folder)
    spec = parse_target(target, folder) if isinstance(target, str) else target
    if initial is not None and not isinstance(initial, dict):
        initial = {c.name: c for c in initial}
    if pixel_um is not None:
        if not pixel_um > 0:
            raise InputError(f"--pixel-um must be positive, got {pixel_um}")
        pixel_mm = (pixel_um / 1000.0, pixel_um / 1000.0)
    elif initial:
        pixel_mm = next(iter(initial.values())).pixel_mm
    else:
        pixel_mm = (0.0074, 0.0074)
    if spec.kind == "chessboard":
        return calibrate_chessboard(
            folder,
            spec.chessboard,
            pixel_mm,
            free=free,
            focal_mm=focal_mm,
            initial=initial,
            options=chessboard or ChessboardOptions(),
        )
    if spec.kind == "charuco":
        obs, local = measure_charuco(folder, spec)
        return calibrate_rigid(
            obs, local, pixel_mm, free=free, focal_mm=focal_mm, initial=initial, target=spec.describe(), jackknife=True
        )
    if spec.kind == "field":
        fp = spec.field
        if len(check_ids):
            fp = fp.with_check_points(check_ids)
            spec = TargetSpec("field", field=fp)
        obs, local, sk, area = measure_field(folder, spec, pixel_mm, focal_mm, initial)
        has_circ = (fp.kind == "circle").any() and np.isin(obs.point, fp.ids[fp.kind == "circle"]).sum() >= 20
        adjust_ids = fp.ids[fp.kind == "circle"] if has_circ else None
        checks = fp.ids[fp.role == "check"]
        notes = [
            "adjusted on the circular targets; coded targets used for identification and approximations"
            if has_circ
            else "adjusted on the coded target corners"
        ]
        res = calibrate_rigid(
            obs,
            local,
            pixel_mm,
            free=free,
            focal_mm=focal_mm,
            initial=initial,
            target=spec.describe(),
            adjust_ids=adjust_ids,
            check_ids=checks,
        )
        if has_circ and correct_eccentricity:
            obs_c, msg = _correct_eccentricity(obs, area, fp, res)
            if obs_c is not None:
                res = calibrate_rigid(
                    obs_c,
                    local,
                    pixel_mm,
                    free=free,
                    initial={c.name: c for c in res.cameras},
                    target=spec.describe(),
                    adjust_ids=adjust_ids,
                    check_ids=checks,
                )
            notes.append(msg)
        return replace(res, notes=res.notes + tuple(notes))
    # bar
    if focal_mm is None and not initial:
        raise InputError(
            "the bar method needs an approximate focal length: give --focal-mm (or an initial calibration.toml)"
        )

    def detect(img, name, f, skipped):
        uv, _ = M.detect_bright_blobs(img)
        return (np.array([0, 1]), uv) if len(uv) == 2 else f"{len(uv)} bright targets found (need exactly 2)"

    names, rows, skipped, sizes, _ = detect_in_session(folder, detect)
    if not rows:
        raise InputError(f"{folder}: the bar targets were not found in any image")
    obs = Observations.build(names, sizes, rows, skipped)
    return calibrate_bar(
        obs, spec.bar_length_mm, pixel_mm, focal_mm, free=free, initial=initial, sigma_mm=spec.bar_sigma_mm
    )
