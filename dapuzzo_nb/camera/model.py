"""The thesis camera model: collinearity + interior orientation + Brown/affinity/shear (ch. 3).

See :mod:`dapuzzo_nb.camera.kernels` for the conventions (object space in mm, camera looks along −z,
pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dapuzzo_nb.errors import InputError

from . import kernels as K

DISTORTION_NAMES = ("k1", "k2", "k3", "p1", "p2", "sc", "sh")


def rotation_from_angles(omega: float, phi: float, kappa: float) -> np.ndarray:
    """R = Rx(ω) Ry(φ) Rz(κ) [angles in radians], camera → object (OpenPTV / Luhmann convention)."""
    co, so = np.cos(omega), np.sin(omega)
    cp, sp = np.cos(phi), np.sin(phi)
    ck, sk = np.cos(kappa), np.sin(kappa)
    return np.array(
        [
            [cp * ck, -cp * sk, sp],
            [co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp],
            [so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp],
        ]
    )


def angles_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_angles`: (ω, φ, κ) in radians, φ in [−π/2, π/2]."""
    R = np.asarray(R, dtype=float)
    phi = float(np.arcsin(np.clip(R[0, 2], -1.0, 1.0)))
    omega = float(np.arctan2(-R[1, 2], R[2, 2]))
    kappa = float(np.arctan2(-R[0, 1], R[0, 0]))
    return omega, phi, kappa


def look_at_rotation(centre_mm, target_mm, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation (camera → object) of a camera at ``centre_mm`` looking at ``target_mm``, image y ≈ ``up``."""
    centre = np.asarray(centre_mm, float)
    view = np.asarray(target_mm, float) - centre
    view /= np.linalg.norm(view)
    z_cam = -view  # camera looks along −z
    up = np.asarray(up, float)
    x_cam = np.cross(up, z_cam)
    if np.linalg.norm(x_cam) < 1e-9:
        x_cam = np.cross((0.0, 1.0, 0.0), z_cam)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    return np.column_stack([x_cam, y_cam, z_cam])


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera (interior + exterior orientation + additional parameters).

    Attributes
    ----------
    name: camera name (also the folder name under ``images/``).
    size: image size (width, height) in pixels.
    c_mm: camera constant [mm]. xh_mm, yh_mm: principal point from the sensor centre [mm], y up.
    pixel_mm: pixel size (x, y) [mm] (interlaced fields: y doubled).
    k1 [mm⁻²], k2 [mm⁻⁴], k3 [mm⁻⁶], p1, p2 [mm⁻¹]: Brown radial and decentring distortion.
    sc: affinity (x scale, 1 = none); sh: shear [rad].
    projection_centre_mm: X0, Y0, Z0 [mm]. rotation: 3×3, camera → object axes.
    extra: free-form metadata kept through I/O.
    """

    name: str
    size: tuple[int, int]
    c_mm: float
    pixel_mm: tuple[float, float]
    projection_centre_mm: np.ndarray
    rotation: np.ndarray
    xh_mm: float = 0.0
    yh_mm: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    sc: float = 1.0
    sh: float = 0.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        R = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        if not np.isfinite(R).all() or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError(f"camera {self.name!r}: rotation is not a proper rotation matrix")
        scalars = {k: getattr(self, k) for k in ("c_mm", "xh_mm", "yh_mm", *DISTORTION_NAMES)}
        bad = [k for k, v in scalars.items() if not np.isfinite(float(v))]
        if bad or not np.isfinite(np.asarray(self.projection_centre_mm, float)).all():
            raise InputError(f"camera {self.name!r}: non-finite parameter(s) {bad or ['projection_centre_mm']}")
        object.__setattr__(self, "rotation", R)
        X0 = np.asarray(self.projection_centre_mm, dtype=float).reshape(3)
        object.__setattr__(self, "projection_centre_mm", X0)
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        object.__setattr__(self, "pixel_mm", (float(self.pixel_mm[0]), float(self.pixel_mm[1])))
        if self.c_mm <= 0 or min(self.pixel_mm) <= 0 or min(self.size) <= 1:
            raise InputError(f"camera {self.name!r}: camera constant, pixel size and image size must be positive")
        object.__setattr__(self, "_packed", self._pack())

    # --- construction helpers -------------------------------------------------------------
    @classmethod
    def from_angles(cls, name, size, c_mm, pixel_mm, projection_centre_mm, omega, phi, kappa, **kw) -> Camera:
        """Build from exterior orientation angles ω, φ, κ [rad]."""
        return cls(name, size, c_mm, pixel_mm, projection_centre_mm, rotation_from_angles(omega, phi, kappa), **kw)

    def replace(self, **changes) -> Camera:
        """A copy with some fields changed (the dataclass is frozen)."""
        return replace(self, **changes)

    @property
    def angles(self) -> tuple[float, float, float]:
        """Exterior orientation angles (ω, φ, κ) [rad]."""
        return angles_from_rotation(self.rotation)

    @property
    def distortion(self) -> dict:
        return {k: float(getattr(self, k)) for k in DISTORTION_NAMES}

    @property
    def focal_px(self) -> tuple[float, float]:
        """Camera constant in pixels (x, y)."""
        return self.c_mm / self.pixel_mm[0], self.c_mm / self.pixel_mm[1]

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """Principal point in pixels (OpenCV convention)."""
        return tuple(K.metric_to_pixel(self.packed(), self.xh_mm, self.yh_mm))

    @property
    def viewing_direction(self) -> np.ndarray:
        """Unit vector of the optical axis in object space (−z of the camera)."""
        return -self.rotation[:, 2]

    def _pack(self) -> np.ndarray:
        p = np.empty(K.N_PACKED)
        p[K.P_C] = self.c_mm
        p[K.P_XH] = self.xh_mm
        p[K.P_YH] = self.yh_mm
        p[K.P_PX], p[K.P_PY] = self.pixel_mm
        p[K.P_W], p[K.P_H] = self.size
        p[K.P_K1], p[K.P_K2], p[K.P_K3] = self.k1, self.k2, self.k3
        p[K.P_P1], p[K.P_P2] = self.p1, self.p2
        p[K.P_SC], p[K.P_SH] = self.sc, self.sh
        p[K.P_X0 : K.P_X0 + 3] = self.projection_centre_mm
        p[K.P_R : K.P_R + 9] = self.rotation.ravel()
        p.setflags(write=False)
        return p

    def packed(self) -> np.ndarray:
        """The float64 vector the numba kernels take (read-only)."""
        return self._packed

    # --- geometry ---------------------------------------------------------------------------
    def project(self, points_xyz) -> np.ndarray:
        """Object points (n, 3) [mm] → pixels (n, 2); NaN for points behind the camera."""
        pts = _as_points(points_xyz, 3)
        return K.many(K.OP_PROJECT, self.packed(), pts)

    def project_with_jacobian(self, points_xyz) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) and Jacobians d(u, v)/d(X, Y, Z) (n, 2, 3) [px/mm]."""
        pts = _as_points(points_xyz, 3)
        return K.many(K.OP_PROJECT_JAC, self.packed(), pts)

    def rays(self, pixels, tol_px: float = 1e-7) -> np.ndarray:
        """Pixels (n, 2) → unit ray directions (n, 3) from the projection centre (distortion removed)."""
        uv = _as_points(pixels, 2)
        return K.many(K.OP_RAYS, self.packed(), uv, tol_px)

    def undistort_points(self, pixels, tol_px: float = 1e-7) -> np.ndarray:
        """Measured (distorted) pixels → ideal pixels of a distortion-free camera with the same c, xh, yh."""
        return K.many(K.OP_UNDISTORT, self.packed(), _as_points(pixels, 2), tol_px)

    def distort_points(self, pixels_ideal) -> np.ndarray:
        """Inverse of :meth:`undistort_points`."""
        return K.many(K.OP_DISTORT, self.packed(), _as_points(pixels_ideal, 2))

    def depth(self, points_xyz) -> np.ndarray:
        """Distance in front of the camera along its optical axis [mm] (negative: behind)."""
        pts = _as_points(points_xyz, 3)
        return (pts - self.projection_centre_mm) @ self.viewing_direction

    def in_image(self, pixels, margin_px: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels inside the image with a margin."""
        uv = _as_points(pixels, 2)
        w, h = self.size
        ok = np.isfinite(uv).all(axis=1)
        ok &= (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px)
        ok &= (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)
        return ok

    def without_distortion(self) -> Camera:
        return self.replace(k1=0.0, k2=0.0, k3=0.0, p1=0.0, p2=0.0, sc=1.0, sh=0.0)


