"""Synthetic calibration targets: coded reference field, ChArUco board, chessboard, reference bar (thesis 8.1.1, B.4).

A ray tracer, independent of any other renderer: for every (supersampled) pixel the ray of
:meth:`Camera.rays` (distortion exact) is intersected with textured planes (reference field, board)
or bright spheres (bar targets); then an optical blur, Gaussian noise of known σ [grey levels] and
8-bit quantisation. Object space in mm. Texture pixel centres are integers, so a texture of
``s`` px/mm maps local (x, y) [mm] to texture (x·s − 0.5, y·s − 0.5) (OpenCV ``generateImage``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numba import njit, prange

from dapuzzo_nb.camera import Camera, rotation_from_angles, write_calibration
from dapuzzo_nb.errors import InputError

CIRCLE_ID_BASE = 100_000  # ids of plain circular targets; ArUco marker corners are 4·marker_id + k


@dataclass(frozen=True)
class Panel:
    """A textured plane: origin [mm] (texture top-left corner), unit axes ex (texture x), ey (texture y, down)."""

    origin_mm: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    texture: np.ndarray  # float64 grey levels (h, w)
    px_per_mm: float

    def to_world(self, xy_mm) -> np.ndarray:
        xy = np.asarray(xy_mm, float).reshape(-1, 2)
        return self.origin_mm + xy[:, :1] * self.ex + xy[:, 1:2] * self.ey


@dataclass(frozen=True)
class ReferenceField:
    """Coded 3-D reference field: panels plus the point table (id, XYZ [mm], kind)."""

    panels: tuple[Panel, ...]
    ids: np.ndarray  # int64 (n,)
    xyz_mm: np.ndarray  # (n, 3)
    kind: tuple[str, ...]  # "corner" (ArUco marker corner 4·id+k) or "circle"
    dictionary: str
    circle_radius_mm: float

    @property
    def size_mm(self) -> float:
        """Diagonal of the bounding box of the points [mm]."""
        return float(np.linalg.norm(self.xyz_mm.max(0) - self.xyz_mm.min(0)))

    def write_csv(self, path) -> Path:
        import pandas as pd

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(
            {
                "id": self.ids,
                "X": self.xyz_mm[:, 0],
                "Y": self.xyz_mm[:, 1],
                "Z": self.xyz_mm[:, 2],
                "kind": list(self.kind),
            }
        ).to_csv(path, index=False, float_format="%.6f")
        return path


def aruco_dictionary(name: str):
    """OpenCV predefined dictionary by name, e.g. ``DICT_4X4_250``."""
    key = name if name.startswith("DICT_") else "DICT_" + name
    if not hasattr(cv2.aruco, key):
        raise InputError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_250, DICT_5X5_100)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def _panel_texture(n_cols, n_rows, cell_mm, px_per_mm, dictionary, first_marker_id, circle_radius_mm, pattern):
    """White panel; cells hold either an ArUco marker or a black pad with a white circle."""
    cell_px = int(round(cell_mm * px_per_mm))
    tex = np.full((n_rows * cell_px, n_cols * cell_px), 255.0)
    pad_mm = 0.8 * cell_mm
    pad_px = int(round(pad_mm * px_per_mm))
    off = (cell_px - pad_px) // 2
    marker_id = first_marker_id
    points = []  # (local x, y mm, id, kind)
    yy, xx = np.mgrid[0:pad_px, 0:pad_px]
    ctr = (pad_px - 1) / 2.0
    disc = ((xx - ctr) ** 2 + (yy - ctr) ** 2) <= (circle_radius_mm * px_per_mm) ** 2
    n_circle = 0
    for r in range(n_rows):
        for c in range(n_cols):
            y0 = r * cell_px + off
            x0 = c * cell_px + off
            if pattern(r, c):
                img = cv2.aruco.generateImageMarker(dictionary, marker_id, pad_px, borderBits=1).astype(float)
                tex[y0 : y0 + pad_px, x0 : x0 + pad_px] = img
                # OpenCV corner order: top-left, top-right, bottom-right, bottom-left (outer border corners)
                xs = (x0 / px_per_mm, (x0 + pad_px) / px_per_mm)
                ys = (y0 / px_per_mm, (y0 + pad_px) / px_per_mm)
                for k, (px_, py_) in enumerate(((xs[0], ys[0]), (xs[1], ys[0]), (xs[1], ys[1]), (xs[0], ys[1]))):
                    points.append((px_, py_, 4 * marker_id + k, "corner"))
                marker_id += 1
            else:
                pad = np.zeros((pad_px, pad_px))
                pad[disc] = 255.0
                tex[y0 : y0 + pad_px, x0 : x0 + pad_px] = pad
                cx = (x0 + ctr + 0.5) / px_per_mm
                cy = (y0 + ctr + 0.5) / px_per_mm
                points.append((cx, cy, -1, "circle"))
                n_circle += 1
    return tex, points, marker_id


def reference_field(
    width_mm: float = 300.0,
    height_mm: float = 220.0,
    cell_mm: float = 20.0,
    depth_mm: float = 90.0,
    centre_mm=(0.0, 0.0, 10.0),
    dictionary: str = "DICT_4X4_250",
    px_per_mm: float = 8.0,
) -> ReferenceField:
    """A V-shaped 3-D field (two wings opening towards −Y, like the thesis field of B.4) plus a front panel.

    ArUco markers (codes) alternate with plain white circles on black pads; coordinates [mm] exact.
    The depth variation (``depth_mm``) lets a single image determine the interior orientation.
    """
    d = aruco_dictionary(dictionary)
    centre = np.asarray(centre_mm, float)
    half = width_mm / 2.0
    ang = np.arctan2(depth_mm, half)
    wing_len = np.hypot(half, depth_mm)
    n_cols = max(2, int(wing_len // cell_mm))
    n_rows = max(2, int(height_mm // cell_mm))
    panels = []
    pts_xyz, pts_id, pts_kind = [], [], []
    next_marker = 0
    n_circle = 0
    z_top = centre[2] + n_rows * cell_mm / 2.0
    for side in (-1, 1):
        # wing from the outer edge (x = side·half, y = centre_y − depth) to the spine (x = 0, y = centre_y)
        if side < 0:
            origin = centre + np.array([-half, -depth_mm, 0.0])
            ex = np.array([np.cos(ang), np.sin(ang), 0.0])
        else:
            origin = centre + np.array([0.0, 0.0, 0.0])
            ex = np.array([np.cos(ang), -np.sin(ang), 0.0])
        origin = origin.copy()
        origin[2] = z_top
        # centre the cells along the wing
        slack = wing_len - n_cols * cell_mm
        origin = origin + ex * slack / 2.0
        ey = np.array([0.0, 0.0, -1.0])

        def pattern(r, c, side=side):
            return (r + c + (side > 0)) % 2 == 0

        tex, pts, next_marker = _panel_texture(
            n_cols, n_rows, cell_mm, px_per_mm, d, next_marker, 0.25 * cell_mm, pattern
        )
        panel = Panel(origin, ex, ey, tex, px_per_mm)
        panels.append(panel)
        for x, y, pid, kind in pts:
            pts_xyz.append(panel.to_world((x, y))[0])
            if kind == "circle":
                pid = CIRCLE_ID_BASE + n_circle
                n_circle += 1
            pts_id.append(pid)
            pts_kind.append(kind)
    # a small front panel standing out towards the cameras (more depth), low in the field
    fc, fr = max(2, n_cols // 2), 2
    origin = centre + np.array([-fc * cell_mm / 2.0, -depth_mm - 60.0, -n_rows * cell_mm / 2.0 + fr * cell_mm])
    ex = np.array([1.0, 0.0, 0.0])
    ey = np.array([0.0, 0.0, -1.0])
    tex, pts, next_marker = _panel_texture(
        fc, fr, cell_mm, px_per_mm, d, next_marker, 0.25 * cell_mm, lambda r, c: (r + c) % 2 == 0
    )
    panel = Panel(origin, ex, ey, tex, px_per_mm)
    panels.append(panel)
    for x, y, pid, kind in pts:
        pts_xyz.append(panel.to_world((x, y))[0])
        if kind == "circle":
            pid = CIRCLE_ID_BASE + n_circle
            n_circle += 1
        pts_id.append(pid)
        pts_kind.append(kind)
    return ReferenceField(
        tuple(panels), np.array(pts_id, np.int64), np.array(pts_xyz), tuple(pts_kind), dictionary, 0.25 * cell_mm
    )


@dataclass(frozen=True)
class CharucoSpec:
    """ChArUco board: squares (cols, rows), square and marker size [mm], dictionary name."""

    cols: int = 7
    rows: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_4X4_250"

    def board(self):
        if self.marker_mm >= self.square_mm or self.cols < 2 or self.rows < 2:
            raise InputError(f"ChArUco board spec {self}: need cols, rows >= 2 and marker < square")
        return cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square_mm, self.marker_mm, aruco_dictionary(self.dictionary)
        )

    def corners_mm(self) -> np.ndarray:
        """Chessboard corners in board coordinates (x right, y down on the board, z = 0) [mm], id = row index."""
        return np.asarray(self.board().getChessboardCorners(), float)

    def panel(self, px_per_mm: float = 8.0, margin_mm: float = 10.0) -> Panel:
        """The board texture (white margin) as a panel in board coordinates (origin at the board corner)."""
        b = self.board()
        w = int(round(self.cols * self.square_mm * px_per_mm))
        h = int(round(self.rows * self.square_mm * px_per_mm))
        img = b.generateImage((w, h), marginSize=0, borderBits=1).astype(float)
        m = int(round(margin_mm * px_per_mm))
        img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255.0)
        return Panel(
            np.array([-m / px_per_mm, -m / px_per_mm, 0.0]),
            np.array([1.0, 0, 0]),
            np.array([0, 1.0, 0]),
            img,
            px_per_mm,
        )


def _move_panel(p: Panel, R: np.ndarray, t: np.ndarray) -> Panel:
    return Panel(R @ p.origin_mm + t, R @ p.ex, R @ p.ey, p.texture, p.px_per_mm)


def common_view_point(cameras) -> np.ndarray:
    """Least-squares intersection of the cameras' optical axes [mm]: the centre of their common view."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cameras:
        d = c.viewing_direction
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.projection_centre_mm
    return np.linalg.solve(A, b)


