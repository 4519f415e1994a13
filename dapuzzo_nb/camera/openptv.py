"""OpenPTV interop: ``camN.ori`` + ``camN.addpar`` ↔ :class:`~dapuzzo_nb.camera.Camera`.

OpenPTV (liboptv ``calibration.c``, ``imgcoord.c``, ``trafo.c``) uses the same collinearity model,
rotation R = Rx(ω) Ry(φ) Rz(κ) (camera → object, ``rotation_matrix``), camera looking along −z,
metric image frame (x right, y up, origin at the sensor centre), camera constant c > 0, Brown k1 k2 k3
p1 p2 and affinity ``scx`` / shear ``she`` (``distort_brown_affin``). Two differences:

1. Pixels: OpenPTV's ``metric_to_pixel`` puts the image edge at 0, so pixel centres are at +0.5:
   u_openptv = u + 0.5, v_openptv = v + 0.5 (:func:`pixels_to_openptv`, :func:`pixels_from_openptv`).
   The metric frames coincide exactly.
2. Distortion centre: ``img_coord`` → ``flat_to_dist`` adds the principal point *before* distorting,
   x' = A(B(x̄ + h)), i.e. the distortion is centred on the sensor centre; ours (kernels.py) is centred
   on the principal point, x' = A(B(x̄)) + h (A: affinity/shear, B: Brown, h = (xh, yh)).
   They coincide exactly when h = 0, or when k1 = k2 = k3 = p1 = p2 = 0 (then h' = A h). Otherwise no
   parameter set of one model reproduces the other exactly (a shifted radial term is a decentring
   term p1 = k1 xh, p2 = k1 yh, a linear term k1 (2 h hᵀ + |h|² I), a constant, and higher-order terms
   from k2, k3 neither model has), so c, xh, yh, k1…k3, p1, p2, sc, sh and a turn δκ of the camera
   about its optical axis (R' = R·Rz(δκ); it absorbs the symmetric part of the linear term that
   sc/sh cannot) are fitted by least squares over the image, and the residual is reported in pixels
   (:class:`ConversionReport`). The projection centre is copied unchanged.

The glass vector (multimedia refraction) has no counterpart in the thesis model: it is kept in
``Camera.extra["openptv"]["glass_vector_mm"]`` and written back, but never used for projection.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

from .calibration_file import ConversionWarning
from .model import Camera, angles_from_rotation, rotation_from_angles

DEFAULT_GLASS_VECTOR_MM = (0.0, 0.0, 1.0)
ROTATION_FILE_TOL = 1e-6  # the 3x3 matrix in a .ori file is printed with 7 decimals by liboptv
_FIT_GRID = (33, 25)  # points of the fitting grid across the image (x, y)
_FIT_MARGIN = 0.03  # the grid extends 3 % beyond the image on each side


@dataclass(frozen=True)
class ConversionReport:
    """How well a converted camera reproduces the original.

    exact: the parameters map one to one (residual is rounding only).
    max_residual_px, rms_residual_px: projection differences over ``n_points`` image points [px].
    note: what was done (copied / mapped / fitted) and why.
    """

    exact: bool
    max_residual_px: float
    rms_residual_px: float
    n_points: int
    note: str


@dataclass(frozen=True)
class OpenPTVCalibration:
    """The contents of an OpenPTV ``.ori`` + ``.addpar`` pair (lengths in mm, angles in rad).

    ``rotation`` is the matrix liboptv uses (recomputed from the angles, as ``read_calibration`` does);
    ``k1`` [mm⁻²], ``k2`` [mm⁻⁴], ``k3`` [mm⁻⁶], ``p1``, ``p2`` [mm⁻¹] act on sensor-centred coordinates.
    """

    projection_centre_mm: np.ndarray
    omega: float
    phi: float
    kappa: float
    xh_mm: float
    yh_mm: float
    c_mm: float
    glass_vector_mm: tuple[float, float, float] = DEFAULT_GLASS_VECTOR_MM
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    scx: float = 1.0
    she: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        return rotation_from_angles(self.omega, self.phi, self.kappa)

    @property
    def brown(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.k3, self.p1, self.p2)


# --- pixel convention --------------------------------------------------------------------------------
def pixels_to_openptv(uv) -> np.ndarray:
    """Our pixels (integers are centres) → OpenPTV pixel coordinates (centres at +0.5)."""
    return np.asarray(uv, dtype=float) + 0.5


def pixels_from_openptv(uv) -> np.ndarray:
    """OpenPTV pixel coordinates (centres at +0.5) → our pixels (integers are centres)."""
    return np.asarray(uv, dtype=float) - 0.5


# --- the two 2-D models (vectorised numpy; a one-off conversion, not a kernel) --------------------------
def _brown_affine(x, y, k1, k2, k3, p1, p2, sc, sh):
    """Brown + affinity/shear of coordinates (x, y) relative to the distortion centre [mm]."""
    r2 = x * x + y * y
    rad = k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x + x * rad + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y
    yd = y + y * rad + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y
    return sc * xd - np.sin(sh) * yd, np.cos(sh) * yd


# parameter vector q = (c, xh, yh, k1, k2, k3, p1, p2, sc, sh, δκ): δκ [rad] turns the camera frame about
# its z axis (R' = R·Rz(δκ)); it is 0 for the source camera and fitted with the rest.
N_Q = 11


def _turn(q, tx, ty):
    """Tangents in the camera frame turned by Rz(δκ)ᵀ (the frame of R·Rz(δκ))."""
    d = q[10]
    if d == 0.0:
        return tx, ty
    cd, sd = np.cos(d), np.sin(d)
    return cd * tx + sd * ty, -sd * tx + cd * ty


def _ours_metric(q, tx, ty):
    """Ours: tangent directions (x_c / −z_c, y_c / −z_c) → sensor metric [mm]."""
    tx, ty = _turn(q, tx, ty)
    c, xh, yh = q[0], q[1], q[2]
    x, y = _brown_affine(c * tx, c * ty, *q[3:10])
    return x + xh, y + yh


def _openptv_metric(q, tx, ty):
    """OpenPTV ``img_coord``: tangent directions → sensor metric [mm], distortion about the sensor centre."""
    tx, ty = _turn(q, tx, ty)
    c, xh, yh = q[0], q[1], q[2]
    return _brown_affine(c * tx + xh, c * ty + yh, *q[3:10])


def _rz(d: float) -> np.ndarray:
    cd, sd = np.cos(d), np.sin(d)
    return np.array([[cd, -sd, 0.0], [sd, cd, 0.0], [0.0, 0.0, 1.0]])


def _fit_tangents(size, pixel_mm, c_mm, xh_mm, yh_mm, grid=_FIT_GRID, margin=_FIT_MARGIN):
    """Pinhole tangent directions of a grid of sensor positions covering the image (and a margin)."""
    w, h = size
    px, py = pixel_mm
    hw, hh = (w - 1) * 0.5 * px * (1 + 2 * margin), (h - 1) * 0.5 * py * (1 + 2 * margin)
    gx, gy = np.meshgrid(np.linspace(-hw, hw, grid[0]), np.linspace(-hh, hh, grid[1]))
    return (gx.ravel() - xh_mm) / c_mm, (gy.ravel() - yh_mm) / c_mm


def _random_tangents(size, pixel_mm, c_mm, xh_mm, yh_mm, n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    w, h = size
    px, py = pixel_mm
    x = rng.uniform(-(w - 1) * 0.5 * px, (w - 1) * 0.5 * px, n)
    y = rng.uniform(-(h - 1) * 0.5 * py, (h - 1) * 0.5 * py, n)
    return (x - xh_mm) / c_mm, (y - yh_mm) / c_mm


def _residual_px(src, q_src, dst, q_dst, tx, ty, pixel_mm):
    xs, ys = src(q_src, tx, ty)
    xd, yd = dst(q_dst, tx, ty)
    return np.concatenate([(xs - xd) / pixel_mm[0], (ys - yd) / pixel_mm[1]])


def _fit(src, q_src, dst, q0, size, pixel_mm):
    """Least-squares fit of the interior + additional parameters of ``dst`` to reproduce ``src``."""
    from scipy.optimize import least_squares  # here, not at import: scipy.optimize costs every process ~0.5 s

    tx, ty = _fit_tangents(size, pixel_mm, q_src[0], q_src[1], q_src[2])
    res = least_squares(
        lambda q: _residual_px(src, q_src, dst, q, tx, ty, pixel_mm),
        np.asarray(q0, float),
        method="lm",
        x_scale="jac",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=20_000,
    )
    return res.x


def _report(src, q_src, dst, q_dst, size, pixel_mm, exact, note) -> ConversionReport:
    tx, ty = _random_tangents(size, pixel_mm, q_src[0], q_src[1], q_src[2])
    r = _residual_px(src, q_src, dst, q_dst, tx, ty, pixel_mm).reshape(2, -1)
    d = np.hypot(r[0], r[1])
    return ConversionReport(bool(exact), float(d.max()), float(np.sqrt(np.mean(d * d))), int(d.size), note)


def _no_brown(vals) -> bool:
    return all(float(v) == 0.0 for v in vals)


# --- conversions -----------------------------------------------------------------------------------
def openptv_to_camera(calib: OpenPTVCalibration, name: str, size, pixel_mm) -> tuple[Camera, ConversionReport]:
    """OpenPTV parameters → thesis camera (exact where the models coincide, else fitted; see module note).

    size: (w, h) [px] and pixel_mm: (px, py) or a float [mm] (OpenPTV keeps them in ``ptv.par``).
    """
    size, pixel_mm = _check_size_pixel(size, pixel_mm, name)
    q_src = np.array([calib.c_mm, calib.xh_mm, calib.yh_mm, *calib.brown, calib.scx, calib.she, 0.0])
    xh, yh = calib.xh_mm, calib.yh_mm
    if xh == 0.0 and yh == 0.0:
        q, exact, note = q_src.copy(), True, "copied: principal point at the sensor centre, the models coincide"
    elif _no_brown(calib.brown):
        q = q_src.copy()
        q[1] = calib.scx * xh - np.sin(calib.she) * yh
        q[2] = np.cos(calib.she) * yh
        exact, note = True, "mapped: no Brown terms, principal point h' = A h (affinity/shear A)"
    else:
        q0 = q_src.copy()
        q0[6] += calib.k1 * xh  # a radial term about a shifted centre is a decentring term
        q0[7] += calib.k1 * yh
        q = _fit(_openptv_metric, q_src, _ours_metric, q0, size, pixel_mm)
        exact = False
        note = (
            f"fitted (κ turned by {q[10]:.3g} rad): OpenPTV distorts about the sensor centre, "
            "the thesis model about the principal point"
        )
    rep = _report(_openptv_metric, q_src, _ours_metric, q, size, pixel_mm, exact, note)
    extra = {"openptv": {"glass_vector_mm": [float(v) for v in calib.glass_vector_mm]}}
    if not exact:
        extra["openptv"]["conversion_max_residual_px"] = rep.max_residual_px
    cam = Camera(
        name,
        size,
        float(q[0]),
        pixel_mm,
        np.asarray(calib.projection_centre_mm, float),
        calib.rotation @ _rz(q[10]),
        xh_mm=float(q[1]),
        yh_mm=float(q[2]),
        k1=float(q[3]),
        k2=float(q[4]),
        k3=float(q[5]),
        p1=float(q[6]),
        p2=float(q[7]),
        sc=float(q[8]),
        sh=float(q[9]),
        extra=extra,
    )
    return cam, rep


def camera_to_openptv(cam: Camera) -> tuple[OpenPTVCalibration, ConversionReport]:
    """Thesis camera → OpenPTV parameters (exact where the models coincide, else fitted; see module note)."""
    q_src = np.array([cam.c_mm, cam.xh_mm, cam.yh_mm, cam.k1, cam.k2, cam.k3, cam.p1, cam.p2, cam.sc, cam.sh, 0.0])
    brown = (cam.k1, cam.k2, cam.k3, cam.p1, cam.p2)
    if cam.xh_mm == 0.0 and cam.yh_mm == 0.0:
        q, exact, note = q_src.copy(), True, "copied: principal point at the sensor centre, the models coincide"
    elif _no_brown(brown):
        q = q_src.copy()
        q[2] = cam.yh_mm / np.cos(cam.sh)
        q[1] = (cam.xh_mm + np.sin(cam.sh) * q[2]) / cam.sc
        exact, note = True, "mapped: no Brown terms, principal point h = A⁻¹ h' (affinity/shear A)"
    else:
        q0 = q_src.copy()
        q0[6] -= cam.k1 * cam.xh_mm
        q0[7] -= cam.k1 * cam.yh_mm
        q = _fit(_ours_metric, q_src, _openptv_metric, q0, cam.size, cam.pixel_mm)
        exact = False
        note = (
            f"fitted (κ turned by {q[10]:.3g} rad): OpenPTV distorts about the sensor centre, "
            "the thesis model about the principal point"
        )
    rep = _report(_ours_metric, q_src, _openptv_metric, q, cam.size, cam.pixel_mm, exact, note)
    omega, phi, kappa = angles_from_rotation(cam.rotation @ _rz(q[10]))
    glass = tuple(float(v) for v in cam.extra.get("openptv", {}).get("glass_vector_mm", DEFAULT_GLASS_VECTOR_MM))
    calib = OpenPTVCalibration(
        cam.projection_centre_mm.copy(),
        omega,
        phi,
        kappa,
        float(q[1]),
        float(q[2]),
        float(q[0]),
        glass,
        *(float(v) for v in q[3:8]),
        scx=float(q[8]),
        she=float(q[9]),
    )
    return calib, rep


def openptv_project(calib: OpenPTVCalibration, size, pixel_mm, points_xyz) -> np.ndarray:
    """OpenPTV's projection (``img_coord`` + ``metric_to_pixel``, no multimedia) → OpenPTV pixels (+0.5 centres)."""
    size, pixel_mm = _check_size_pixel(size, pixel_mm, "openptv")
    pts = np.asarray(points_xyz, float).reshape(-1, 3)
    xc = (pts - np.asarray(calib.projection_centre_mm, float)) @ calib.rotation
    tx, ty = xc[:, 0] / -xc[:, 2], xc[:, 1] / -xc[:, 2]
    q = np.array([calib.c_mm, calib.xh_mm, calib.yh_mm, *calib.brown, calib.scx, calib.she, 0.0])
    x, y = _openptv_metric(q, tx, ty)
    w, h = size
    return np.column_stack([x / pixel_mm[0] + w / 2.0, h / 2.0 - y / pixel_mm[1]])