def _as_points(a, dim: int) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr.reshape(1, dim)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InputError(f"points: expected an array of shape (n, {dim}), got {arr.shape}")
    return arr


def epipolar_curve(template: Camera, pixel, search: Camera, depth_range_mm, n: int = 64) -> np.ndarray:
    """Epipolar curve in ``search`` of the template pixel for depths along the template's optical axis.

    Returns (n, 2) pixels of the search image (distortion included; NaN where behind the search camera).
    ``depth_range_mm`` = (near, far), measured along the template camera's viewing direction [mm].
    """
    near, far = map(float, depth_range_mm)
    if not (0 < near < far):
        raise InputError(f"depth_range_mm: must satisfy 0 < near < far, got {depth_range_mm!r}")
    ray = template.rays(np.asarray(pixel, float).reshape(1, 2))[0]
    cos_axis = float(ray @ template.viewing_direction)
    depths = np.linspace(near, far, n)
    pts = template.projection_centre_mm + np.outer(depths / cos_axis, ray)
    return search.project(pts)


def epipolar_line(template: Camera, pixel, search: Camera, depth_range_mm) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line approximation of the epipolar curve: (point on line (2,), unit direction (2,))."""
    curve = epipolar_curve(template, pixel, search, depth_range_mm, n=32)
    curve = curve[np.isfinite(curve).all(axis=1)]
    if len(curve) < 2:
        raise InputError(
            f"pixel {pixel!r} of camera {template.name!r}: its ray does not appear in camera {search.name!r} for the "
            f"depths {depth_range_mm!r} mm"
        )
    centre = curve.mean(axis=0)
    _, _, vt = np.linalg.svd(curve - centre)
    return centre, vt[0]


def undistort_image(image: np.ndarray, camera: Camera) -> np.ndarray:
    """Appendix A.2.2 (fig. A.8): image of the distortion-free camera, bilinear resampling, black outside.

    Grey (h, w) or colour (h, w, ch) images; the result has the input's dtype.
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    if (w, h) != camera.size:
        raise InputError(f"image size {(w, h)} differs from camera {camera.name!r} size {camera.size}")
    if img.ndim == 2:
        out = K.undistort_image_kernel(camera.packed(), img.astype(np.float64))
    else:
        out = np.stack(
            [K.undistort_image_kernel(camera.packed(), img[..., k].astype(np.float64)) for k in range(img.shape[2])],
            axis=-1,
        )
    if np.issubdtype(img.dtype, np.integer):
        info = np.iinfo(img.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    return out.astype(img.dtype)
