"""The point cloud of the surface step (thesis section 6.2): 3-D points with precision, colour and provenance.

Every array has the points on its first axis; optional parts are ``None``. Units: xyz [mm],
sigma (Helmert point error, eq. 6.1) [mm], cov [mm²], image_points [px] (OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dapuzzo_nb.camera.intersection import Intersection, IntersectionStatus
from dapuzzo_nb.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["PointCloud", "COV_NAMES", "cloud_from_intersection", "colour_from_image"]

COV_NAMES = ("cov_xx", "cov_xy", "cov_xz", "cov_yy", "cov_yz", "cov_zz")
_COV_IDX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def cov_to_columns(cov: np.ndarray) -> np.ndarray:
    """(n, 3, 3) → (n, 6) upper triangle in the order of :data:`COV_NAMES`."""
    return np.stack([cov[:, i, j] for i, j in _COV_IDX], axis=1)


def cov_from_columns(cols: np.ndarray) -> np.ndarray:
    """(n, 6) upper triangle (order :data:`COV_NAMES`) → symmetric (n, 3, 3)."""
    cols = np.asarray(cols, dtype=np.float64)
    cov = np.empty((cols.shape[0], 3, 3))
    for c, (i, j) in enumerate(_COV_IDX):
        cov[:, i, j] = cols[:, c]
        cov[:, j, i] = cols[:, c]
    return cov


@dataclass(frozen=True, eq=False)
class PointCloud:
    """n measured surface points.

    xyz (n, 3) float64 [mm]; sigma (n,) Helmert point error [mm]; cov (n, 3, 3) [mm²];
    colour (n,) uint8 grey or (n, 3) uint8 RGB, from the template image;
    image_points (n, k, 2) [px] per camera (NaN where unseen) with camera_names (k,);
    diagnostics: dict name → (n,) array (LSM σ0, ZNCC, a1 a2 b1 b2 per search image, …).
    """

    xyz: np.ndarray
    sigma: np.ndarray | None = None
    cov: np.ndarray | None = None
    colour: np.ndarray | None = None
    image_points: np.ndarray | None = None
    camera_names: tuple[str, ...] = ()
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self):
        xyz = np.ascontiguousarray(np.asarray(self.xyz, dtype=np.float64))
        if xyz.ndim == 1 and xyz.size == 0:
            xyz = xyz.reshape(0, 3)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise InputError(f"PointCloud: 'xyz' must have shape (n, 3), got {xyz.shape}")
        if not np.isfinite(xyz).all():
            raise InputError("PointCloud: 'xyz' holds NaN or infinite coordinates (keep only intersected points)")
        n = xyz.shape[0]
        object.__setattr__(self, "xyz", xyz)
        if self.sigma is not None:
            s = np.asarray(self.sigma, dtype=np.float64).reshape(-1)
            if s.shape != (n,):
                raise InputError(f"PointCloud: 'sigma' must have shape ({n},), got {s.shape}")
            object.__setattr__(self, "sigma", s)
        if self.cov is not None:
            c = np.asarray(self.cov, dtype=np.float64)
            if c.shape != (n, 3, 3):
                raise InputError(f"PointCloud: 'cov' must have shape ({n}, 3, 3), got {c.shape}")
            object.__setattr__(self, "cov", c)
        if self.colour is not None:
            col = np.asarray(self.colour)
            if col.shape not in ((n,), (n, 3)):
                raise InputError(f"PointCloud: 'colour' must have shape ({n},) or ({n}, 3), got {col.shape}")
            if col.dtype != np.uint8:
                if np.issubdtype(col.dtype, np.floating) and not np.isfinite(col).all():
                    raise InputError("PointCloud: 'colour' holds NaN")
                if col.size and (col.min() < 0 or col.max() > 255):
                    raise InputError("PointCloud: 'colour' values must lie in 0..255")
                col = np.rint(col).astype(np.uint8)
            object.__setattr__(self, "colour", col)
        names = tuple(str(c) for c in self.camera_names)
        object.__setattr__(self, "camera_names", names)
        if self.image_points is not None:
            ip = np.asarray(self.image_points, dtype=np.float64)
            if ip.ndim != 3 or ip.shape[0] != n or ip.shape[2] != 2:
                raise InputError(f"PointCloud: 'image_points' must have shape ({n}, k, 2), got {ip.shape}")
            if not names:
                names = tuple(f"cam{j}" for j in range(ip.shape[1]))
                object.__setattr__(self, "camera_names", names)
            if len(names) != ip.shape[1]:
                raise InputError(f"PointCloud: {len(names)} camera_names for {ip.shape[1]} cameras of 'image_points'")
            object.__setattr__(self, "image_points", ip)
        elif names:
            raise InputError("PointCloud: 'camera_names' given without 'image_points'")
        if len(set(names)) != len(names):
            raise InputError(f"PointCloud: camera names must be unique, got {names}")
        diag = {}
        for key, val in dict(self.diagnostics).items():
            a = np.asarray(val)
            if a.shape != (n,):
                raise InputError(f"PointCloud: diagnostic {key!r} must have shape ({n},), got {a.shape}")
            diag[str(key)] = a
        object.__setattr__(self, "diagnostics", diag)

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def sigma_xyz(self) -> np.ndarray | None:
        """σX, σY, σZ (n, 3) [mm] from the covariance, or None."""
        if self.cov is None:
            return None
        return np.sqrt(np.diagonal(self.cov, axis1=1, axis2=2))

    @property
    def centre(self) -> np.ndarray:
        """Centre of the bounding box [mm]."""
        if len(self) == 0:
            raise InputError("PointCloud: the cloud is empty")
        return 0.5 * (self.xyz.min(axis=0) + self.xyz.max(axis=0))

    def template_pixels(self, camera_name: str | None = None) -> np.ndarray:
        """(n, 2) image points of one camera (default: the first, the template) [px]."""
        if self.image_points is None:
            raise InputError("PointCloud: the cloud has no image points")
        j = 0 if camera_name is None else self.camera_index(camera_name)
        return self.image_points[:, j, :]

    def camera_index(self, camera_name: str) -> int:
        try:
            return self.camera_names.index(camera_name)
        except ValueError:
            raise InputError(f"PointCloud: camera {camera_name!r} not in {self.camera_names}") from None

    def subset(self, mask) -> PointCloud:
        """The points selected by a boolean mask (n,) or an index array."""
        idx = np.asarray(mask)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise InputError(f"PointCloud.subset: boolean mask must have shape ({len(self)},), got {idx.shape}")
        elif not np.issubdtype(idx.dtype, np.integer) and idx.size:
            raise InputError("PointCloud.subset: 'mask' must be boolean or integer indices")

        def take(a):
            return None if a is None else a[idx]

        return PointCloud(
            xyz=self.xyz[idx],
            sigma=take(self.sigma),
            cov=take(self.cov),
            colour=take(self.colour),
            image_points=take(self.image_points),
            camera_names=self.camera_names,
            diagnostics={k: v[idx] for k, v in self.diagnostics.items()},
        )

    def to_dataframe(self) -> pd.DataFrame:
        """One row per point: x_mm y_mm z_mm, sigma_mm, cov_*, grey or red green blue, u_<cam> v_<cam>, diagnostics."""
        cols: dict[str, np.ndarray] = {"x_mm": self.xyz[:, 0], "y_mm": self.xyz[:, 1], "z_mm": self.xyz[:, 2]}
        if self.sigma is not None:
            cols["sigma_mm"] = self.sigma
        if self.cov is not None:
            for name, col in zip(COV_NAMES, cov_to_columns(self.cov).T):
                cols[name] = col
        if self.colour is not None:
            if self.colour.ndim == 1:
                cols["grey"] = self.colour
            else:
                cols["red"], cols["green"], cols["blue"] = self.colour.T
        if self.image_points is not None:
            for j, name in enumerate(self.camera_names):
                cols[f"u_{name}"] = self.image_points[:, j, 0]
                cols[f"v_{name}"] = self.image_points[:, j, 1]
        for k, v in self.diagnostics.items():
            if k in cols:
                raise InputError(f"PointCloud: diagnostic name {k!r} clashes with a standard column")
            cols[k] = v
        import pandas as pd

        return pd.DataFrame(cols)


def colour_from_image(image, pixels_px) -> np.ndarray:
    """Colour of the points from the template image: bilinear at the pixels (n, 2) (OpenCV convention).

    image (h, w) grey or (h, w, 3) RGB → uint8 (n,) or (n, 3); pixels outside the image or NaN raise.
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InputError(f"colour_from_image: image must be (h, w) or (h, w, 3), got {img.shape}")
    uv = np.asarray(pixels_px, dtype=np.float64).reshape(-1, 2)
    h, w = img.shape[:2]
    if not np.isfinite(uv).all() or (uv < 0).any() or (uv[:, 0] > w - 1).any() or (uv[:, 1] > h - 1).any():
        raise InputError("colour_from_image: pixels must be finite and inside the image")
    j0 = np.clip(np.floor(uv[:, 0]).astype(int), 0, max(w - 2, 0))
    i0 = np.clip(np.floor(uv[:, 1]).astype(int), 0, max(h - 2, 0))
    fx = uv[:, 0] - j0
    fy = uv[:, 1] - i0
    j1 = np.minimum(j0 + 1, w - 1)
    i1 = np.minimum(i0 + 1, h - 1)
    f = img.astype(np.float64)
    if f.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    val = f[i0, j0] * (1 - fx) * (1 - fy) + f[i0, j1] * fx * (1 - fy) + f[i1, j0] * (1 - fx) * fy + f[i1, j1] * fx * fy
    return np.clip(np.rint(val), 0, 255).astype(np.uint8)


