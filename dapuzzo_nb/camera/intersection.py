"""Forward ray intersection with covariance (thesis section 5.1.1, eq. 5.6; Helmert point error eq. 6.1).

For every object point the rays of all cameras that see it are intersected by least squares on the
collinearity equations (distortion included): observations are the measured pixels (u, v), unknowns
the object point (X, Y, Z) [mm], weights P = diag(1 / σ_uv²) from the image precision of the
matched positions (σ from least squares matching) [px].

1. initial value: the midpoint of the rays, min Σ ‖(I − d dᵀ)(X − X0)‖² (undistorted rays);
2. Gauss–Newton on v = A δX − l with A = ∂(u, v)/∂(X, Y, Z) from
   :func:`dapuzzo_nb.camera.kernels.project_point_jac`, l = observed − projected;
3. cofactor matrix Qxx = (AᵀPA)⁻¹ [mm² per unit weight], redundancy r = 2·n_rays − 3,
   σ̂0² = vᵀPv / r.

Covariance (``variance=``):

- ``"a-posteriori"`` (the thesis, eq. 5.6): C = σ̂0² Qxx. With ``sigma_px=1`` σ̂0 is the image
  residual level in px; with LSM precisions as weights σ̂0 is the ratio actual / predicted.
- ``"a-priori"``: C = Qxx, i.e. the image precisions are taken as true (σ0 = 1); use it when the
  σ of the matched positions are trusted or when there are only two rays (r = 1).

σX, σY, σZ = √diag(C); Helmert σ = √tr(C) (eq. 6.1).

Blunders (:class:`BlunderRule`, :func:`find_blunders`): by default two rules relative to the point set itself, so
that they mean the same for a face at 1 m, a room at 3 m or a calibration in metres:

- the image residuals: a point whose a-posteriori σ̂0 (its residuals standardised by the σ of its observations,
  the LSM σ of the matched positions) exceeds ``residual_factor`` (10) × the median σ̂0 of the set. With one
  redundant observation (two rays) σ̂0 = |v|/σ is half-normal and the rule is a 6.7-sigma test, with three rays
  9 sigma. Measured: it flags nothing on the synthetic head at full size (2 of 20 842 points at half size) and
  2.1 % of the points of a real rectified pair (scikit-image's motorcycle), whose median disparity error is 0.56 px
  against 0.11 px for all;
- the precision: σ relative to the ray geometry, g = σ / σ_geom with σ_geom the Helmert σ of the same rays for a
  1-px image precision (g is the point's effective image precision [px], free of distance, baseline and unit);
  a point whose log g lies more than ``precision_spread`` (5) robust standard deviations (1.4826 · MAD) above
  the set's median is a blunder (obliquely seen patches whose LSM σ is off the set's).

Floors keep both rules quiet on exact data: σ̂0 ≤ 1 (residuals within the observations' own σ) and g within twice
the median are never blunders.

The thesis's absolute rule — σ above 1.5 mm is a blunder (table 6.1, the dummy head at 1 m) — is
``BlunderRule.thesis()`` (``sigma_mm=1.5``; with our image-residual limit of 0.5 px), kept to reproduce the
dummy-head tables; ``sigma_mm`` and ``residual_px`` are the absolute limits for users who know their scene.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np
from numba import njit

from dapuzzo_nb import status as S
from dapuzzo_nb.camera import kernels as K
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.threads import run_chunks

__all__ = [
    "Intersection",
    "IntersectionStatus",
    "BlunderRule",
    "BLUNDER_RULES",
    "blunder_rule",
    "find_blunders",
    "forward_intersection",
    "pack_cameras",
]


class IntersectionStatus(IntEnum):
    """Per-point status codes of :func:`forward_intersection` (values of :mod:`dapuzzo_nb.status`)."""

    OK = S.OK
    TOO_FEW_RAYS = S.TOO_FEW_RAYS
    ILL_CONDITIONED = S.ILL_CONDITIONED  # near-parallel rays (intersection angle below ``min_angle_deg``)
    BEHIND_CAMERA = S.BEHIND_CAMERA
    BLUNDER = S.BLUNDER  # the blunder rule (:class:`BlunderRule`; absolute: ``blunder_mm``, ``max_residual_px``)


VARIANCES = ("a-posteriori", "a-priori", "pooled")


@dataclass(frozen=True, eq=False)
class Intersection:
    """Result of :func:`forward_intersection` for n points seen by k cameras.

    xyz (n, 3) [mm]; cov (n, 3, 3) [mm²]; sigma_xyz (n, 3) [mm]; sigma (n,) Helmert point error [mm];
    sigma0 (n,) a-posteriori σ̂0 (unit weight; px when sigma_px = 1; NaN where redundancy is 0);
    residuals_px (n, k, 2) observed − projected [px] (NaN where a camera does not see the point);
    n_rays (n,); redundancy (n,) = 2·n_rays − 3; status (n,) int8, see :class:`IntersectionStatus`;
    angle_deg (n,) intersection angle of the widest pair of rays (lines) [deg], in [0, 90];
    camera_names (k,); variance: "a-posteriori", "a-priori" or "pooled"; messages: what a blunder rule removed
    (:func:`find_blunders`, when it is more than a small share).
    xyz and cov are NaN only where status is "too few rays" (or the normal matrix is singular).
    """

    xyz: np.ndarray
    cov: np.ndarray
    sigma_xyz: np.ndarray
    sigma: np.ndarray
    sigma0: np.ndarray
    residuals_px: np.ndarray
    n_rays: np.ndarray
    redundancy: np.ndarray
    status: np.ndarray
    angle_deg: np.ndarray
    camera_names: tuple[str, ...]
    variance: str
    messages: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of points with status "ok"."""
        return self.status == IntersectionStatus.OK

    def status_names(self) -> np.ndarray:
        """Status of each point as its name (object array of str)."""
        return np.array(S.status_names(self.status), dtype=object)

    def counts(self) -> dict[str, int]:
        """Number of points per status name (every intersection status, 0 where none)."""
        return {S.status_name(code): int(np.sum(self.status == code)) for code in IntersectionStatus}


