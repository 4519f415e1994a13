"""Adaptive least squares matching of many points (Gruen 1985; thesis 4.2.3, 7.5.2, tables C.1/C.2).

``match_points`` validates its input, packs the parameters into the kernel's configuration vector
(:mod:`dapuzzo_nb.matching.lsm_kernels`, layout in docs/lsm.md) and runs the kernel in parallel over
points. Every point gets a status code (:class:`LSMStatus`); only status 0 is accepted.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_kernels as K
from dapuzzo_nb.matching.status import LSMStatus, status_names

INTERPOLATIONS = {"bilinear": K.INTERP_BILINEAR, "bicubic": K.INTERP_BICUBIC, "bspline3": K.INTERP_BSPLINE3}
FORMULATIONS = {"inverse_compositional": K.FORM_INVERSE_COMPOSITIONAL, "forward": K.FORM_FORWARD}


@dataclass(frozen=True)
class LSMParams:
    """LSM options named after thesis 4.2.3.2 / 7.5.2 and table C.1 ("used LSM parameters" etc.).

    patch: patch size x, y [px] (odd); use_shift / use_affine / use_radiometric_shift /
    use_radiometric_scale: the "used LSM parameters" groups (a0 b0 / a1 a2 b1 b2 / rs / rt);
    max_sigma0 [grey levels], max_sigma_xy [px], max_shift_xy [px] ("max x,y": displacement from the
    start): quality control; epi_weight: "epi weight in P" as a multiple of the n patch pixels
    (1, 2, 4 for n, 2n, 4n; used only when epipolar lines are given); max_epipolar_px: reject points
    farther from the epipolar line; conv_shift_px, conv_affine: convergence thresholds on the
    parameter changes; max_iterations; min_zncc: optional ZNCC threshold (-1 = off); det_tol:
    determinability threshold of the adaptive suppression (Cholesky pivot / diagonal);
    formulation: "inverse_compositional" (fast, template gradients) or "forward" (Gruen);
    matched_smoothing: with bilinear resampling and the IC formulation, a second stage from the converged
    warp in which the residuals' template values are smoothed as bilinear resampling smooths the search
    patch (docs/lsm.md; removes most of the bilinear sub-pixel error at the same speed; affine kernel,
    template points on pixel centres).
    """

    patch: int | tuple[int, int] = 13
    use_shift: bool = True
    use_affine: bool = True
    use_radiometric_shift: bool = True
    use_radiometric_scale: bool = True
    max_sigma0: float = 25.0
    max_sigma_xy: float = 0.18
    max_shift_xy: float = 2.0
    epi_weight: float = 4.0
    max_epipolar_px: float = np.inf
    conv_shift_px: float = 2e-3
    conv_affine: float = 1e-3
    max_iterations: int = 20
    min_zncc: float = -1.0
    det_tol: float = 1e-3
    formulation: str = "inverse_compositional"
    matched_smoothing: bool = True

    def replace(self, **changes) -> LSMParams:
        return replace(self, **changes)

    @property
    def patch_xy(self) -> tuple[int, int]:
        p = self.patch
        px, py = (p, p) if np.isscalar(p) else tuple(p)
        return int(px), int(py)

    def validated(self) -> LSMParams:
        """Raise InputError naming the parameter if a value is impossible."""
        px, py = self.patch_xy
        for name, v in (("patch x", px), ("patch y", py)):
            if v < 3 or v % 2 == 0:
                raise InputError(f"LSMParams.patch: {name} = {v} must be odd and >= 3")
        for name in ("max_sigma0", "max_sigma_xy", "max_shift_xy", "conv_shift_px", "conv_affine", "det_tol"):
            v = float(getattr(self, name))
            if not (v > 0):
                raise InputError(f"LSMParams.{name} = {v} must be > 0")
        if not (self.epi_weight >= 0 and np.isfinite(self.epi_weight)):
            raise InputError(f"LSMParams.epi_weight = {self.epi_weight} must be finite and >= 0")
        if not (self.max_epipolar_px > 0):
            raise InputError(f"LSMParams.max_epipolar_px = {self.max_epipolar_px} must be > 0")
        if int(self.max_iterations) < 1:
            raise InputError(f"LSMParams.max_iterations = {self.max_iterations} must be >= 1")
        if self.formulation not in FORMULATIONS:
            raise InputError(f"LSMParams.formulation = {self.formulation!r}: use one of {sorted(FORMULATIONS)}")
        if not self.use_shift:
            raise InputError("LSMParams.use_shift = False: the shift a0, b0 is always estimated")
        return self

    def config(self, interpolation: str = "bilinear") -> np.ndarray:
        """The kernel configuration vector (float64[N_CFG], layout CFG_* in lsm_kernels)."""
        self.validated()
        if interpolation not in INTERPOLATIONS:
            raise InputError(f"interpolation = {interpolation!r}: use one of {sorted(INTERPOLATIONS)}")
        px, py = self.patch_xy
        c = np.zeros(K.N_CFG)
        c[K.CFG_HALF_X] = px // 2
        c[K.CFG_HALF_Y] = py // 2
        c[K.CFG_USE_SHIFT] = float(self.use_shift)
        c[K.CFG_USE_AFFINE] = float(self.use_affine)
        c[K.CFG_USE_RAD_SHIFT] = float(self.use_radiometric_shift)
        c[K.CFG_USE_RAD_SCALE] = float(self.use_radiometric_scale)
        c[K.CFG_MAX_ITER] = int(self.max_iterations)
        c[K.CFG_CONV_SHIFT] = self.conv_shift_px
        c[K.CFG_CONV_AFFINE] = self.conv_affine
        c[K.CFG_MAX_SIGMA0] = self.max_sigma0
        c[K.CFG_MAX_SIGMA_XY] = self.max_sigma_xy
        c[K.CFG_MAX_SHIFT_XY] = self.max_shift_xy
        c[K.CFG_EPI_WEIGHT] = self.epi_weight
        c[K.CFG_MAX_EPI] = self.max_epipolar_px
        c[K.CFG_INTERP] = INTERPOLATIONS[interpolation]
        c[K.CFG_MIN_ZNCC] = self.min_zncc
        c[K.CFG_DET_TOL] = self.det_tol
        c[K.CFG_FORMULATION] = FORMULATIONS[self.formulation]
        c[K.CFG_MATCHED_SMOOTHING] = float(bool(self.matched_smoothing))
        return c


def _preset(max_sigma0, max_sigma_xy, max_shift_xy, epi_weight, patch=13) -> LSMParams:
    return LSMParams(
        patch=patch, max_sigma0=max_sigma0, max_sigma_xy=max_sigma_xy, max_shift_xy=max_shift_xy, epi_weight=epi_weight
    )


#: table C.1 (matching) and C.2 (tracking) columns of the thesis
LSM_PRESETS: dict[str, LSMParams] = {
    "max": _preset(20.0, 0.18, 2.0, 4.0),
    "naoko": _preset(20.0, 0.18, 2.0, 4.0),
    "naomi": _preset(25.0, 0.20, 1.5, 4.0),
    "dummy": _preset(20.0, 0.15, 1.0, 4.0),
    "walking": _preset(25.0, 0.18, 2.0, 1.0),
    "baseball": _preset(25.0, 0.18, 2.0, 2.0),
    "tracking-walking": _preset(25.0, 0.25, 5.0, 0.0),
    "tracking-baseball": _preset(25.0, 0.25, 5.0, 0.0),
}


@dataclass(frozen=True)
class LSMResult:
    """Per-point LSM diagnostics (n points). Positions in search-image pixels (u, v).

    points (n, 2) [px]; sigma0 (n,) [grey levels]; sigma_xy (n, 2) [px]; zncc (n,); iterations (n,);
    affine (n, 6) a0 a1 a2 b0 b1 b2 (u = a0 + a1 x + a2 y, v = b0 + b1 x + b2 y, x, y template offsets);
    radiometric (n, 2) rs, rt (f = rs + rt g); epipolar_distance (n,) [px] (0 without constraint);
    shift (n, 2) displacement from the approximation [px]; n_params (n,); status (n,) LSMStatus codes.
    """

    points: np.ndarray
    sigma0: np.ndarray
    sigma_xy: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray
    affine: np.ndarray
    radiometric: np.ndarray
    epipolar_distance: np.ndarray
    shift: np.ndarray
    n_params: np.ndarray
    status: np.ndarray

    @property
    def accepted(self) -> np.ndarray:
        return self.status == LSMStatus.ACCEPTED

    @property
    def status_names(self) -> list[str]:
        return status_names(self.status)

    def __len__(self) -> int:
        return len(self.status)

    @classmethod
    def from_kernel(cls, out: np.ndarray) -> LSMResult:
        """Build from the kernel output array (n, N_OUT)."""
        return cls(
            points=out[:, [K.OUT_U, K.OUT_V]].copy(),
            sigma0=out[:, K.OUT_SIGMA0].copy(),
            sigma_xy=out[:, [K.OUT_SIGMA_U, K.OUT_SIGMA_V]].copy(),
            zncc=out[:, K.OUT_ZNCC].copy(),
            iterations=np.nan_to_num(out[:, K.OUT_ITER]).astype(np.int32),
            affine=out[:, K.OUT_A0 : K.OUT_A0 + 6].copy(),
            radiometric=out[:, [K.OUT_RS, K.OUT_RT]].copy(),
            epipolar_distance=out[:, K.OUT_EPI_DIST].copy(),
            shift=out[:, [K.OUT_SHIFT_U, K.OUT_SHIFT_V]].copy(),
            n_params=np.nan_to_num(out[:, K.OUT_N_PARAMS]).astype(np.int32),
            status=out[:, K.OUT_STATUS].astype(np.int32),
        )

    def to_frame(self):
        """pandas DataFrame of the diagnostics, one row per point."""
        import pandas as pd

        d = {
            "u": self.points[:, 0],
            "v": self.points[:, 1],
            "sigma0": self.sigma0,
            "sigma_u": self.sigma_xy[:, 0],
            "sigma_v": self.sigma_xy[:, 1],
            "zncc": self.zncc,
            "iterations": self.iterations,
        }
        for k, name in enumerate(("a0", "a1", "a2", "b0", "b1", "b2")):
            d[name] = self.affine[:, k]
        d.update(
            rs=self.radiometric[:, 0],
            rt=self.radiometric[:, 1],
            epipolar_distance=self.epipolar_distance,
            shift_u=self.shift[:, 0],
            shift_v=self.shift[:, 1],
            n_params=self.n_params,
            status=self.status,
            status_name=self.status_names,
        )
        return pd.DataFrame(d)


def prepare_image(image, interpolation: str = "bilinear", name: str = "image") -> np.ndarray:
    """The kernel's image representation: float64 grey values, or cubic B-spline coefficients."""
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"{name}: expected a 2-D grey image, got shape {img.shape}")
    if min(img.shape) < 4:
        raise InputError(f"{name}: image of shape {img.shape} is too small")
    img = np.ascontiguousarray(img, dtype=np.float64)
    if not np.isfinite(img).all():
        raise InputError(f"{name}: contains NaN or inf grey values")
    if interpolation not in INTERPOLATIONS:
        raise InputError(f"interpolation = {interpolation!r}: use one of {sorted(INTERPOLATIONS)}")
    if interpolation == "bspline3":
        img = np.ascontiguousarray(ndimage.spline_filter(img, order=3, mode="mirror"))
    return img