def cloud_from_intersection(
    inter: Intersection,
    image_points_px,
    *,
    colour=None,
    diagnostics: dict | None = None,
    keep: str = "ok",
) -> PointCloud:
    """Point cloud from a :class:`~dapuzzo_nb.surface.Intersection` and the image points it used.

    keep: "ok" (status ok only; the thesis's cloud of table 6.1 before the blunder cut is
    ``"ok+blunder"``) or "finite" (every point with finite coordinates). colour and diagnostics
    are per input point (n,) and are subset the same way; ``diagnostics`` also gets ``status``,
    ``sigma0``, ``n_rays`` and ``angle_deg`` of the intersection.
    """
    ip = np.asarray(image_points_px, dtype=np.float64)
    n = len(inter)
    if ip.shape != (n, len(inter.camera_names), 2):
        raise InputError(
            f"cloud_from_intersection: 'image_points_px' must have shape {(n, len(inter.camera_names), 2)}"
        )
    if keep == "ok":
        mask = inter.status == IntersectionStatus.OK
    elif keep == "ok+blunder":
        mask = (inter.status == IntersectionStatus.OK) | (inter.status == IntersectionStatus.BLUNDER)
    elif keep == "finite":
        mask = np.isfinite(inter.xyz).all(axis=1) & np.isfinite(inter.cov).all(axis=(1, 2))
    else:
        raise InputError(f"cloud_from_intersection: 'keep' must be 'ok', 'ok+blunder' or 'finite', not {keep!r}")
    mask &= np.isfinite(inter.xyz).all(axis=1)
    diag = {"status": inter.status, "sigma0": inter.sigma0, "n_rays": inter.n_rays, "angle_deg": inter.angle_deg}
    for key, val in (diagnostics or {}).items():
        a = np.asarray(val)
        if a.shape != (n,):
            raise InputError(f"cloud_from_intersection: diagnostic {key!r} must have shape ({n},)")
        diag[str(key)] = a
    col = None if colour is None else np.asarray(colour)[mask]
    return PointCloud(
        xyz=inter.xyz[mask],
        sigma=inter.sigma[mask],
        cov=inter.cov[mask],
        colour=col,
        image_points=ip[mask],
        camera_names=inter.camera_names,
        diagnostics={k: v[mask] for k, v in diag.items()},
    )