def _board_poses(cameras, n_frames, centre_local, outline_local, margin_px, seed, tilt_deg, spread_mm):
    """Rigid poses (R, t) board → object: the board faces the mean camera position, tilted up to
    ``tilt_deg`` and shifted up to ``spread_mm``; drawn again until the ``outline_local`` points lie
    ``margin_px`` inside every image (a negative margin lets part of the board leave the image)."""
    rng = np.random.default_rng(seed)
    centres = np.array([c.projection_centre_mm for c in cameras])
    target = common_view_point(cameras)
    to_cams = centres.mean(0) - target
    to_cams /= np.linalg.norm(to_cams)
    poses = []
    for _ in range(200 * n_frames):
        if len(poses) == n_frames:
            break
        # board z axis (normal, texture is seen from +z side? the board normal must face the cameras)
        tilt = np.deg2rad(tilt_deg)
        Rt = rotation_from_angles(rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-0.3, 0.3))
        # base orientation: board x → object +X, board y (down on the board) → object −Z, normal → away from cams
        zb = -to_cams  # texture normal ex × ey points away from the cameras
        xb = np.cross((0.0, 0.0, 1.0), -zb)
        xb /= np.linalg.norm(xb)
        yb = np.cross(zb, xb)
        R0 = np.column_stack([xb, yb, zb])
        R = R0 @ Rt
        shift = rng.uniform(-spread_mm, spread_mm, 3)
        t = target + shift - R @ np.asarray(centre_local, float)
        corners = np.asarray(outline_local, float) @ R.T + t
        if not all(c.in_image(c.project(corners), margin_px(c)).all() for c in cameras):
            continue
        poses.append((R, t))
    return poses