def _points(a, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"{name}: expected an (n, 2) array of pixels (u, v), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise InputError(f"{name}: {arr.shape[0]} rows, expected {n} (one per template point)")
    return np.ascontiguousarray(arr)


def epipolar_lines(template_camera, search_camera, template_points, depth_range_mm, near_points=None, n_samples=64):
    """Local epipolar lines (n, 4) = (u_e, v_e, du, dv) in the search image, distortion included.

    For each template pixel the epipolar curve (``dapuzzo_nb.camera.epipolar_curve``, depths along the
    template viewing direction in ``depth_range_mm``) is sampled; the line is the curve's local tangent
    at the sample nearest to ``near_points`` (n, 2) (e.g. the approximations; default: curve middle).
    """
    tp = _points(template_points, "template_points")
    near, far = map(float, depth_range_mm)
    if not (0 < near < far):
        raise InputError(f"depth_range_mm = {depth_range_mm}: must satisfy 0 < near < far")
    n = len(tp)
    rays = template_camera.rays(tp)
    cos_axis = rays @ template_camera.viewing_direction
    depths = np.linspace(near, far, int(n_samples))
    pts = (
        template_camera.projection_centre_mm[None, None, :]
        + (depths[None, :, None] / cos_axis[:, None, None]) * rays[:, None, :]
    )
    curve = search_camera.project(pts.reshape(-1, 3)).reshape(n, len(depths), 2)
    ref = None if near_points is None else _points(near_points, "near_points", n)
    finite = np.isfinite(curve).all(axis=2)  # (n, m)
    n_ok = finite.sum(axis=1)
    bad = np.nonzero(n_ok < 2)[0]
    if len(bad):
        i = int(bad[0])
        raise InputError(
            f"epipolar_lines: template point {i} {tp[i]} has no epipolar curve in camera {search_camera.name!r}"
        )
    m = curve.shape[1]
    if ref is None:
        # middle finite sample
        cum = np.cumsum(finite, axis=1)
        k = np.argmax(cum >= (n_ok[:, None] + 1) // 2, axis=1)
    else:
        d2 = ((curve - ref[:, None, :]) ** 2).sum(axis=2)
        k = np.argmin(np.where(finite, d2, np.inf), axis=1)
    rows = np.arange(n)
    # neighbours: the nearest finite samples on either side (the curve is finite on one interval)
    k0 = np.where((k > 0) & finite[rows, np.maximum(k - 1, 0)], k - 1, k)
    k1 = np.where((k < m - 1) & finite[rows, np.minimum(k + 1, m - 1)], k + 1, k)
    d = curve[rows, k1] - curve[rows, k0]
    d /= np.linalg.norm(d, axis=1)[:, None]
    out = np.column_stack([curve[rows, k], d])
    return out


def _epipolar_array(epipolar, n: int) -> tuple[np.ndarray, bool]:
    if epipolar is None:
        return np.zeros((n, 4)), False
    e = np.asarray(epipolar, dtype=np.float64)
    if e.shape != (n, 4):
        raise InputError(f"epipolar: expected an ({n}, 4) array (u_e, v_e, du, dv) per point, got shape {e.shape}")
    if not np.isfinite(e).all():
        raise InputError("epipolar: contains NaN or inf")
    norm = np.hypot(e[:, 2], e[:, 3])
    if (norm < 1e-12).any():
        raise InputError("epipolar: zero direction vector")
    e = e.copy()
    e[:, 2:] /= norm[:, None]
    return np.ascontiguousarray(e), True


def match_points(
    template_image,
    search_image,
    template_points,
    approx_points,
    *,
    patch=None,
    params: LSMParams | None = None,
    interpolation: str = "bilinear",
    epipolar=None,
    init_affine=None,
    init_radiometric=None,
) -> LSMResult:
    """Adaptive LSM of every template point against the search image (thesis 4.2.3; Gruen 1985).

    template_points, approx_points: (n, 2) pixels (u, v) in the template and search images.
    patch: patch size (odd int or (x, y)), overrides ``params.patch``. interpolation: "bilinear"
    (the thesis), "bicubic" (Keys) or "bspline3" (cubic B-spline, least sub-pixel bias).
    epipolar: None or (n, 4) local epipolar lines (u_e, v_e, du, dv) (see :func:`epipolar_lines`),
    added as one pseudo-observation of weight ``params.epi_weight * n_pixels``.
    init_affine: optional (n, 4) start a1 a2 b1 b2 (e.g. a neighbour's); init_radiometric: (n, 2) rs rt.
    """
    params = (params or LSMParams()) if patch is None else (params or LSMParams()).replace(patch=patch)
    cfg = params.config(interpolation)
    tmpl = prepare_image(template_image, interpolation, "template_image")
    srch = prepare_image(search_image, interpolation, "search_image")
    tp, init, epi, use_epi = prepare_starts(template_points, approx_points, init_affine, init_radiometric, epipolar)
    if not use_epi:
        cfg[K.CFG_EPI_WEIGHT] = 0.0
    n = len(tp)
    out = np.empty((n, K.N_OUT))
    if n:
        order = row_band_order(tp)
        out_sorted = np.empty((n, K.N_OUT))
        K.lsm_many(
            tmpl,
            srch,
            np.ascontiguousarray(tp[order]),
            np.ascontiguousarray(init[order]),
            cfg,
            np.ascontiguousarray(epi[order]),
            out_sorted,
        )
        out[order] = out_sorted
    return LSMResult.from_kernel(out)


def prepare_starts(template_points, approx_points, init_affine=None, init_radiometric=None, epipolar=None):
    """Validated kernel inputs: template points (n, 2), start vectors (n, 8) a0 a1 a2 b0 b1 b2 rs rt,
    epipolar lines (n, 4) and whether any is given (shared by the affine and second-order matchers)."""
    tp = _points(template_points, "template_points")
    n = len(tp)
    ap = _points(approx_points, "approx_points", n)
    init = np.zeros((n, 8))
    init[:, 0] = ap[:, 0]
    init[:, 3] = ap[:, 1]
    if init_affine is None:
        init[:, 1] = 1.0
        init[:, 5] = 1.0
    else:
        ia = np.asarray(init_affine, float)
        if ia.shape != (n, 4):
            raise InputError(f"init_affine: expected ({n}, 4) a1 a2 b1 b2, got shape {ia.shape}")
        init[:, [1, 2, 4, 5]] = ia
    if init_radiometric is None:
        init[:, 7] = 1.0
    else:
        ir = np.asarray(init_radiometric, float)
        if ir.shape != (n, 2):
            raise InputError(f"init_radiometric: expected ({n}, 2) rs rt, got shape {ir.shape}")
        init[:, 6:8] = ir
    epi, use_epi = _epipolar_array(epipolar, n)
    return tp, init, epi, use_epi


def row_band_order(tp) -> np.ndarray:
    """Processing order of template points: bands of 16 rows, then by u (neighbouring patches share
    cache lines, ~1.4x faster than random order); results go back to the caller's order."""
    key_v = np.where(np.isfinite(tp[:, 1]), tp[:, 1], 0.0) // 16
    key_u = np.where(np.isfinite(tp[:, 0]), tp[:, 0], 0.0)
    return np.lexsort((key_u, key_v))


__all__ = [
    "LSMParams",
    "LSMResult",
    "LSM_PRESETS",
    "match_points",
    "prepare_image",
    "epipolar_lines",
    "INTERPOLATIONS",
    "FORMULATIONS",
]


@dataclass(frozen=True)
class LSMTrace:
    """The iterations of one point: states k = 0 (start) … K (final).

    positions (K+1, 2) [px]; affine (K+1, 6); radiometric (K+1, 2) rs rt; sigma0 (K+1,) (NaN at k=0);
    template_patch (h, w); search_patches (K+1, h, w) resampled at each state; residuals (K+1, h, w)
    = template − (rs + rt · search patch) [grey]; status (K+1,) status after k iterations.
    """

    positions: np.ndarray
    affine: np.ndarray
    radiometric: np.ndarray
    sigma0: np.ndarray
    template_patch: np.ndarray
    search_patches: np.ndarray
    residuals: np.ndarray
    status: np.ndarray


def resample_patch(image, affine, half_xy, interpolation="bilinear") -> np.ndarray:
    """Search patch (2hy+1, 2hx+1) resampled at u = a0 + a1 x + a2 y, v = b0 + b1 x + b2 y (NaN outside)."""
    img = prepare_image(image, interpolation, "image")
    a0, a1, a2, b0, b1, b2 = map(float, affine)
    hx, hy = half_xy
    return K.resample_patch_kernel(img, a0, a1, a2, b0, b1, b2, int(hx), int(hy), INTERPOLATIONS[interpolation])


def trace_point(
    template_image, search_image, template_point, approx_point, *, params=None, interpolation="bilinear", max_steps=None
) -> LSMTrace:
    """Re-run the kernel with 1, 2, … iterations for one point and collect every state (for teaching)."""
    params = params or LSMParams()
    tu, tv = map(float, np.asarray(template_point, float).ravel())
    K_max = int(max_steps or params.max_iterations)
    px, py = params.patch_xy
    hx, hy = px // 2, py // 2
    states = [
        match_points(
            template_image,
            search_image,
            [[tu, tv]],
            [approx_point],
            params=params.replace(max_iterations=k),
            interpolation=interpolation,
        )
        for k in range(1, K_max + 1)
    ]
    # stop after the iteration that converged
    last = next((k for k, r in enumerate(states) if r.iterations[0] < k + 1), len(states) - 1)
    states = states[: last + 1] if last < len(states) - 1 else states
    a_start = np.array([approx_point[0], 1.0, 0.0, approx_point[1], 0.0, 1.0])
    affine = np.vstack([a_start] + [r.affine[0] for r in states])
    rad = np.vstack([[0.0, 1.0]] + [r.radiometric[0] for r in states])
    tpatch = resample_patch(template_image, (tu, 1, 0, tv, 0, 1), (hx, hy), interpolation)
    spatches = np.stack([resample_patch(search_image, a, (hx, hy), interpolation) for a in affine])
    resid = tpatch[None] - (rad[:, 0, None, None] + rad[:, 1, None, None] * spatches)
    return LSMTrace(
        positions=affine[:, [0, 3]],
        affine=affine,
        radiometric=rad,
        sigma0=np.concatenate([[np.nan], [r.sigma0[0] for r in states]]),
        template_patch=tpatch,
        search_patches=spatches,
        residuals=resid,
        status=np.concatenate([[int(LSMStatus.NOT_CONVERGED)], [r.status[0] for r in states]]).astype(int),
    )