# --- files ---------------------------------------------------------------------------------------------
def _numbers(path: Path, what: str) -> list[float]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"OpenPTV {what} file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"OpenPTV {what} file unreadable: {path} ({exc})") from None
    try:
        vals = [float(tok) for tok in text.split()]
    except ValueError as exc:
        raise InputError(f"OpenPTV {what} file {path}: not a list of numbers ({exc})") from None
    if not all(np.isfinite(vals)):
        raise InputError(f"OpenPTV {what} file {path}: non-finite value")
    return vals


def read_openptv_files(ori_path, addpar_path=None) -> OpenPTVCalibration:
    """Parse ``.ori`` (X0 Y0 Z0 / ω φ κ / 3×3 R / xh yh / c / glass vector) and ``.addpar``
    (k1 k2 k3 p1 p2 scx she). Without ``addpar_path`` the liboptv defaults (no distortion) are used.

    Like liboptv (``read_calibration`` → ``rotation_matrix``), the rotation is recomputed from ω φ κ;
    a 3×3 matrix in the file that disagrees with the angles by more than 1e-6 gives a
    :class:`ConversionWarning` with the difference.
    """
    ori_path = Path(ori_path)
    v = _numbers(ori_path, ".ori")
    if len(v) != 21:
        raise InputError(
            f"OpenPTV .ori file {ori_path}: expected 21 numbers (X0 Y0 Z0, ω φ κ, 3×3 rotation, xh yh, c, glass "
            f"vector), found {len(v)}"
        )
    X0 = np.array(v[0:3])
    omega, phi, kappa = v[3:6]
    dm = np.array(v[6:15]).reshape(3, 3)
    R = rotation_from_angles(omega, phi, kappa)
    if np.abs(dm - R).max() > ROTATION_FILE_TOL:
        warnings.warn(
            f"OpenPTV .ori file {ori_path}: the rotation matrix disagrees with ω φ κ by {np.abs(dm - R).max():.3g}; "
            "the angles are used, as liboptv does",
            ConversionWarning,
            stacklevel=2,
        )
    xh, yh, c = v[15:18]
    if c <= 0:
        raise InputError(f"OpenPTV .ori file {ori_path}: camera constant must be positive, got {c}")
    glass = tuple(v[18:21])
    ap = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    if addpar_path is not None:
        addpar_path = Path(addpar_path)
        ap = _numbers(addpar_path, ".addpar")
        if len(ap) != 7:
            raise InputError(
                f"OpenPTV .addpar file {addpar_path}: expected 7 numbers (k1 k2 k3 p1 p2 scx she), found {len(ap)}"
            )
        if ap[5] <= 0 or abs(ap[6]) >= np.pi / 2:
            raise InputError(f"OpenPTV .addpar file {addpar_path}: scx must be > 0 and |she| < π/2")
    return OpenPTVCalibration(X0, omega, phi, kappa, xh, yh, c, glass, *ap[:5], scx=ap[5], she=ap[6])


