"""Measurement of calibration targets in images (thesis 8.1.1, A.2.2, B.4).

- coded targets: OpenCV ArUco markers (identification + approximate corners);
- plain circular targets: intensity-weighted centroid of the background-subtracted blob, found near
  a predicted position (identification from the coded targets), checked by an ellipse fit;
- ChArUco chessboard corners (OpenCV ≥ 4.7 ``CharucoDetector``, sub-pixel saddle points);
- reference bar: the two bright blobs of the bar targets in every frame.
Pixels in the OpenCV convention (integers are pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

CIRCLE_ID_BASE = 100_000


def aruco_dictionary(name: str):
    """OpenCV predefined ArUco dictionary by name (``DICT_4X4_250``, ``4X4_250``, ...)."""
    key = str(name).upper()
    key = key if key.startswith("DICT_") else "DICT_" + key
    if not hasattr(cv2.aruco, key):
        raise InputError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_250, DICT_5X5_100)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


@dataclass(frozen=True)
class FieldPoints:
    """Reference field table: ids (int64), XYZ [mm], kind ('corner' | 'centre' | 'circle'), role ('control' |
    'check')."""

    ids: np.ndarray
    xyz_mm: np.ndarray
    kind: np.ndarray
    role: np.ndarray
    dictionary: str = "DICT_4X4_250"

    @property
    def size_mm(self) -> float:
        return float(np.linalg.norm(self.xyz_mm.max(0) - self.xyz_mm.min(0)))

    def lookup(self) -> dict:
        return {int(i): k for k, i in enumerate(self.ids)}

    def with_check_points(self, check_ids) -> FieldPoints:
        role = self.role.copy()
        lut = self.lookup()
        for i in check_ids:
            if int(i) not in lut:
                raise InputError(f"check point id {i} is not in the reference field")
            role[lut[int(i)]] = "check"
        return FieldPoints(self.ids, self.xyz_mm, self.kind, role, self.dictionary)


def read_reference_field(path, dictionary: str = "DICT_4X4_250") -> FieldPoints:
    """``reference_field.csv``: columns id, X, Y, Z [mm]; optional kind (corner = ArUco corner 4·marker+k,
    centre = ArUco marker centre id, circle = plain circle) and role (control | check)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"reference field file not found: {path}")
    try:
        df = pd.read_csv(path)
    except Exception as exc:  # pandas raises many types
        raise InputError(f"{path}: cannot read CSV ({exc})") from None
    cols = {c.strip().lower(): c for c in df.columns}
    for need in ("id", "x", "y", "z"):
        if need not in cols:
            raise InputError(f"{path}: missing column {need!r} (need id, X, Y, Z [mm])")
    ids = pd.to_numeric(df[cols["id"]], errors="coerce")
    xyz = df[[cols["x"], cols["y"], cols["z"]]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    if ids.isna().any() or not np.isfinite(xyz).all():
        bad = int(np.flatnonzero(ids.isna().to_numpy() | ~np.isfinite(xyz).all(1))[0])
        raise InputError(f"{path}: row {bad + 2} has a non-numeric id or coordinate")
    ids = ids.to_numpy().astype(np.int64)
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise InputError(f"{path}: duplicate point ids {uniq[counts > 1][:10].tolist()}")
    if "kind" in cols:
        kind = df[cols["kind"]].astype(str).str.strip().str.lower().to_numpy()
        bad = set(kind) - {"corner", "centre", "center", "circle"}
        if bad:
            raise InputError(f"{path}: unknown kind(s) {sorted(bad)} (corner, centre, circle)")
        kind = np.where(kind == "center", "centre", kind)
    else:
        kind = np.where(ids >= CIRCLE_ID_BASE, "circle", "corner")
    role = (
        df[cols["role"]].astype(str).str.strip().str.lower().to_numpy()
        if "role" in cols
        else np.full(len(ids), "control")
    )
    if set(role) - {"control", "check"}:
        raise InputError(f"{path}: role must be control or check")
    if len(ids) < 6:
        raise InputError(f"{path}: only {len(ids)} points; a reference field needs at least 6")
    return FieldPoints(ids, xyz, kind.astype(object), role.astype(object), dictionary)


def _aruco_detector(dictionary):
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(dictionary, p)


def detect_markers(image: np.ndarray, dictionary, return_duplicates: bool = False):
    """ArUco markers: ids (m,) int64 and corners (m, 4, 2) [px]; ids seen twice in one image are dropped
    (and returned as a third value when ``return_duplicates``)."""
    img = _grey(image)
    det = _aruco_detector(dictionary if not isinstance(dictionary, str) else aruco_dictionary(dictionary))
    corners, ids, _ = det.detectMarkers(img)
    if ids is None or len(ids) == 0:
        out = (np.zeros(0, np.int64), np.zeros((0, 4, 2)))
        return (*out, np.zeros(0, np.int64)) if return_duplicates else out
    ids = ids.ravel().astype(np.int64)
    c = np.array([np.asarray(x, float).reshape(4, 2) for x in corners])
    u, cnt = np.unique(ids, return_counts=True)
    dup = u[cnt > 1]
    keep = ~np.isin(ids, dup)
    return (ids[keep], c[keep], dup) if return_duplicates else (ids[keep], c[keep])


def marker_points(ids, corners, field: FieldPoints):
    """Image points of the field's corner/centre points from detected markers: (point ids, uv (n, 2))."""
    lut = field.lookup()
    out_id, out_uv = [], []
    for mid, cs in zip(ids, corners):
        for k in range(4):
            pid = 4 * int(mid) + k
            if pid in lut and field.kind[lut[pid]] == "corner":
                out_id.append(pid)
                out_uv.append(cs[k])
        if int(mid) in lut and field.kind[lut[int(mid)]] == "centre":
            # intersection of the diagonals: the projective image of the centre
            p0, p1, p2, p3 = cs
            A = np.column_stack([p2 - p0, p1 - p3])
            try:
                s = np.linalg.solve(A, p1 - p0)
            except np.linalg.LinAlgError:
                continue
            out_id.append(int(mid))
            out_uv.append(p0 + s[0] * (p2 - p0))
    return np.array(out_id, np.int64), np.array(out_uv, float).reshape(-1, 2)


def _grey(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise InputError(f"expected a grey or colour image, got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def measure_circle(image: np.ndarray, uv_pred, max_radius_px: float = 40.0, start_half_px: float = 6.0):
    """Sub-pixel centre of the bright circular target under ``uv_pred`` [px]: (uv (2,), status).

    See :func:`_measure_circle` (status 0 ok, 1 outside the image, 2 no bright blob, 3 not a round target).
    """
    uv, st, _ = _measure_circle(image, uv_pred, max_radius_px, start_half_px)
    return uv, st


def _measure_circle(image: np.ndarray, uv_pred, max_radius_px: float = 40.0, start_half_px: float = 6.0):
    """Sub-pixel centre of the bright circular target under ``uv_pred`` [px] (thesis B.4: signalized points).

    In a window that grows until it holds the whole blob: threshold halfway between the local dark
    and bright levels, take the connected blob containing the prediction (or within 2 px of it), an
    intensity-weighted centroid over the blob dilated by 2 px with the surrounding background (median
    of a ring) subtracted. The blob must be roughly elliptic (ellipse-fit axis ratio ≥ 0.3).
    Returns (uv (2,), status): 0 ok, 1 outside the image, 2 no bright blob there, 3 not a round
    target (too large or too elongated).
    """
    img = np.asarray(image, float)
    h, w = img.shape
    u0, v0 = float(uv_pred[0]), float(uv_pred[1])
    if not (np.isfinite(u0) and np.isfinite(v0)):
        return np.array([np.nan, np.nan]), 1, 0.0
    half = int(max(3, start_half_px))
    nan2 = np.array([np.nan, np.nan])
    best = -1
    while True:
        i0, i1 = int(round(v0)) - half, int(round(v0)) + half + 1
        j0, j1 = int(round(u0)) - half, int(round(u0)) + half + 1
        if i0 < 0 or j0 < 0 or i1 > h or j1 > w:
            if half <= int(max(3, start_half_px)):
                return nan2, 1, 0.0
            return nan2, (3 if best > 0 else 2), 0.0  # grew to the image border without isolating a target
        win = img[i0:i1, j0:j1]
        lo, hi = np.percentile(win, 2), np.percentile(win, 99.5)
        touches = True
        best = -1
        if hi - lo >= 20:
            mask = (win > 0.5 * (lo + hi)).astype(np.uint8)
            n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            ci, cj = half, half
            best = int(lab[ci, cj])
            if best == 0:
                sub = lab[ci - 2 : ci + 3, cj - 2 : cj + 3]
                if sub.max() > 0:
                    yy, xx = np.nonzero(sub)
                    k = np.argmin((yy - 2) ** 2 + (xx - 2) ** 2)
                    best = int(sub[yy[k], xx[k]])
            if best > 0:
                x, y, bw, bh = stats[best, :4]
                touches = x <= 1 or y <= 1 or x + bw >= win.shape[1] - 1 or y + bh >= win.shape[0] - 1
            elif half >= 2 * start_half_px:
                return nan2, 2, 0.0
        if not touches:
            break
        if half >= max_radius_px:
            return nan2, (3 if best > 0 else 2), 0.0
        half = int(np.ceil(half * 1.6))
    blob = (lab == best).astype(np.uint8)
    cnts, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if len(cnts[0]) >= 5:
        (_, _), (a, b), _ = cv2.fitEllipse(cnts[0])
        area = float(blob.sum())
        if min(a, b) < 0.3 * max(a, b) or (area > 30 and abs(area - np.pi * a * b / 4.0) > 0.12 * area + 3.0):
            return nan2, 3, 0.0
        hull = cv2.convexHull(cnts[0])
        if area > 30 and cv2.contourArea(hull) > 1.12 * cv2.contourArea(cnts[0]) + 3.0:
            return nan2, 3, 0.0
    # the blob's blurred edge (2 px), but not the edges of neighbouring bright regions (panel, other targets)
    other = cv2.dilate(((lab > 0) & (lab != best)).astype(np.uint8), np.ones((3, 3), np.uint8))
    big = cv2.dilate(blob, np.ones((5, 5), np.uint8)) & (1 - other)
    ring = cv2.dilate(big, np.ones((5, 5), np.uint8)) & (1 - big) & (lab == 0).astype(np.uint8) & (1 - other)
    bg = float(np.median(win[ring > 0])) if ring.any() else lo
    wgt = np.where(big > 0, np.maximum(win - bg, 0.0), 0.0)
    tot = wgt.sum()
    if tot <= 0:
        return nan2, 2, 0.0
    yy, xx = np.mgrid[0 : win.shape[0], 0 : win.shape[1]]
    uv = np.array([(wgt * xx).sum() / tot + j0, (wgt * yy).sum() / tot + i0])
    if np.hypot(uv[0] - u0, uv[1] - v0) > np.sqrt(blob.sum() / np.pi) + 2.0:
        return nan2, 3, 0.0  # the prediction was not on this target
    return uv, 0, float(blob.sum())


def measure_circles(image: np.ndarray, uv_pred: np.ndarray, max_radius_px: float = 40.0, return_area: bool = False):
    """:func:`measure_circle` for many predictions: uv (n, 2), status (n,) int [, blob area (n,) px²]."""
    uvp = np.asarray(uv_pred, float).reshape(-1, 2)
    img = np.asarray(_grey(image), float)
    out = np.full((len(uvp), 2), np.nan)
    st = np.zeros(len(uvp), np.int64)
    area = np.zeros(len(uvp))
    for k, p in enumerate(uvp):
        out[k], st[k], area[k] = _measure_circle(img, p, max_radius_px)
    return (out, st, area) if return_area else (out, st)


def detect_charuco(image: np.ndarray, board) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco chessboard corners: ids (n,) int64 (OpenCV's corner index) and uv (n, 2) [px]."""
    det = cv2.aruco.CharucoDetector(board)
    cc, ci, _, _ = det.detectBoard(_grey(image))
    if ci is None or len(ci) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    return ci.ravel().astype(np.int64), np.asarray(cc, float).reshape(-1, 2)


def charuco_board(cols: int, rows: int, square_mm: float, marker_mm: float, dictionary: str):
    """OpenCV ``CharucoBoard``; a clear InputError for an impossible spec."""
    if cols < 2 or rows < 2 or not (0 < marker_mm < square_mm):
        raise InputError(
            f"ChArUco spec {cols}x{rows},{square_mm},{marker_mm}: need cols, rows >= 2 and 0 < marker < square [mm]"
        )
    d = aruco_dictionary(dictionary)
    n_markers = (cols * rows) // 2
    n_dict = d.bytesList.shape[0]
    if n_markers > n_dict:
        raise InputError(f"ChArUco {cols}x{rows} needs {n_markers} markers but {dictionary} has only {n_dict}")
    return cv2.aruco.CharucoBoard((int(cols), int(rows)), float(square_mm), float(marker_mm), d)


def detect_bright_blobs(
    image: np.ndarray, min_area_px: float = 4.0, max_area_px: float = 5000.0, min_contrast: float = 40.0
):
    """Bright round blobs (bar targets): centres (k, 2) [px] by background-subtracted intensity centroid,
    sorted by decreasing area, and their areas [px²]. Threshold halfway between background and peak."""
    img = _grey(image).astype(float)
    bg = float(np.median(img))
    peak = float(np.percentile(img, 99.99))
    if peak - bg < min_contrast:
        return np.zeros((0, 2)), np.zeros(0)
    mask = (img > 0.5 * (bg + peak)).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out, areas = [], []
    for k in range(1, n):
        a = stats[k, cv2.CC_STAT_AREA]
        if a < min_area_px or a > max_area_px:
            continue
        x, y, bw, bh = stats[k, :4]
        if max(bw, bh) > 3.0 * min(bw, bh) + 2:
            continue
        cx, cy = cents[k]
        seed = (cx, cy) if lab[int(round(cy)), int(round(cx))] == k else (x + bw / 2.0, y + bh / 2.0)
        uv, st = measure_circle(img, seed, max_radius_px=2 * max(bw, bh) + 10, start_half_px=0.5 * max(bw, bh) + 3)
        if st == 0:
            out.append(uv)
            areas.append(a)
    if not out:
        return np.zeros((0, 2)), np.zeros(0)
    order = np.argsort(areas)[::-1]
    return np.array(out)[order], np.array(areas, float)[order]


def plane_normals(xyz_mm: np.ndarray, k: int = 8, max_flatness: float = 0.02) -> np.ndarray:
    """Unit normals (n, 3) of the local plane through each point and its nearest neighbours (k, or fewer
    down to 4 where k span two planes); NaN where no planar, non-collinear neighbourhood is found
    (smallest/largest singular value > ``max_flatness``)."""
    from scipy.spatial import cKDTree

    X = np.asarray(xyz_mm, float).reshape(-1, 3)
    out = np.full(X.shape, np.nan)
    if len(X) < 4:
        return out
    _, idx = cKDTree(X).query(X, k=min(k + 1, len(X)))
    for i, nb in enumerate(idx):
        # fewer neighbours where the neighbourhood spans two planes (edges of a panel)
        for kk in range(len(nb), 4, -1):
            P = X[nb[:kk]] - X[nb[:kk]].mean(0)
            _, s, vt = np.linalg.svd(P, full_matrices=False)
            if s[0] > 0 and s[1] > 0.2 * s[0] and s[2] / s[0] <= max_flatness:
                out[i] = vt[2]
                break
    return out


def eccentricity_px(cam, centre_mm, normal, radius_mm: float, n: int = 96) -> np.ndarray:
    """Image of the area centroid of a projected disc minus the image of its centre (2,) [px].

    The intensity centroid of a circular target measures the centroid of its image ellipse, which is
    not the image of the circle's centre under perspective (eccentricity error; Ahn et al. 1999).
    """
    C = np.asarray(centre_mm, float)
    nrm = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(nrm, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.1:
        e1 = np.cross(nrm, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nrm, e1)
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    P = C + radius_mm * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)

    uv = cam.project(P)
    c = cam.project(C[None])[0]
    x, y = uv[:, 0] - c[0], uv[:, 1] - c[1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    A = cross.sum() / 2.0
    if not np.isfinite(A) or abs(A) < 1e-12:
        return np.zeros(2)
    return np.array([((x + xn) * cross).sum() / (6 * A), ((y + yn) * cross).sum() / (6 * A)])