def pack_cameras(cameras) -> np.ndarray:
    """Cameras → (k, N_PACKED) float64 array of :meth:`Camera.packed` rows."""
    cams = list(cameras)
    if not cams:
        raise InputError("forward_intersection: 'cameras' is empty")
    bad = [i for i, c in enumerate(cams) if not hasattr(c, "packed")]
    if bad:
        raise InputError(f"forward_intersection: 'cameras' item(s) {bad} are not Camera objects")
    return np.ascontiguousarray(np.stack([np.asarray(c.packed(), dtype=np.float64) for c in cams]))


@njit(cache=True, nogil=True, fastmath=False)
def _inv3_sym(a, inv):
    """Inverse of a symmetric 3×3 matrix by cofactors into ``inv`` (NaN if singular); returns the determinant."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    if det == 0.0 or not np.isfinite(det):
        for r in range(3):
            for c in range(3):
                inv[r, c] = np.nan
        return det
    inv[0, 0] = c00 / det
    inv[1, 0] = c01 / det
    inv[2, 0] = c02 / det
    inv[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) / det
    inv[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) / det
    inv[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) / det
    inv[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) / det
    inv[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) / det
    inv[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) / det
    return det


@njit(cache=True, nogil=True, fastmath=False)
def _intersect_kernel(
    cams,
    uv,
    sig,
    cos_max,
    max_iter,
    tol_mm,
    a_posteriori,
    blunder_mm,
    max_res_px,
    xyz,
    cov,
    res,
    s0,
    nr,
    status,
    ang,
    dirs,
    seen,
    mat,
    vec,
):
    """Kernel of :func:`forward_intersection`; sig (n, k, 2) σ [px]; cos_max = cos(min angle).

    Fills xyz (n, 3) [mm], cov (n, 3, 3) [mm²], res (n, k, 2) [px], s0, nr, status, ang [deg] (NaN / 0 on entry);
    scratch dirs (k, 3), seen (k,), mat (4, 3, 3), vec (3, 3). The caller allocates everything: each
    np.full / np.zeros in a kernel is one more compilation (about 0.1 s each).
    Serial on purpose: on the 2-core project machine ``parallel=True`` + ``prange`` measured slower
    (92 216 points: 0.31 s vs 0.24 s) and doubled the compile time (11 s vs 6 s CPU); ``nogil``
    lets :func:`forward_intersection` split large clouds over the thread pool.
    """
    n = uv.shape[0]
    k = uv.shape[1]
    A = mat[0]
    Ainv = mat[1]
    N = mat[2]
    Ninv = mat[3]
    bvec = vec[0]
    X = vec[1]
    g = vec[2]
    for i in range(n):
        m = 0
        for j in range(k):
            seen[j] = False
            if np.isfinite(uv[i, j, 0]) and np.isfinite(uv[i, j, 1]):
                d0, d1, d2 = K.pixel_to_ray_point(cams[j], uv[i, j, 0], uv[i, j, 1], 1e-7)
                dirs[j, 0] = d0
                dirs[j, 1] = d1
                dirs[j, 2] = d2
                seen[j] = True
                m += 1
        nr[i] = m
        if m < 2:
            status[i] = S.TOO_FEW_RAYS
            continue
        # intersection angle: the widest pair of rays
        cmin = 1.0
        for a in range(k):
            if not seen[a]:
                continue
            for b in range(a + 1, k):
                if not seen[b]:
                    continue
                cab = abs(dirs[a, 0] * dirs[b, 0] + dirs[a, 1] * dirs[b, 1] + dirs[a, 2] * dirs[b, 2])
                if cab < cmin:
                    cmin = cab
        ill = cmin > cos_max
        ang[i] = np.degrees(np.arccos(min(cmin, 1.0)))
        # midpoint of the rays: Σ (I − d dᵀ) X = Σ (I − d dᵀ) X0
        for r in range(3):
            bvec[r] = 0.0
            for c in range(3):
                A[r, c] = 0.0
        for j in range(k):
            if not seen[j]:
                continue
            for r in range(3):
                for c in range(3):
                    e = (1.0 if r == c else 0.0) - dirs[j, r] * dirs[j, c]
                    A[r, c] += e
                    bvec[r] += e * cams[j, K.P_X0 + c]
        det = _inv3_sym(A, Ainv)
        if not np.isfinite(det) or det <= 1e-14 * (A[0, 0] + A[1, 1] + A[2, 2]) ** 3:
            status[i] = S.ILL_CONDITIONED
            continue
        for r in range(3):
            X[r] = Ainv[r, 0] * bvec[0] + Ainv[r, 1] * bvec[1] + Ainv[r, 2] * bvec[2]
        # Gauss–Newton on the collinearity equations, then one final pass at the converged point for the
        # residuals, vᵀPv and Qxx = N⁻¹: one loop, so that project_point_jac is compiled in once
        behind = False
        final = False
        it = 0
        vpv = 0.0
        maxres = 0.0
        for r in range(3):
            for c in range(3):
                Ninv[r, c] = 0.0
        while True:
            for r in range(3):
                g[r] = 0.0
                for c in range(3):
                    N[r, c] = 0.0
            for j in range(k):
                if not seen[j]:
                    continue
                p = K.project_point_jac(cams[j], X[0], X[1], X[2])
                if not np.isfinite(p[0]):
                    behind = True
                    if final:
                        continue  # the final pass keeps the other rays' residuals
                    break
                for q in range(2):
                    w = 1.0 / (sig[i, j, q] * sig[i, j, q])
                    lq = uv[i, j, q] - p[q]
                    if final:
                        res[i, j, q] = lq
                        vpv += w * lq * lq
                        maxres = max(maxres, abs(lq))
                    for r in range(3):
                        jr = p[2 + 3 * q + r]
                        g[r] += w * jr * lq
                        for c in range(3):
                            N[r, c] += w * jr * p[2 + 3 * q + c]
            if behind:
                break  # Qxx of the final pass: the last Gauss–Newton N⁻¹
            det = _inv3_sym(N, Ninv)
            if final:
                break
            if not np.isfinite(det) or det <= 0.0:
                final = True
                continue
            step = 0.0
            for r in range(3):
                dx = Ninv[r, 0] * g[0] + Ninv[r, 1] * g[1] + Ninv[r, 2] * g[2]
                X[r] += dx
                step += dx * dx
            it += 1
            if np.sqrt(step) < tol_mm or it >= max_iter:
                final = True
        xyz[i, 0] = X[0]
        xyz[i, 1] = X[1]
        xyz[i, 2] = X[2]
        if behind and not final:
            status[i] = S.BEHIND_CAMERA
            continue
        red = 2 * m - 3
        s0[i] = np.sqrt(vpv / red)
        f = s0[i] * s0[i] if a_posteriori else 1.0
        for r in range(3):
            for c in range(3):
                cov[i, r, c] = f * Ninv[r, c]
        if behind:
            status[i] = S.BEHIND_CAMERA
        elif ill or not np.isfinite(cov[i, 0, 0]):
            status[i] = S.ILL_CONDITIONED
        else:
            tr = cov[i, 0, 0] + cov[i, 1, 1] + cov[i, 2, 2]
            if np.sqrt(tr) > blunder_mm or maxres > max_res_px:
                status[i] = S.BLUNDER


def _sigma_array(sigma_px, n: int, k: int) -> np.ndarray:
    s = np.asarray(sigma_px, dtype=np.float64)
    if s.ndim == 0:
        s = np.full((n, k, 2), float(s))
    elif s.shape == (n, k):
        s = np.repeat(s[:, :, None], 2, axis=2)
    elif s.shape != (n, k, 2):
        raise InputError(
            f"forward_intersection: 'sigma_px' must be a scalar, ({n}, {k}) or ({n}, {k}, 2); got {s.shape}"
        )
    return np.ascontiguousarray(s)


def forward_intersection(
    cameras,
    image_points_px,
    sigma_px=1.0,
    *,
    variance: str = "a-posteriori",
    blunder_mm: float | None = None,
    max_residual_px: float | None = None,
    min_angle_deg: float = 1.0,
    max_iter: int = 20,
    tol_mm: float = 1e-9,
) -> Intersection:
    """Least-squares forward intersection of the rays of ≥ 2 cameras (section 5.1.1, eq. 5.6, eq. 6.1).

    cameras: k :class:`~dapuzzo_nb.camera.Camera`; image_points_px: (n, k, 2) measured (distorted)
    pixels, NaN where a camera does not see the point ((k, 2) for one point); sigma_px: image
    precision [px], scalar, (n, k) or (n, k, 2) (σ of the LSM matched positions);
    variance: "a-posteriori" (C = σ̂0² Qxx with the point's own σ̂0, the thesis), "a-priori" (C = Qxx) or
    "pooled" (C = σ̂0² Qxx with one σ̂0² pooled over all points: Σ vᵀPv / Σ redundancy).
    blunder_mm: Helmert σ above it → status "blunder" (absolute; 1.5 mm in table 6.1 for the dummy head; None: off,
    the default — the rules relative to the point set are :func:`find_blunders`);
    max_residual_px: any |residual| above it → "blunder" (None: off);
    min_angle_deg: widest pair of rays below this intersection angle → "ill-conditioned".
    """
    cams = list(cameras)
    packed = pack_cameras(cams)
    packed.setflags(write=False)  # the type of Camera.packed(): the camera kernels compiled for it are reused
    k = packed.shape[0]
    uv = np.asarray(image_points_px, dtype=np.float64)
    if uv.ndim == 2 and uv.shape == (k, 2):
        uv = uv[None]
    if uv.ndim != 3 or uv.shape[1:] != (k, 2):
        raise InputError(
            f"forward_intersection: 'image_points_px' must have shape (n, {k}, 2) for {k} cameras; got {uv.shape}"
        )
    uv = np.ascontiguousarray(uv)
    n = uv.shape[0]
    if np.isinf(uv).any():
        raise InputError("forward_intersection: 'image_points_px' holds infinite values (use NaN for unseen)")
    sig = _sigma_array(sigma_px, n, k)
    seen = np.isfinite(uv).all(axis=2)
    if seen.shape[0] and not (np.isfinite(sig[seen]) & (sig[seen] > 0)).all():
        raise InputError("forward_intersection: 'sigma_px' must be finite and > 0 for every observed image point")
    if variance not in VARIANCES:
        raise InputError(f"forward_intersection: 'variance' must be one of {', '.join(VARIANCES)}, not {variance!r}")
    if not (0.0 <= min_angle_deg < 90.0):
        raise InputError("forward_intersection: 'min_angle_deg' must lie in [0, 90)")
    if max_iter < 1 or not tol_mm > 0:
        raise InputError("forward_intersection: 'max_iter' must be ≥ 1 and 'tol_mm' > 0")
    bl = np.inf if blunder_mm is None else float(blunder_mm)
    mr = np.inf if max_residual_px is None else float(max_residual_px)
    if not bl > 0 or not mr > 0:
        raise InputError("forward_intersection: 'blunder_mm' and 'max_residual_px' must be > 0 (or None)")
    xyz = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    res = np.full((n, k, 2), np.nan)
    s0 = np.full(n, np.nan)
    nr = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=np.int8)
    ang = np.full(n, np.nan)
    cos_max = float(np.cos(np.radians(min_angle_deg)))

    def chunk(lo, hi):
        # the points are independent: ranges of them in the thread pool (the kernel is serial and nogil); the
        # slices are C-contiguous, so the kernel compiled for the whole arrays serves them
        _intersect_kernel(
            packed,
            uv[lo:hi],
            sig[lo:hi],
            cos_max,
            int(max_iter),
            float(tol_mm),
            variance == "a-posteriori",
            bl,
            mr,
            xyz[lo:hi],
            cov[lo:hi],
            res[lo:hi],
            s0[lo:hi],
            nr[lo:hi],
            status[lo:hi],
            ang[lo:hi],
            np.empty((k, 3)),
            np.empty(k, dtype=np.bool_),
            np.empty((4, 3, 3)),
            np.empty((3, 3)),
        )

    run_chunks(chunk, n, min_chunk=2048)
    if variance == "pooled":
        # one variance factor for the whole point set (the adjustment's σ̂0², pooled over every point's
        # redundancy): it carries the image-measurement misfit that per-point σ̂0 (1-3 residuals) cannot
        red = np.maximum(2 * nr - 3, 0).astype(np.float64)
        use = (status == 0) & (red > 0) & np.isfinite(s0)
        if use.any():
            f = float(np.sum(s0[use] ** 2 * red[use]) / np.sum(red[use]))
            cov = cov * f
            tr = np.einsum("nii->n", cov)
            with np.errstate(invalid="ignore"):
                status = np.where((status == 0) & (np.sqrt(tr) > bl), np.int8(IntersectionStatus.BLUNDER), status)
    diag = np.diagonal(cov, axis1=1, axis2=2)
    with np.errstate(invalid="ignore"):
        sigma_xyz = np.sqrt(diag)
        sigma = np.sqrt(diag.sum(axis=1))
    return Intersection(
        xyz=xyz,
        cov=cov,
        sigma_xyz=sigma_xyz,
        sigma=sigma,
        sigma0=s0,
        residuals_px=res,
        n_rays=nr,
        redundancy=np.maximum(2 * nr - 3, 0),
        status=status,
        angle_deg=ang,
        camera_names=tuple(c.name for c in cams),
        variance=variance,
    )


@dataclass(frozen=True)
class BlunderRule:
    """Which intersected points are blunders (module docstring). Each rule is off when None.

    residual_factor: σ̂0 of a point above this multiple of the set's median σ̂0 (scale-free; default 10);
    precision_spread: log(σ / σ_geom) above the set's median by this many robust standard deviations (default 5);
    sigma_mm: Helmert σ above this [mm] (absolute; the thesis: 1.5 mm for the dummy head, table 6.1);
    residual_px: an image residual above this [px] (absolute). min_points: the relative rules need at least this
    many points (the set's median and spread are estimated from them).
    """

    residual_factor: float | None = 10.0
    precision_spread: float | None = 5.0
    sigma_mm: float | None = None
    residual_px: float | None = None
    min_points: int = 20

    @classmethod
    def thesis(cls) -> BlunderRule:
        """The thesis's dummy-head rule (table 6.1): σ > 1.5 mm, with our image-residual limit of 0.5 px."""
        return cls(residual_factor=None, precision_spread=None, sigma_mm=1.5, residual_px=0.5)

    @classmethod
    def off(cls) -> BlunderRule:
        return cls(residual_factor=None, precision_spread=None)

    def validated(self) -> BlunderRule:
        for name in ("residual_factor", "precision_spread", "sigma_mm", "residual_px"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"BlunderRule.{name} = {v!r}: must be > 0 (or None: off)")
        if int(self.min_points) < 3:
            raise InputError(f"BlunderRule.min_points = {self.min_points}: must be >= 3")
        return self


#: the named blunder rules: "relative" (default, scale-free), "thesis" (σ > 1.5 mm, the dummy-head tables), "off"
BLUNDER_RULES = {"relative": BlunderRule(), "thesis": BlunderRule.thesis(), "off": BlunderRule.off()}


def blunder_rule(rule) -> BlunderRule:
    """A :class:`BlunderRule` or one of the names of :data:`BLUNDER_RULES`."""
    if isinstance(rule, BlunderRule):
        return rule.validated()
    if rule is None:
        return BLUNDER_RULES["off"]
    key = str(rule).strip().lower()
    if key not in BLUNDER_RULES:
        raise InputError(f"blunder rule {rule!r}: use a BlunderRule or one of {', '.join(BLUNDER_RULES)}")
    return BLUNDER_RULES[key]


def find_blunders(cameras, image_points_px, inter: Intersection, rule="relative", *, report_share=None):
    """(intersection with the blunders' status set to BLUNDER, {rule text: points it flagged}).

    cameras, image_points_px: those of the :func:`forward_intersection` that gave ``inter`` (the precision rule
    intersects the same rays once more with a unit image precision). Only points with status OK are judged.
    When the flagged points exceed ``report_share`` (default :data:`dapuzzo_nb.status.DISCARD_REPORT_SHARE`) of
    them, ``inter.messages`` says so, naming the rules.
    """
    rule = blunder_rule(rule)
    ok = inter.status == IntersectionStatus.OK
    n_ok = int(ok.sum())
    flagged = np.zeros(len(inter), bool)
    counts = {}

    def mark(text, m):
        m = m & ok
        counts[text] = int(m.sum())
        flagged[m] = True

    with np.errstate(invalid="ignore", divide="ignore"):
        if rule.sigma_mm is not None:
            mark(f"sigma > {rule.sigma_mm:g} mm", inter.sigma > rule.sigma_mm)
        if rule.residual_px is not None:
            rmax = np.nanmax(np.abs(np.where(np.isfinite(inter.residuals_px), inter.residuals_px, 0.0)), axis=(1, 2))
            mark(f"image residual > {rule.residual_px:g} px", rmax > rule.residual_px)
        enough = n_ok >= int(rule.min_points)
        if enough and rule.residual_factor is not None:
            s0 = inter.sigma0
            use = ok & np.isfinite(s0)
            med = float(np.median(s0[use])) if use.any() else 0.0
            if med > 0:
                # never below 1: residuals within the observations' own σ are not blunders (exact data: median ≈ 0)
                lim = max(rule.residual_factor * med, 1.0)
                mark(f"sigma0 > {rule.residual_factor:g} x the median {med:.3g}", s0 > lim)
        if enough and rule.precision_spread is not None:
            geo = forward_intersection(cameras, image_points_px, 1.0, variance="a-priori")
            g = np.log(inter.sigma / geo.sigma)
            use = ok & np.isfinite(g)
            if use.sum() >= int(rule.min_points):
                med = float(np.median(g[use]))
                mad = 1.4826 * float(np.median(np.abs(g[use] - med)))
                # at least twice the typical precision (a set of equal precisions has no spread)
                lim = med + max(rule.precision_spread * mad, np.log(2.0))
                mark(f"sigma / ray-geometry sigma above the median by > {rule.precision_spread:g} robust SD", g > lim)
    status = np.where(flagged, np.int8(IntersectionStatus.BLUNDER), inter.status).astype(inter.status.dtype)
    cov, sigma_xyz, sigma = inter.cov, inter.sigma_xyz, inter.sigma
    if inter.variance == "pooled" and flagged.any():
        # the set's variance factor without the blunders (as the pooled factor of forward_intersection excludes
        # the points its own rules flag)
        red = inter.redundancy.astype(np.float64)
        s02 = np.where(np.isfinite(inter.sigma0), inter.sigma0, 0.0) ** 2

        def pooled(m):
            m = m & (red > 0)
            return float(np.sum(s02[m] * red[m]) / np.sum(red[m])) if m.any() else 0.0

        f_old, f_new = pooled(ok), pooled(ok & ~flagged)
        if f_old > 0 and f_new > 0:
            r = f_new / f_old
            cov, sigma_xyz, sigma = cov * r, sigma_xyz * np.sqrt(r), sigma * np.sqrt(r)
    messages = list(inter.messages)
    n_bad = int(flagged.sum())
    share = S.DISCARD_REPORT_SHARE if report_share is None else float(report_share)
    if n_ok and n_bad > share * n_ok:
        rules = "; ".join(f"{t}: {c}" for t, c in counts.items() if c)
        messages.append(
            f"forward intersection: {n_bad} of {n_ok} points ({100.0 * n_bad / n_ok:.1f} %) are blunders ({rules})"
        )
    out = replace(inter, status=status, cov=cov, sigma_xyz=sigma_xyz, sigma=sigma, messages=tuple(messages))
    return out, counts
