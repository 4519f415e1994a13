"""Adaptive least squares matching of many points (Gruen 1985; thesis 4.1, 4.2.3, 7.5.2, tables C.1/C.2).

:class:`LSMParams` holds every option of one LSM (checked by :meth:`LSMParams.validated`) and builds the
kernel's :class:`~dapuzzo_nb.matching.lsm_core.LSMConfig`. :func:`match_points` validates its input and runs
the kernel of the chosen shape function and formulation (:mod:`dapuzzo_nb.matching.lsm_kernels`) over all
points, in parallel or one after the other. Every point gets a status code (:mod:`dapuzzo_nb.status`); only
0 is accepted.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.lsm_kernels import MATCH_SERIAL
from dapuzzo_nb.status import OK, status_names
from dapuzzo_nb.threads import run_chunks

INTERPOLATIONS = {"bilinear": C.INTERP_BILINEAR, "bicubic": C.INTERP_BICUBIC, "bspline3": C.INTERP_BSPLINE3}
FORMULATIONS = {"inverse_compositional": C.FORM_INVERSE_COMPOSITIONAL, "forward": C.FORM_FORWARD}
WARPS = {"affine": C.ORDER_AFFINE, "quadratic": C.ORDER_QUADRATIC}


@dataclass(frozen=True)
class LSMParams:
    """LSM options named after thesis 4.2.3.2 / 7.5.2 and table C.1 ("used LSM parameters" etc.).

    patch: patch size x, y [px] (odd); use_shift / use_affine / use_radiometric_shift /
    use_radiometric_scale: the "used LSM parameters" groups (a0 b0 / a1 a2 b1 b2 and, for the second order,
    a3…b5 / rs / rt); max_sigma0 [grey levels of the template], max_sigma_xy [px], max_shift_xy [px]
    ("max x,y": displacement from the start): quality control; epi_weight: "epi weight in P" as a multiple
    of the n patch pixels (1, 2, 4 for n, 2n, 4n; used only when epipolar lines are given);
    max_epipolar_px: reject points farther from the epipolar line; conv_shift_px, conv_affine: convergence
    thresholds on the parameter changes; max_iterations; min_zncc: optional ZNCC threshold (-1 = off);
    det_tol: determinability threshold of the suppression (Cholesky pivot / diagonal).
    warp: shape function, "affine" (Gruen 1985, the thesis) or "quadratic" (second order, Lu & Cary 2000;
    docs/lsm_quadratic.md); formulation: "inverse_compositional" (fast, template gradients) or "forward"
    (Gruen); interpolation: "bilinear" (the thesis), "bicubic" (Keys) or "bspline3" (cubic B-spline).
    matched_smoothing: with bilinear resampling and the IC formulation, a second stage from the converged
    warp in which the residuals' template values are smoothed as bilinear resampling smooths the search
    patch (docs/lsm.md; template points on pixel centres).
    adaptive: Gruen's adaptive parameter selection — a shape or radiometric parameter whose multiple
    correlation with the parameters before it (shifts first) exceeds ``max_correlation`` is not determinable
    and is suppressed from the start; after a first convergence every remaining one whose change from its start
    is not significant (|Δp| < significance · σ_p) is excluded and the point is adjusted again without it
    (docs/lsm.md "Adaptive LSM").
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
    warp: str = "affine"
    formulation: str = "inverse_compositional"
    interpolation: str = "bilinear"
    matched_smoothing: bool = True
    adaptive: bool = False
    significance: float = 2.5
    max_correlation: float = 0.95

    def replace(self, **changes) -> LSMParams:
        return replace(self, **changes)

    @property
    def patch_xy(self) -> tuple[int, int]:
        p = self.patch
        px, py = (p, p) if np.isscalar(p) else tuple(p)
        return int(px), int(py)

    @property
    def kind(self) -> int:
        """The kernel kind (``lsm_core.KIND_*``) of the warp order and formulation."""
        return C.KINDS[(WARPS[self.warp], FORMULATIONS[self.formulation])]

    def validated(self) -> LSMParams:
        """Raise InputError naming the parameter if a value is impossible."""
        px, py = self.patch_xy
        V.integer(px, "LSMParams.patch (x)", minimum=3, odd=True)
        V.integer(py, "LSMParams.patch (y)", minimum=3, odd=True)
        for name in ("max_sigma0", "max_sigma_xy", "max_shift_xy", "conv_shift_px", "conv_affine", "det_tol"):
            V.positive(getattr(self, name), f"LSMParams.{name}")
        V.number(self.epi_weight, "LSMParams.epi_weight", minimum=0.0, strict=False)
        V.number(self.max_epipolar_px, "LSMParams.max_epipolar_px", minimum=0.0, finite=False)
        V.integer(self.max_iterations, "LSMParams.max_iterations", minimum=1)
        V.choice(self.warp, "LSMParams.warp", tuple(WARPS))
        V.choice(self.formulation, "LSMParams.formulation", tuple(FORMULATIONS))
        V.choice(self.interpolation, "LSMParams.interpolation", tuple(INTERPOLATIONS))
        V.positive(self.significance, "LSMParams.significance")
        V.number(self.max_correlation, "LSMParams.max_correlation", minimum=0.0, maximum=1.0, strict=False)
        if not self.use_shift:
            raise InputError("LSMParams.use_shift = False: the shift a0, b0 is always estimated")
        return self

    def kernel_config(self, epipolar: bool = True) -> C.LSMConfig:
        """The kernel's options (``epipolar=False``: the epipolar weight set to 0)."""
        self.validated()
        px, py = self.patch_xy
        return C.LSMConfig(
            half_x=int(px // 2),
            half_y=int(py // 2),
            use_shift=bool(self.use_shift),
            use_affine=bool(self.use_affine),
            use_rad_shift=bool(self.use_radiometric_shift),
            use_rad_scale=bool(self.use_radiometric_scale),
            max_iter=int(self.max_iterations),
            conv_shift=float(self.conv_shift_px),
            conv_affine=float(self.conv_affine),
            max_sigma0=float(self.max_sigma0),
            max_sigma_xy=float(self.max_sigma_xy),
            max_shift_xy=float(self.max_shift_xy),
            epi_weight=float(self.epi_weight) if epipolar else 0.0,
            max_epi=float(self.max_epipolar_px),
            interp=int(INTERPOLATIONS[self.interpolation]),
            min_zncc=float(self.min_zncc),
            # adaptive: R > max_correlation with the earlier parameters ⟺ pivot < (1 − max_correlation²) N_ii
            det_tol=max(float(self.det_tol), 1.0 - float(self.max_correlation) ** 2)
            if self.adaptive
            else float(self.det_tol),
            matched_smoothing=bool(self.matched_smoothing),
            adaptive_t=float(self.significance) if self.adaptive else 0.0,
        )


@dataclass(frozen=True)
class LSMResult:
    """Per-point LSM diagnostics (n points). Positions in search-image pixels (u, v).

    points (n, 2) [px]; sigma0 (n,) [grey levels]; sigma_xy (n, 2) [px]; zncc (n,); iterations (n,);
    affine (n, 6) a0 a1 a2 b0 b1 b2 (u = a0 + a1 x + a2 y, v = b0 + b1 x + b2 y, x, y template offsets);
    quadratic (n, 6) a3 a4 a5 b3 b4 b5 [px⁻¹] (0 for the affine warp); radiometric (n, 2) rs, rt
    (f = rs + rt g); epipolar_distance (n,) [px] (0 without constraint); shift (n, 2) displacement from the
    approximation [px]; n_params (n,); excluded (n,) bit mask of the parameters the adaptive selection
    excluded (bit i = ``lsm_core.PARAM_NAMES[i]``); status (n,) codes of :mod:`dapuzzo_nb.status`.
    """

    points: np.ndarray
    sigma0: np.ndarray
    sigma_xy: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray
    affine: np.ndarray
    quadratic: np.ndarray
    radiometric: np.ndarray
    epipolar_distance: np.ndarray
    shift: np.ndarray
    n_params: np.ndarray
    excluded: np.ndarray
    status: np.ndarray

    @property
    def accepted(self) -> np.ndarray:
        return self.status == OK

    @property
    def status_names(self) -> list[str]:
        return status_names(self.status)

    def __len__(self) -> int:
        return len(self.status)

    @classmethod
    def from_kernel(cls, out: np.ndarray) -> LSMResult:
        """Build from the kernel output array (n, N_OUT)."""
        return cls(
            points=out[:, [C.OUT_U, C.OUT_V]].copy(),
            sigma0=out[:, C.OUT_SIGMA0].copy(),
            sigma_xy=out[:, [C.OUT_SIGMA_U, C.OUT_SIGMA_V]].copy(),
            zncc=out[:, C.OUT_ZNCC].copy(),
            iterations=np.nan_to_num(out[:, C.OUT_ITER]).astype(np.int32),
            affine=out[:, C.OUT_A0 : C.OUT_A0 + 6].copy(),
            quadratic=out[:, C.OUT_Q0 : C.OUT_Q0 + 6].copy(),
            radiometric=out[:, [C.OUT_RS, C.OUT_RT]].copy(),
            epipolar_distance=out[:, C.OUT_EPI_DIST].copy(),
            shift=out[:, [C.OUT_SHIFT_U, C.OUT_SHIFT_V]].copy(),
            n_params=np.nan_to_num(out[:, C.OUT_N_PARAMS]).astype(np.int32),
            excluded=np.nan_to_num(out[:, C.OUT_EXCLUDED]).astype(np.int32),
            status=out[:, C.OUT_STATUS].astype(np.int32),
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
        for k, name in enumerate(("a3", "a4", "a5", "b3", "b4", "b5")):
            d[name] = self.quadratic[:, k]
        d.update(
            rs=self.radiometric[:, 0],
            rt=self.radiometric[:, 1],
            epipolar_distance=self.epipolar_distance,
            shift_u=self.shift[:, 0],
            shift_v=self.shift[:, 1],
            n_params=self.n_params,
            excluded=self.excluded,
            status=self.status,
            status_name=self.status_names,
        )
        return pd.DataFrame(d)


def prepare_image(image, interpolation: str = "bilinear", name: str = "image") -> np.ndarray:
    """The kernel's image representation: float64 grey values, or cubic B-spline coefficients."""
    img = V.image(image, name)
    V.choice(interpolation, "interpolation", tuple(INTERPOLATIONS))
    if interpolation == "bspline3":
        img = np.ascontiguousarray(ndimage.spline_filter(img, order=3, mode="mirror"))
    return img


def epipolar_lines(template_camera, search_camera, template_points, depth_range_mm, near_points=None, n_samples=64):
    """Local epipolar lines (n, 4) = (u_e, v_e, du, dv) in the search image, distortion included.

    For each template pixel the epipolar curve (``dapuzzo_nb.camera.epipolar_curve``, depths along the
    template viewing direction in ``depth_range_mm``) is sampled; the line is the curve's local tangent
    at the sample nearest to ``near_points`` (n, 2) (e.g. the approximations; default: curve middle).
    """
    tp = V.points(template_points, "template_points")
    near, far = map(float, depth_range_mm)
    if not (0 < near < far):
        raise InputError(f"depth_range_mm = {depth_range_mm}: must satisfy 0 < near < far")
    n = len(tp)
    rays = template_camera.rays(tp)
    cos_axis = rays @ template_camera.viewing_direction
    depths = np.linspace(near, far, int(n_samples))
    pts = template_camera.projection_centre_mm[None, None, :] + (
        (depths[None, :, None] / cos_axis[:, None, None]) * rays[:, None, :]
    )
    curve = search_camera.project(pts.reshape(-1, 3)).reshape(n, len(depths), 2)
    ref = None if near_points is None else V.points(near_points, "near_points", n=n)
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
        cum = np.cumsum(finite, axis=1)  # middle finite sample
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
    return np.column_stack([curve[rows, k], d])


def _epipolar_array(epipolar, n: int) -> tuple[np.ndarray, bool]:
    if epipolar is None:
        return np.zeros((n, 4)), False
    e = V.points(epipolar, "epipolar", dim=4, n=n, finite=True)
    norm = np.hypot(e[:, 2], e[:, 3])
    if (norm < 1e-12).any():
        raise InputError("epipolar: zero direction vector")
    e = e.copy()
    e[:, 2:] /= norm[:, None]
    return np.ascontiguousarray(e), True


def prepare_starts(
    template_points, approx_points, init_affine=None, init_radiometric=None, init_quadratic=None, epipolar=None
):
    """Validated kernel inputs: template points (n, 2), start vectors (n, 14) a0 a1 a2 b0 b1 b2 rs rt a3 a4 a5
    b3 b4 b5, epipolar lines (n, 4) and whether any is given."""
    tp = V.points(template_points, "template_points")
    n = len(tp)
    ap = V.points(approx_points, "approx_points", n=n)
    init = np.zeros((n, 14))
    init[:, 0] = ap[:, 0]
    init[:, 3] = ap[:, 1]
    init[:, [1, 2, 4, 5]] = (1.0, 0.0, 0.0, 1.0) if init_affine is None else V.points(init_affine, "init_affine", 4, n)
    init[:, 6:8] = (0.0, 1.0) if init_radiometric is None else V.points(init_radiometric, "init_radiometric", 2, n)
    if init_quadratic is not None:
        init[:, 8:14] = V.points(init_quadratic, "init_quadratic", 6, n)
    epi, use_epi = _epipolar_array(epipolar, n)
    return tp, init, epi, use_epi


def row_band_order(tp) -> np.ndarray:
    """Processing order of template points: bands of 16 rows, then by u (neighbouring patches share
    cache lines, ~1.4x faster than random order); results go back to the caller's order."""
    # one integer key (band, then whole pixels of u) and numpy's integer sort: 1/5 of lexsort's time on two float
    # keys; the order within a pixel column does not matter (every point is matched on its own)
    u = np.where(np.isfinite(tp[:, 0]), tp[:, 0], 0.0)
    v = np.where(np.isfinite(tp[:, 1]), tp[:, 1], 0.0)
    u_lo = np.floor(u.min()) if len(u) else 0.0
    span = np.floor(u.max()) - u_lo + 1.0 if len(u) else 1.0
    key = (np.floor(v / 16.0) * span + (np.floor(u) - u_lo)).astype(np.int64)
    return np.argsort(key)


def lsm_rows(
    template_image,
    search_image,
    template_points,
    approx_points,
    *,
    params: LSMParams | None = None,
    epipolar=None,
    init_affine=None,
    init_radiometric=None,
    init_quadratic=None,
    serial: bool = False,
) -> np.ndarray:
    """:func:`match_points` returning the kernel's output rows (n, N_OUT) (layout ``lsm_core.OUT_*``)."""
    params = (params or LSMParams()).validated()
    tmpl = prepare_image(template_image, params.interpolation, "template_image")
    srch = prepare_image(search_image, params.interpolation, "search_image")
    tp, init, epi, use_epi = prepare_starts(
        template_points, approx_points, init_affine, init_radiometric, init_quadratic, epipolar
    )
    cfg = params.kernel_config(epipolar=use_epi)
    n = len(tp)
    out = np.empty((n, C.N_OUT))
    if n:
        kernel = MATCH_SERIAL[params.kind]
        if serial:
            kernel(tmpl, srch, tp, init, cfg, epi, out)
        else:
            order = row_band_order(tp)
            tp_s, init_s, epi_s = (np.ascontiguousarray(a[order]) for a in (tp, init, epi))
            out_s = np.empty((n, C.N_OUT))
            run_chunks(
                lambda lo, hi: kernel(tmpl, srch, tp_s[lo:hi], init_s[lo:hi], cfg, epi_s[lo:hi], out_s[lo:hi]), n
            )
            out[order] = out_s
    return out


def failed_rows(n: int, status) -> np.ndarray:
    """Kernel output rows (n, N_OUT) of points that were not matched: NaN, 0 iterations, the given status."""
    out = np.full((n, C.N_OUT), np.nan)
    out[:, [C.OUT_ITER, C.OUT_EPI_DIST, C.OUT_N_PARAMS, C.OUT_EXCLUDED]] = 0.0
    out[:, C.OUT_STATUS] = status
    return out


def match_points(template_image, search_image, template_points, approx_points, **options) -> LSMResult:
    """Adaptive LSM of every template point against the search image (thesis 4.1, 4.2.3; Gruen 1985).

    template_points, approx_points: (n, 2) pixels (u, v) in the template and search images. Options:
    params: :class:`LSMParams` (shape function, formulation, interpolation, quality control);
    epipolar: None or (n, 4) local epipolar lines (u_e, v_e, du, dv) (see :func:`epipolar_lines`), added as
    one pseudo-observation of weight ``params.epi_weight * n_pixels``; init_affine: optional (n, 4) start
    a1 a2 b1 b2 (e.g. a neighbour's); init_radiometric (n, 2) rs rt; init_quadratic (n, 6) a3 … b5;
    serial: one point after the other in this thread (few points: no thread pool is started).
    """
    return LSMResult.from_kernel(lsm_rows(template_image, search_image, template_points, approx_points, **options))


__all__ = [
    "LSMParams",
    "LSMResult",
    "match_points",
    "lsm_rows",
    "failed_rows",
    "prepare_image",
    "prepare_starts",
    "epipolar_lines",
    "row_band_order",
    "INTERPOLATIONS",
    "FORMULATIONS",
    "WARPS",
]