def write_openptv_files(calib: OpenPTVCalibration, ori_path, addpar_path) -> None:
    """Write ``.ori`` and ``.addpar`` in liboptv's layout (``write_ori``) with full float precision."""

    def f(x) -> str:
        return repr(float(x))

    R = calib.rotation
    lines = [
        " ".join(f(x) for x in calib.projection_centre_mm),
        "    " + " ".join(f(x) for x in (calib.omega, calib.phi, calib.kappa)),
        "",
        *("    " + " ".join(f(x) for x in row) for row in R),
        "",
        f"    {f(calib.xh_mm)} {f(calib.yh_mm)}",
        f"    {f(calib.c_mm)}",
        "",
        "    " + " ".join(f(x) for x in calib.glass_vector_mm),
        "",
    ]
    ori_path, addpar_path = Path(ori_path), Path(addpar_path)
    ori_path.parent.mkdir(parents=True, exist_ok=True)
    addpar_path.parent.mkdir(parents=True, exist_ok=True)
    ori_path.write_text("\n".join(lines))
    addpar_path.write_text(" ".join(f(x) for x in (*calib.brown, calib.scx, calib.she)) + "\n")


def read_openptv(ori_path, addpar_path, size, pixel_mm, name: str, *, warn_px: float = 1e-6) -> Camera:
    """Read an OpenPTV camera → :class:`Camera`. ``size`` (w, h) [px], ``pixel_mm`` [mm] as in ``ptv.par``.

    When the conversion is not exact (see the module note) a :class:`ConversionWarning` gives the residual
    [px] if it exceeds ``warn_px``; the residual is also kept in ``camera.extra["openptv"]``.
    Use :func:`read_openptv_files` + :func:`openptv_to_camera` for the full :class:`ConversionReport`.
    """
    calib = read_openptv_files(ori_path, addpar_path)
    cam, rep = openptv_to_camera(calib, name, size, pixel_mm)
    if not rep.exact and rep.max_residual_px > warn_px:
        warnings.warn(
            f"{ori_path}: OpenPTV → thesis model {rep.note}; max residual {rep.max_residual_px:.2e} px "
            f"(rms {rep.rms_residual_px:.2e} px over {rep.n_points} points)",
            ConversionWarning,
            stacklevel=2,
        )
    return cam