def charuco_poses(
    cameras,
    n_frames: int,
    spec: CharucoSpec = CharucoSpec(),
    seed: int = 0,
    tilt_deg: float = 30.0,
    spread_mm: float = 60.0,
):
    """Board poses (R (3, 3), t (3,) [mm]: board → object) moved through the common view of the cameras.

    The board faces the mean camera position, tilted up to ``tilt_deg`` and shifted up to ``spread_mm``;
    part of the board may leave an image (at most half the image size outside).
    """
    w = spec.cols * spec.square_mm
    h = spec.rows * spec.square_mm
    outline = np.array([[0, 0, 0], [w, 0, 0], [0, h, 0], [w, h, 0]], float)
    return _board_poses(
        cameras, n_frames, (w / 2.0, h / 2.0, 0.0), outline, lambda c: -0.5 * min(c.size), seed, tilt_deg, spread_mm
    )


@dataclass(frozen=True)
class ChessboardSpec:
    """A printed chessboard: ``cols`` × ``rows`` inner corners (OpenCV's pattern size), square side [mm].

    Board coordinates [mm]: inner corner (row i, column j) at (j·s, i·s, 0), x along a row, y down the
    board, z = x × y pointing away from the viewer; corner id i·cols + j (OpenCV's order). The square
    diagonally outside corner 0 is black; a white margin of ``margin_squares`` squares surrounds the board.
    """

    cols: int = 9
    rows: int = 6
    square_mm: float = 20.0
    margin_squares: float = 1.0

    def __post_init__(self):
        if self.cols < 2 or self.rows < 2 or not self.square_mm > 0 or self.margin_squares < 0:
            raise InputError(f"chessboard spec {self}: need cols, rows >= 2, square_mm > 0, margin_squares >= 0")

    def corners_mm(self) -> np.ndarray:
        """Inner corners (rows·cols, 3) [mm] in OpenCV's order (row by row)."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([j.ravel(), i.ravel(), np.zeros(j.size)]) * self.square_mm

    def outline_mm(self) -> np.ndarray:
        """The four corners of the printed sheet (board plus white margin) [mm]."""
        s = self.square_mm
        m = s * (1.0 + self.margin_squares)
        x0, y0, x1, y1 = -m, -m, (self.cols - 1) * s + m, (self.rows - 1) * s + m
        return np.array([[x0, y0, 0], [x1, y0, 0], [x0, y1, 0], [x1, y1, 0]], float)

    def panel(self, px_per_mm: float = 8.0) -> Panel:
        """The board texture (black 0, white 255, white margin) as a panel in board coordinates."""
        sq = int(round(self.square_mm * px_per_mm))
        if abs(sq - self.square_mm * px_per_mm) > 1e-9:
            raise InputError(f"chessboard texture: square {self.square_mm} mm is not a whole number of texels")
        m = int(round(self.margin_squares * sq))
        r, c = np.mgrid[0 : self.rows + 1, 0 : self.cols + 1]
        board = np.where((r + c) % 2 == 0, 0.0, 255.0)
        tex = np.kron(board, np.ones((sq, sq)))
        tex = cv2.copyMakeBorder(tex, m, m, m, m, cv2.BORDER_CONSTANT, value=255.0)
        off = (sq + m) / px_per_mm
        return Panel(np.array([-off, -off, 0.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), tex, px_per_mm)


def chessboard_poses(
    cameras,
    n_frames: int,
    spec: ChessboardSpec = ChessboardSpec(),
    seed: int = 0,
    tilt_deg: float = 30.0,
    spread_mm: float = 60.0,
    margin_px: float = 2.0,
):
    """Chessboard poses (R, t: board → object [mm]) with the whole printed sheet ``margin_px`` inside every
    image (a chessboard detector needs the whole board)."""
    ctr = np.array([(spec.cols - 1) * spec.square_mm / 2.0, (spec.rows - 1) * spec.square_mm / 2.0, 0.0])
    return _board_poses(
        cameras, n_frames, ctr, spec.outline_mm(), lambda c: float(margin_px), seed, tilt_deg, spread_mm
    )


def bar_sequence(
    cameras, n_frames: int, length_mm: float = 200.0, seed: int = 0, spread_mm: float = 120.0, margin: float = 10.0
):
    """Reference bar end points (n_frames, 2, 3) [mm] moved and turned through the common view (thesis 8.1.1);
    poses are drawn until both targets are inside every image (``margin`` px)."""
    rng = np.random.default_rng(seed)
    target = common_view_point(cameras)
    out = np.empty((n_frames, 2, 3))
    for f in range(n_frames):
        for _ in range(2000):  # rejection sampling: both targets inside every image
            mid = target + rng.uniform(-spread_mm, spread_mm, 3) * np.array([1.0, 0.8, 0.7])
            d = rng.normal(size=3)
            d[1] *= 0.5  # mostly across the view direction
            d /= np.linalg.norm(d)
            ends = np.array([mid - d * length_mm / 2, mid + d * length_mm / 2])
            if all(c.in_image(c.project(ends), margin).all() for c in cameras):
                break
        out[f] = ends
    return out


# ---------------------------------------------------------------------------------------------
# ray tracing kernels


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _trace_panels(C, rays, origins, exs, eys, texs, shapes, scales, background):
    n = rays.shape[0]
    out = np.empty(n)
    npan = origins.shape[0]
    for i in prange(n):
        best = np.inf
        val = background
        dx, dy, dz = rays[i, 0], rays[i, 1], rays[i, 2]
        for p in range(npan):
            nx = exs[p, 1] * eys[p, 2] - exs[p, 2] * eys[p, 1]
            ny = exs[p, 2] * eys[p, 0] - exs[p, 0] * eys[p, 2]
            nz = exs[p, 0] * eys[p, 1] - exs[p, 1] * eys[p, 0]
            den = dx * nx + dy * ny + dz * nz
            if abs(den) < 1e-12:
                continue
            t = ((origins[p, 0] - C[0]) * nx + (origins[p, 1] - C[1]) * ny + (origins[p, 2] - C[2]) * nz) / den
            if t <= 0.0 or t >= best:
                continue
            qx = C[0] + t * dx - origins[p, 0]
            qy = C[1] + t * dy - origins[p, 1]
            qz = C[2] + t * dz - origins[p, 2]
            lx = qx * exs[p, 0] + qy * exs[p, 1] + qz * exs[p, 2]
            ly = qx * eys[p, 0] + qy * eys[p, 1] + qz * eys[p, 2]
            tu = lx * scales[p] - 0.5
            tv = ly * scales[p] - 0.5
            h = shapes[p, 0]
            w = shapes[p, 1]
            if tu < 0.0 or tv < 0.0 or tu > w - 1.0 or tv > h - 1.0:
                continue
            i0 = int(tv)
            j0 = int(tu)
            if i0 >= h - 1:
                i0 = h - 2
            if j0 >= w - 1:
                j0 = w - 2
            fy = tv - i0
            fx = tu - j0
            g = (
                texs[p, i0, j0] * (1 - fx) * (1 - fy)
                + texs[p, i0, j0 + 1] * fx * (1 - fy)
                + texs[p, i0 + 1, j0] * (1 - fx) * fy
                + texs[p, i0 + 1, j0 + 1] * fx * fy
            )
            best = t
            val = g
        out[i] = val
    return out


@njit(cache=True, nogil=True, fastmath=False)
def _trace_spheres(C, rays, centres, radii, grey, background):
    n = rays.shape[0]
    out = np.empty(n)
    for i in range(n):
        best = np.inf
        val = background
        for s in range(centres.shape[0]):
            ox = C[0] - centres[s, 0]
            oy = C[1] - centres[s, 1]
            oz = C[2] - centres[s, 2]
            bq = ox * rays[i, 0] + oy * rays[i, 1] + oz * rays[i, 2]
            cq = ox * ox + oy * oy + oz * oz - radii[s] * radii[s]
            disc = bq * bq - cq
            if disc < 0.0:
                continue
            t = -bq - np.sqrt(disc)
            if 0.0 < t < best:
                best = t
                val = grey[s]
        out[i] = val
    return out


def _subpixel_rays(cam: Camera, supersample: int) -> np.ndarray:
    w, h = cam.size
    s = int(supersample)
    offs = (np.arange(s) + 0.5) / s - 0.5
    u = (np.arange(w)[None, :, None, None] + offs[None, None, None, :]) + 0 * offs[None, None, :, None]
    v = (np.arange(h)[:, None, None, None] + offs[None, None, :, None]) + 0 * offs[None, None, None, :]
    uu = np.broadcast_to(u, (h, w, s, s)).ravel()
    vv = np.broadcast_to(v, (h, w, s, s)).ravel()
    return cam.rays(np.column_stack([uu, vv]))


def _finish(values, cam, supersample, blur_px, noise_sigma, rng):
    w, h = cam.size
    s = int(supersample)
    img = values.reshape(h, w, s * s).mean(axis=2)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_panels(
    cam: Camera,
    panels,
    *,
    supersample: int = 4,
    blur_px: float = 0.5,
    noise_sigma: float = 2.0,
    background: float = 90.0,
    rng=None,
) -> np.ndarray:
    """8-bit grey image of textured planes seen by ``cam`` (supersampled, blurred σ=blur_px, noise σ [grey])."""
    rng = np.random.default_rng(rng)
    rays = _subpixel_rays(cam, supersample)
    hmax = max(p.texture.shape[0] for p in panels)
    wmax = max(p.texture.shape[1] for p in panels)
    texs = np.zeros((len(panels), hmax, wmax))
    shapes = np.zeros((len(panels), 2), np.int64)
    for k, p in enumerate(panels):
        texs[k, : p.texture.shape[0], : p.texture.shape[1]] = p.texture
        shapes[k] = p.texture.shape
    vals = _trace_panels(
        cam.projection_centre_mm,
        rays,
        np.array([p.origin_mm for p in panels]),
        np.array([p.ex for p in panels]),
        np.array([p.ey for p in panels]),
        texs,
        shapes,
        np.array([p.px_per_mm for p in panels], float),
        float(background),
    )
    return _finish(vals, cam, supersample, blur_px, noise_sigma, rng)


def render_spheres(
    cam: Camera,
    centres_mm,
    radius_mm: float,
    *,
    grey: float = 240.0,
    background: float = 25.0,
    supersample: int = 4,
    blur_px: float = 0.5,
    noise_sigma: float = 2.0,
    rng=None,
) -> np.ndarray:
    """8-bit image of bright spheres (retro-reflective bar targets) on a dark background.

    Only the pixels in a generous box around each projected sphere are traced (the rest is background).
    """
    rng = np.random.default_rng(rng)
    c = np.asarray(centres_mm, float).reshape(-1, 3)
    w, h = cam.size
    s = int(supersample)
    vals = np.full((h, w, s * s), float(background))
    offs = (np.arange(s) + 0.5) / s - 0.5
    du = np.tile(offs, s)
    dv = np.repeat(offs, s)
    for k in range(len(c)):
        depth = float(cam.depth(c[k : k + 1])[0])
        if depth <= radius_mm:
            continue
        uv = cam.project(c[k : k + 1])[0]
        if not np.isfinite(uv).all():
            continue
        rpx = cam.focal_px[0] * radius_mm / depth * 1.5 + 4
        j0, j1 = max(0, int(uv[0] - rpx)), min(w, int(uv[0] + rpx) + 2)
        i0, i1 = max(0, int(uv[1] - rpx)), min(h, int(uv[1] + rpx) + 2)
        if j0 >= j1 or i0 >= i1:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        uu = (jj[..., None] + du).ravel()
        vv = (ii[..., None] + dv).ravel()
        rays = cam.rays(np.column_stack([uu, vv]))
        tr = _trace_spheres(
            cam.projection_centre_mm,
            rays,
            c,
            np.full(len(c), float(radius_mm)),
            np.full(len(c), float(grey)),
            float(background),
        )
        vals[i0:i1, j0:j1] = tr.reshape(i1 - i0, j1 - j0, s * s)
    return _finish(vals.ravel(), cam, supersample, blur_px, noise_sigma, rng)


# ---------------------------------------------------------------------------------------------
# session folders


@dataclass(frozen=True)
class SyntheticSession:
    """What :func:`write_field_session` & co. wrote: folder, true cameras, truth arrays."""

    folder: Path
    cameras: list
    truth: dict = field(default_factory=dict)


def _write_images(folder: Path, cam: Camera, frame: int, img: np.ndarray) -> None:
    d = folder / "images" / cam.name
    d.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(d / f"{frame:06d}.png"), img)


def _write_truth(folder: Path, cameras, meta: dict) -> None:
    write_calibration(folder / "truth" / "calibration_truth.toml", cameras, metadata=meta)


def field_poses(
    field_: ReferenceField, n_frames: int, *, seed: int = 0, max_angle_rad: float = 0.15, max_shift_mm: float = 20.0
):
    """Rigid poses (R, t) of a moved field: frame 0 identity, then small turns about the field centre."""
    rng = np.random.default_rng(seed)
    ctr = field_.xyz_mm.mean(axis=0)
    poses = [(np.eye(3), np.zeros(3))]
    for _ in range(1, n_frames):
        R = rotation_from_angles(*rng.uniform(-max_angle_rad, max_angle_rad, 3))
        poses.append((R, ctr - R @ ctr + rng.uniform(-max_shift_mm, max_shift_mm, 3)))
    return poses


def write_field_session(
    folder,
    cameras,
    field_: ReferenceField | None = None,
    *,
    noise_sigma: float = 2.0,
    seed: int = 0,
    supersample: int = 4,
    poses=None,
) -> SyntheticSession:
    """The reference field seen by all cameras: images/<cam>/<frame>.png, reference_field.csv, truth/.

    ``poses``: optional list of (R, t) field → object per frame (a moved field, e.g. :func:`field_poses`);
    default one frame with the field in object coordinates.
    """
    folder = Path(folder)
    field_ = field_ or reference_field()
    rng = np.random.default_rng(seed)
    poses = poses if poses is not None else [(np.eye(3), np.zeros(3))]
    for f, (R, t) in enumerate(poses):
        panels = [_move_panel(p, np.asarray(R, float), np.asarray(t, float)) for p in field_.panels]
        for cam in cameras:
            _write_images(
                folder, cam, f, render_panels(cam, panels, noise_sigma=noise_sigma, rng=rng, supersample=supersample)
            )
    field_.write_csv(folder / "reference_field.csv")
    _write_truth(folder, cameras, {"target": "field", "noise_sigma_grey": noise_sigma})
    np.savez(folder / "truth" / "field_poses.npz", R=np.array([p[0] for p in poses]), t=np.array([p[1] for p in poses]))
    return SyntheticSession(folder, list(cameras), {"field": field_, "poses": poses})


def write_charuco_session(
    folder,
    cameras,
    n_frames: int = 8,
    spec: CharucoSpec = CharucoSpec(),
    *,
    noise_sigma: float = 2.0,
    seed: int = 0,
    supersample: int = 4,
    tilt_deg: float = 30.0,
) -> SyntheticSession:
    """A ChArUco board moved through the volume: images/<cam>/<frame>.png, truth/ (cameras and board poses)."""
    folder = Path(folder)
    rng = np.random.default_rng(seed)
    poses = charuco_poses(cameras, n_frames, spec, seed=seed, tilt_deg=tilt_deg)
    base = spec.panel()
    for f, (R, t) in enumerate(poses):
        moved = _move_panel(base, R, t)
        for cam in cameras:
            _write_images(
                folder, cam, f, render_panels(cam, [moved], noise_sigma=noise_sigma, rng=rng, supersample=supersample)
            )
    _write_truth(folder, cameras, {"target": "charuco", "noise_sigma_grey": noise_sigma})
    np.savez(
        folder / "truth" / "charuco_poses.npz", R=np.array([p[0] for p in poses]), t=np.array([p[1] for p in poses])
    )
    return SyntheticSession(folder, list(cameras), {"poses": poses, "spec": spec})


def write_chessboard_session(
    folder,
    cameras,
    n_frames: int = 8,
    spec: ChessboardSpec = ChessboardSpec(),
    *,
    noise_sigma: float = 2.0,
    seed: int = 0,
    supersample: int = 4,
    tilt_deg: float = 30.0,
    blur_px: float = 0.5,
    poses=None,
) -> SyntheticSession:
    """A chessboard moved through the volume: images/<cam>/<frame>.png, truth/ (cameras, chessboard_poses.npz).

    ``poses``: optional list of (R, t) board → object (default :func:`chessboard_poses`, the whole board
    inside every image)."""
    folder = Path(folder)
    rng = np.random.default_rng(seed)
    poses = poses if poses is not None else chessboard_poses(cameras, n_frames, spec, seed=seed, tilt_deg=tilt_deg)
    if len(poses) < n_frames:
        raise InputError(f"only {len(poses)} of {n_frames} board poses fit into every image; use a smaller board")
    base = spec.panel()
    for f, (R, t) in enumerate(poses):
        moved = _move_panel(base, R, t)
        for cam in cameras:
            img = render_panels(
                cam, [moved], noise_sigma=noise_sigma, rng=rng, supersample=supersample, blur_px=blur_px
            )
            _write_images(folder, cam, f, img)
    meta = {"target": "chessboard", "pattern": f"{spec.cols}x{spec.rows}", "square_mm": spec.square_mm}
    _write_truth(folder, cameras, {**meta, "noise_sigma_grey": noise_sigma})
    np.savez(
        folder / "truth" / "chessboard_poses.npz", R=np.array([p[0] for p in poses]), t=np.array([p[1] for p in poses])
    )
    return SyntheticSession(folder, list(cameras), {"poses": poses, "spec": spec})


def write_bar_session(
    folder,
    cameras,
    n_frames: int = 30,
    length_mm: float = 200.0,
    radius_mm: float = 4.0,
    *,
    noise_sigma: float = 2.0,
    seed: int = 0,
    supersample: int = 4,
) -> SyntheticSession:
    """A reference bar (two bright spheres ``length_mm`` apart) moved through the volume (thesis 8.1.1)."""
    if length_mm <= 0 or radius_mm <= 0:
        raise InputError("bar length and target radius must be positive")
    folder = Path(folder)
    rng = np.random.default_rng(seed)
    ends = bar_sequence(cameras, n_frames, length_mm, seed=seed)
    for f in range(n_frames):
        for cam in cameras:
            _write_images(
                folder,
                cam,
                f,
                render_spheres(cam, ends[f], radius_mm, noise_sigma=noise_sigma, rng=rng, supersample=supersample),
            )
    _write_truth(folder, cameras, {"target": "bar", "bar_length_mm": length_mm, "noise_sigma_grey": noise_sigma})
    np.save(folder / "truth" / "bar_ends.npy", ends)
    return SyntheticSession(folder, list(cameras), {"ends": ends, "length_mm": length_mm})


def projected_observations(
    cameras, xyz_local_mm, ids, poses=None, *, noise_px: float = 0.0, margin_px: float = 2.0, seed: int = 0
):
    """Exact image coordinates of target points (plus Gaussian noise of σ = ``noise_px`` [px]).

    poses: list of (R, t) target → object per frame (None: one frame, the points in object space).
    Returns rows (camera index, frame, ids (k,), uv (k, 2)) of the points in front of the camera and
    inside the image — the input of :meth:`dapuzzo_nb.calibration.Observations.build`.
    """
    rng = np.random.default_rng(seed)
    X = np.asarray(xyz_local_mm, float).reshape(-1, 3)
    ids = np.asarray(ids, np.int64)
    poses = poses if poses is not None else [(np.eye(3), np.zeros(3))]
    rows = []
    for f, (R, t) in enumerate(poses):
        W = X @ np.asarray(R).T + np.asarray(t)
        for c, cam in enumerate(cameras):
            uv = cam.project(W)
            ok = cam.in_image(uv, margin_px) & (cam.depth(W) > 0)
            if ok.any():
                rows.append((c, f, ids[ok], uv[ok] + rng.normal(0.0, noise_px, (int(ok.sum()), 2))))
    return rows
