"""Chessboard targets: the printed black-and-white board most laboratories already have.

``chessboard:COLSxROWS,SQUARE_MM`` counts the *inner* corners, as OpenCV does (a board of 10 × 7
squares is 9x6). The chain, for any number of cameras:

1. corners by OpenCV in every image (``detector``: ``"sb"`` = ``findChessboardCornersSB``, or
   ``"classic"`` = ``findChessboardCorners`` + ``cornerSubPix`` with a window derived from the corner
   spacing; docs/calibration.md gives the measurements behind the default); an image where the board
   is not found is retried at half resolution: a board found only there is reported as blurred;
2. one labelling per view: the corners are put in the board's handedness (seen from the front) and,
   where the square colours tell the board's turns apart (COLS + ROWS odd), in its colour order; the
   turns a symmetric board allows (180°, and 90° for a square one) are resolved across the cameras of
   each frame: the relative orientation of every camera follows from the frames it shares with the
   cameras resolved before it (consensus of the resections), and each view takes the labelling that
   agrees with it;
3. views whose edges are much wider than the camera's others are left out as blurred; board poses seen
   by fewer than two cameras are left out (a single-camera session uses all);
4. the self-calibrating bundle of :func:`~dapuzzo_nb.calibration.core.calibrate_rigid` (board corners
   as control points, one pose per frame, the world is the board at the frame most cameras see).

Every left-out image is reported by its file name and reason in ``CalibrationResult.skipped``.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError

from . import orient as O
from .bundle import DEFAULT_FREE
from .core import CalibrationResult, Observations, calibrate_rigid, session_images

DETECTORS = ("sb", "classic")
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
# the labellings a board's symmetry allows are ≥ 90° apart: a resection within 45° of the consensus is
# the consistent one; 15° groups the resections of one consensus (they agree to a few degrees)
_ACCEPT_DEG = 45.0
_CLUSTER_DEG = 15.0


@dataclass(frozen=True)
class Chessboard:
    """A chessboard of ``cols`` × ``rows`` inner corners (OpenCV's pattern size) and square side [mm].

    Board coordinates [mm]: corner (row i, column j) at (j·s, i·s, 0), id i·cols + j (OpenCV's order).
    """

    cols: int
    rows: int
    square_mm: float

    def __post_init__(self):
        if self.cols < 3 or self.rows < 3:
            raise InputError(
                f"chessboard {self.cols}x{self.rows}: need at least 3x3 inner corners (OpenCV counts the inner "
                "corners: a board of 10x7 squares is 9x6)"
            )
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise InputError(f"chessboard square size must be positive [mm], got {self.square_mm}")

    @property
    def pattern(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def corners_mm(self) -> np.ndarray:
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([j.ravel(), i.ravel(), np.zeros(j.size)]) * float(self.square_mm)

    def local(self) -> dict:
        return {k: x for k, x in enumerate(self.corners_mm())}

    def describe(self) -> str:
        return f"chessboard {self.cols}x{self.rows} inner corners, square {self.square_mm:g} mm"


@dataclass(frozen=True)
class ChessboardOptions:
    """detector: ``"sb"`` or ``"classic"`` (see the module docstring); window_fraction: cornerSubPix half
    window / distance to the nearest neighbouring corner (classic); blur_ratio: a view whose mean edge
    width exceeds this multiple of the median of its camera's views is left out as blurred (``inf``:
    keep all); half_resolution_retry: look again at half resolution where the board is not found (to
    tell a blurred frame from one without a board); min_cameras: a board pose enters the adjustment when
    that many cameras see it (a single-camera session uses every view)."""

    detector: str = "classic"
    window_fraction: float = 0.4
    blur_ratio: float = 2.0
    half_resolution_retry: bool = True
    min_cameras: int = 2

    def __post_init__(self):
        if self.detector not in DETECTORS:
            raise InputError(f"chessboard detector {self.detector!r}: choose one of {', '.join(DETECTORS)}")
        if not 0.05 <= self.window_fraction <= 0.5:
            raise InputError(f"window_fraction must be in [0.05, 0.5], got {self.window_fraction}")
        if not self.blur_ratio > 1.0:
            raise InputError(f"blur_ratio must be > 1 (inf keeps every view), got {self.blur_ratio}")
        if int(self.min_cameras) < 2:
            raise InputError(f"min_cameras must be ≥ 2, got {self.min_cameras}")


def parse_chessboard(arg: str, text: str) -> Chessboard:
    """``COLSxROWS,SQUARE_MM`` (the part after ``chessboard:``); ``text`` is the whole option for messages."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*,\s*([-+\d.eE]+)\s*", arg or "")
    if not m:
        raise InputError(
            f"--target {text!r}: expected chessboard:COLSxROWS,SQUARE_MM with the inner corners (e.g. "
            "chessboard:9x6,25 for a board of 10x7 squares of 25 mm)"
        )
    try:
        sq = float(m[3])
    except ValueError:
        raise InputError(f"--target {text!r}: square size {m[3]!r} is not a number [mm]") from None
    if not (np.isfinite(sq) and sq > 0):
        raise InputError(f"--target {text!r}: the square size must be positive [mm], got {m[3]}")
    try:
        return Chessboard(int(m[1]), int(m[2]), sq)
    except InputError as exc:
        raise InputError(f"--target {text!r}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# corners in one image


def _subpix(image, uv, half):
    out = uv.copy()
    for w in np.unique(half):
        s = half == w
        pts = uv[s].reshape(-1, 1, 2).astype(np.float32)
        out[s] = cv2.cornerSubPix(image, pts, (int(w), int(w)), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
    return out


def refine_corners(image: np.ndarray, uv: np.ndarray, cols: int, rows: int, window_fraction: float = 0.4):
    """``cornerSubPix`` with a half window of ``window_fraction`` × the distance of each corner to its
    nearest grid neighbour (scale-free: the window never reaches the next corner).

    Beyond the outer ring of corners lies the board's edge at an unknown distance (often less than a
    square), which such a window may take in: every corner is refined again with half the window, and
    an outer-ring corner keeps the small-window position where the two differ by more than 3 × the RMS
    difference of the inner corners (whose windows see only the board)."""
    g = np.asarray(uv, float).reshape(rows, cols, 2)
    d = np.full((rows, cols), np.inf)
    dh = np.linalg.norm(np.diff(g, axis=1), axis=2)
    dv = np.linalg.norm(np.diff(g, axis=0), axis=2)
    d[:, :-1] = np.minimum(d[:, :-1], dh)
    d[:, 1:] = np.minimum(d[:, 1:], dh)
    d[:-1, :] = np.minimum(d[:-1, :], dv)
    d[1:, :] = np.minimum(d[1:, :], dv)
    ring = np.zeros((rows, cols), bool)
    ring[[0, -1], :] = True
    ring[:, [0, -1]] = True
    ring = ring.ravel()
    d = d.ravel()
    big = _subpix(image, g.reshape(-1, 2), np.maximum(2, np.floor(window_fraction * d)).astype(int))
    small = _subpix(image, big, np.maximum(2, np.floor(0.5 * window_fraction * d)).astype(int))
    diff = np.hypot(*(big - small).T)
    if (~ring).any():
        tol = 3.0 * float(np.sqrt(np.mean(diff[~ring] ** 2)))
        use_small = ring & (diff > tol)
        big[use_small] = small[use_small]
    return big


def find_corners(image: np.ndarray, board: Chessboard, options: ChessboardOptions = ChessboardOptions()):
    """Inner corners (rows·cols, 2) [px] in the detector's order, or None when the board is not found."""
    if options.detector == "sb":
        ok, c = cv2.findChessboardCornersSB(image, board.pattern, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        return c.reshape(-1, 2).astype(float) if ok else None
    ok, c = cv2.findChessboardCorners(image, board.pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    return refine_corners(image, c.reshape(-1, 2), board.cols, board.rows, options.window_fraction)


def _signed_area(uv: np.ndarray, cols: int, rows: int) -> float:
    g = uv.reshape(rows, cols, 2)
    q = np.array([g[0, 0], g[0, -1], g[-1, -1], g[-1, 0]])
    return 0.5 * float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))


def _relabellings(cols: int, rows: int) -> list[np.ndarray]:
    """Index permutations of the board's symmetry turns (identity first): 180°, and ±90° for square boards."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    out = [idx.ravel(), idx[::-1, ::-1].ravel()]
    if rows == cols:
        out += [np.rot90(idx, 1).ravel(), np.rot90(idx, 3).ravel()]
    return out


def parity_contrast(image: np.ndarray, uv: np.ndarray, cols: int, rows: int) -> float:
    """(grey of the odd inner squares − grey of the even ones) / grey range, in [−1, 1]; square (r, c)
    between corners (r, c) and (r+1, c+1) is even when r + c is. Positive: the squares of corner 0's
    colour class are dark, as on the canonical board (the square outside corner 0 black)."""
    g = np.asarray(uv, float).reshape(rows, cols, 2)
    quad = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]])
    ctr = quad.mean(axis=0)
    pts = np.concatenate([ctr[None], ctr[None] + 0.25 * (quad - ctr[None])])  # centre + 4 towards the corners
    img = np.asarray(image, np.float32)
    xy = pts.reshape(-1, 2).astype(np.float32)
    vals = cv2.remap(img, xy[:, :1], xy[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
    vals = vals.reshape(pts.shape[:-1]).mean(axis=0)
    r, c = np.mgrid[0 : rows - 1, 0 : cols - 1]
    odd = (r + c) % 2 == 1
    span = float(vals.max() - vals.min())
    if span <= 0 or not odd.any():
        return 0.0
    return float((vals[odd].mean() - vals[~odd].mean()) / span)


def orientation_candidates(image: np.ndarray, uv: np.ndarray, cols: int, rows: int, min_contrast: float = 0.25):
    """The labellings of one view that fit the board: front-side handedness, then the turns the square
    colours do not rule out (one when COLS + ROWS is odd and the colours are clear). List of (n, 2)."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    if _signed_area(uv, cols, rows) < 0:  # mirrored labelling: the board seen from the front has x right, y down
        uv = uv.reshape(rows, cols, 2)[:, ::-1].reshape(-1, 2)
    cands = [uv[p] for p in _relabellings(cols, rows)]
    contrast = [parity_contrast(image, c, cols, rows) for c in cands]
    if max(abs(x) for x in contrast) >= min_contrast:
        keep = [c for c, x in zip(cands, contrast) if x > 0]
        if keep:
            return keep
    return cands


def edge_width_px(image: np.ndarray, uv: np.ndarray, cols: int, rows: int) -> float:
    """Mean width of the board's black-white edges [px] (``cv2.estimateChessboardSharpness``); NaN if unknown."""
    try:
        s = cv2.estimateChessboardSharpness(image, (cols, rows), np.asarray(uv, np.float32).reshape(-1, 1, 2))
    except cv2.error:
        return float("nan")
    w = float(s[0][0])
    return w if 0.0 < w < 9999.0 else float("nan")  # 9999: OpenCV could not measure the edges


def _half_resolution(image, board, options):
    small = cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    uv = find_corners(small, board, options)
    if uv is None:
        return None
    return refine_corners(image, (uv + 0.5) * 2.0 - 0.5, board.cols, board.rows, options.window_fraction)


def suggest_pattern(images, max_images: int = 8):
    """The inner-corner size (cols, rows) of the chessboard the images show (the most frequent size found by
    ``findChessboardCornersSBWithMeta`` with ``CALIB_CB_LARGER``), with the number of images showing it, or
    (None, 0); the larger count first."""
    sizes = Counter()
    imgs = list(images)
    for img in imgs[:: max(1, len(imgs) // max_images)][:max_images]:
        try:
            ok, _, meta = cv2.findChessboardCornersSBWithMeta(
                img, (3, 3), cv2.CALIB_CB_LARGER | cv2.CALIB_CB_EXHAUSTIVE
            )
        except cv2.error:
            continue
        if ok and meta is not None and min(meta.shape) >= 3:
            sizes[tuple(sorted(meta.shape, reverse=True))] += 1
    if not sizes:
        return None, 0
    (a, b), n = sizes.most_common(1)[0]
    return (a, b), n


# ---------------------------------------------------------------------------------------------
# a session


def _read_grey(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(f"cannot read image {path} (missing or corrupt)")
    return img


def detect_session(folder, board: Chessboard, options: ChessboardOptions = ChessboardOptions()):
    """Detect the board in every image of a session. Returns (camera names, frames, image sizes,
    {(cam, frame): [candidate uv ...]}, {(cam, frame): edge width px}, skipped [(camera, frame, reason)],
    the views found only at half resolution)."""
    folder = Path(folder)
    names, frames, paths = session_images(folder)
    views, width, skipped, sizes, half = {}, {}, [], [], set()
    for c, name in enumerate(names):
        size = (0, 0)
        for f in frames:
            p = paths.get((name, f))
            if p is None:
                skipped.append((name, f, "image missing"))
                continue
            img = _read_grey(p)
            size = (img.shape[1], img.shape[0])
            uv = find_corners(img, board, options)
            if uv is None and options.half_resolution_retry:
                uv = _half_resolution(img, board, options)
                if uv is not None:
                    half.add((c, f))
            if uv is None:
                skipped.append((name, f, f"no {board.cols}x{board.rows} chessboard found in {p.relative_to(folder)}"))
                continue
            views[(c, f)] = orientation_candidates(img, uv, board.cols, board.rows)
            width[(c, f)] = edge_width_px(img, views[(c, f)][0], board.cols, board.rows)
        sizes.append(size)
    # views with much wider edges than the camera's others: blurred
    n_blurred = 0
    for c, name in enumerate(names):
        w = np.array([v for (cc, _), v in width.items() if cc == c and np.isfinite(v)])
        if len(w) < 3 or not np.isfinite(options.blur_ratio):
            continue
        med = float(np.median(w))
        for (cc, f), v in list(width.items()):
            if cc == c and np.isfinite(v) and v > options.blur_ratio * med:
                del views[(cc, f)]
                n_blurred += 1
                how = ", board found only at half resolution" if (cc, f) in half else ""
                skipped.append(
                    (
                        name,
                        f,
                        f"{paths[(name, f)].relative_to(folder)}: image blurred (edge width {v:.1f} px, "
                        f"{v / med:.1f}x the median {med:.1f} px of {name}'s views{how}; blur_ratio "
                        f"{options.blur_ratio:g}): not used",
                    )
                )
    if not views:
        _no_board(folder, names, paths, board, options)
    return names, frames, sizes, views, width, skipped, half & set(views)


def _no_board(folder, names, paths, board, options):
    n = len(paths)
    imgs = (_read_grey(p) for _, p in sorted(paths.items()))
    size, k = suggest_pattern(imgs)
    head = (
        f"{folder}: no chessboard of {board.cols}x{board.rows} inner corners found in any of the {n} images "
        f"({options.detector} detector, full and half resolution)"
    )
    if size is not None and set(size) != {board.cols, board.rows}:
        raise InputError(
            f"{head}; the images show a board of {size[0]}x{size[1]} inner corners (found in {k} of the images "
            f"searched): use --target chessboard:{size[0]}x{size[1]},{board.square_mm:g} (OpenCV counts the inner "
            f"corners: a board of {size[0] + 1}x{size[1] + 1} squares is {size[0]}x{size[1]})"
        )
    raise InputError(
        f"{head}; a search for boards of any size from 3x3 inner corners up found none: check that the whole "
        "board is visible and in focus"
    )


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1.0) / 2.0, -1.0, 1.0))))