def write_openptv(camera: Camera, ori_path, addpar_path, *, warn_px: float = 1e-6) -> ConversionReport:
    """Write ``camera`` as OpenPTV ``.ori`` + ``.addpar``; returns the :class:`ConversionReport`
    (and warns with the residual [px] when the conversion is fitted and worse than ``warn_px``).
    Pixel size and image size go to OpenPTV's ``ptv.par`` (not written here)."""
    calib, rep = camera_to_openptv(camera)
    write_openptv_files(calib, ori_path, addpar_path)
    if not rep.exact and rep.max_residual_px > warn_px:
        warnings.warn(
            f"{ori_path}: thesis model → OpenPTV {rep.note}; max residual {rep.max_residual_px:.2e} px",
            ConversionWarning,
            stacklevel=2,
        )
    return rep


def _check_size_pixel(size, pixel_mm, name):
    try:
        w, h = (int(size[0]), int(size[1]))
    except (TypeError, ValueError, IndexError):
        raise InputError(f"camera {name!r}: size must be (width, height) in pixels, got {size!r}") from None
    if w != size[0] or h != size[1] or w < 2 or h < 2:
        raise InputError(f"camera {name!r}: size must be two integers >= 2, got {size!r}")
    if np.isscalar(pixel_mm):
        pixel_mm = (pixel_mm, pixel_mm)
    try:
        px, py = float(pixel_mm[0]), float(pixel_mm[1])
    except (TypeError, ValueError, IndexError):
        raise InputError(f"camera {name!r}: pixel_mm must be a float or (px, py) in mm, got {pixel_mm!r}") from None
    if not (np.isfinite(px) and np.isfinite(py) and px > 0 and py > 0):
        raise InputError(f"camera {name!r}: pixel size must be positive and finite, got {pixel_mm!r}")
    return (w, h), (px, py)