def _mean_rotation(Rs) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.linalg.det(U @ Vt)])
    return U @ D @ Vt


def resolve_orientation(views: dict, cams: dict, X: np.ndarray, names) -> tuple[dict, list, int]:
    """One labelling per view, consistent across the cameras of each frame (module docstring, step 2).

    views: {(cam, frame): [candidate uv, ...]}; cams: {cam: Camera} (interior orientation). Returns
    ({(cam, frame): uv}, skipped, number of views whose labelling the other cameras decided)."""
    pose = {}  # (c, f, k) -> (R, t) board -> camera
    for (c, f), cands in views.items():
        if c not in cams:
            continue
        for k, uv in enumerate(cands):
            try:
                R, t, _ = O.resection(cams[c], X, uv)
            except (cv2.error, InputError):
                continue
            pose[(c, f, k)] = (R, t)
    frames_of = {}
    for c, f, _ in pose:
        frames_of.setdefault(c, set()).add(f)
    chosen, skipped, decided = {}, [], 0
    if not frames_of:
        return chosen, skipped, decided
    board_world = {}  # frame -> (R, t) board -> world (the reference camera's frame)
    cam_world = {}

    def fix_frames(c):
        for f in sorted(frames_of[c]):
            if f not in board_world and (c, f, 0) in pose:
                chosen[(c, f)] = views[(c, f)][0]
                R, t = pose[(c, f, 0)]
                Rw, tw = cam_world[c]
                board_world[f] = (Rw.T @ R, Rw.T @ (t - tw))

    ref = max(sorted(frames_of), key=lambda c: len(frames_of[c]))
    cam_world[ref] = (np.eye(3), np.zeros(3))
    fix_frames(ref)
    todo = set(frames_of) - {ref}
    while todo:
        k = max(sorted(todo), key=lambda c: len(frames_of[c] & set(board_world)))
        shared = sorted(frames_of[k] & set(board_world))
        if not shared:
            for c in sorted(todo):
                skipped.append((names[c], -1, "shares no board pose with the other cameras: not calibrated"))
            break
        hyp = []  # (frame, option, R, t) world -> camera k
        for f in shared:
            Rb, tb = board_world[f]
            for o in range(len(views[(k, f)])):
                if (k, f, o) in pose:
                    R, t = pose[(k, f, o)]
                    Rw = R @ Rb.T
                    hyp.append((f, o, Rw, t - Rw @ tb))
        if not hyp:
            skipped.append((names[k], -1, "no resection of the board succeeded: not calibrated"))
            todo.discard(k)
            continue
        support = [len({g for g, _, R2, _ in hyp if _angle_deg(R1, R2) < _CLUSTER_DEG}) for _, _, R1, _ in hyp]
        best = hyp[int(np.argmax(support))][2]
        inl = [h for h in hyp if _angle_deg(h[2], best) < _CLUSTER_DEG]
        Rk = _mean_rotation([h[2] for h in inl])
        cam_world[k] = (Rk, np.mean([h[3] for h in inl], axis=0))
        for f in shared:
            opts = [(h[1], _angle_deg(h[2], Rk)) for h in hyp if h[0] == f]
            o, ang = min(opts, key=lambda x: x[1]) if opts else (None, np.inf)
            if ang > _ACCEPT_DEG:
                skipped.append(
                    (names[k], f, f"board orientation inconsistent with the other cameras ({ang:.0f} deg): not used")
                )
                continue
            chosen[(k, f)] = views[(k, f)][o]
            decided += int(len(views[(k, f)]) > 1)
        fix_frames(k)
        todo.discard(k)
    return chosen, skipped, decided


def _approximate_interior(names, sizes, views, X, pixel_mm, focal_mm, initial, skipped):
    """Interior orientation per camera by ``calibrateCamera`` on its views (labelling does not matter)."""
    cams = {}
    for c, name in enumerate(names):
        mine = [views[k][0] for k in sorted(views) if k[0] == c]
        if not mine:
            continue
        if initial and name in initial:
            cams[c] = initial[name]
            continue
        sel = np.unique(np.linspace(0, len(mine) - 1, min(len(mine), 25)).round().astype(int))
        guess = O.nominal_camera(name, sizes[c], focal_mm, pixel_mm) if focal_mm else None
        try:
            cam, _ = O.opencv_calibrate(name, sizes[c], [X] * len(sel), [mine[i] for i in sel], pixel_mm, guess)
        except (cv2.error, InputError, ValueError) as exc:
            skipped.append((name, -1, f"no approximate interior orientation from the chessboard ({exc})"))
            continue
        cams[c] = cam
    return cams


def _by_frame(keys):
    out = {}
    for c, f in keys:
        out.setdefault(f, []).append(c)
    return out


def measure_chessboard(
    folder,
    board: Chessboard,
    pixel_mm,
    *,
    focal_mm=None,
    initial=None,
    options: ChessboardOptions = ChessboardOptions(),
):
    """Chessboard corners of a session, one consistent labelling per frame (module docstring, steps 1–3).

    Returns (Observations, local board coordinates {id: xyz [mm]}, approximate cameras {name: Camera},
    notes)."""
    names, frames, sizes, views, width, skipped, half = detect_session(folder, board, options)
    X = board.corners_mm()
    multi = len(names) > 1
    need = options.min_cameras if multi else 1
    found = Counter(names[c] for c, _ in views)
    for f, cs in sorted(_by_frame(views).items()):
        if len(cs) < need:
            seen = ", ".join(names[c] for c in cs)
            for c in cs:
                del views[(c, f)]
                skipped.append((names[c], f, f"board found by {seen} only in this frame (a pose needs {need} cameras)"))
    if not views:
        counts = ", ".join(f"{n}: {found.get(n, 0)} views" for n in names)
        raise InputError(
            f"{folder}: the chessboard is never seen by {need} cameras in the same frame ({counts}); a calibration "
            f"of {len(names)} cameras needs frames where at least {need} cameras see the whole board"
        )
    cams = _approximate_interior(names, sizes, views, X, pixel_mm, focal_mm, initial, skipped)
    if multi:
        chosen, sk, decided = resolve_orientation(views, cams, X, names)
        skipped += sk
        for f, cs in sorted(_by_frame(chosen).items()):
            if len(cs) < need:
                for c in cs:
                    del chosen[(c, f)]
                    skipped.append(
                        (
                            names[c],
                            f,
                            f"after the orientation check only {names[c]} sees the board in this frame: not used",
                        )
                    )
    else:
        chosen, decided = {k: v[0] for k, v in views.items() if k[0] in cams}, 0
    if not chosen:
        raise InputError(f"{folder}: no board pose is seen consistently by {need} cameras")
    rows = [(c, f, np.arange(len(X)), uv) for (c, f), uv in sorted(chosen.items())]
    obs = Observations.build(names, sizes, rows, skipped)
    sym = "180°" + (" and 90°" if board.cols == board.rows else "")
    colour = (board.cols + board.rows) % 2 == 1
    notes = [
        f"chessboard corners: {options.detector} detector, {len(chosen)} views in {len(_by_frame(chosen))} board "
        f"poses; median edge width {np.nanmedian(list(width.values())):.2f} px"
        + (
            f"; {len(half & set(chosen))} views found only at half resolution (corners refined at full)" if half else ""
        ),
        (
            "board orientation from the square colours (its 180° turn told apart)"
            if colour
            else f"symmetric board: the turns the square colours cannot tell apart ({sym}) resolved across the "
            "cameras of each frame"
        )
        + (f"; {decided} views relabelled to agree with the other cameras" if decided else ""),
    ]
    return obs, board.local(), {names[c]: cam for c, cam in cams.items()}, notes


def calibrate_chessboard(
    folder,
    board: Chessboard,
    pixel_mm,
    *,
    free=DEFAULT_FREE,
    focal_mm=None,
    initial=None,
    options: ChessboardOptions = ChessboardOptions(),
) -> CalibrationResult:
    """Calibrate the cameras of a session (images/<camera>/<frame:06d>.png) from a chessboard."""
    obs, local, cams, notes = measure_chessboard(
        folder, board, pixel_mm, focal_mm=focal_mm, initial=initial, options=options
    )
    res = calibrate_rigid(obs, local, pixel_mm, free=free, initial=cams, target=board.describe(), jackknife=True)
    return replace(res, notes=res.notes + tuple(notes))
