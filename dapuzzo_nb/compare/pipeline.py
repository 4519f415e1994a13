"""Compare a measured point cloud with a CMM reference (thesis §6.3–6.4): alignment, then the
distance of every reference point to the cloud, then the statistics of tables 6.2–6.4.

``compare_cloud_to_reference`` is what the CLI (``dapuzzo compare``), the demo and
``notebooks/06_validation.ipynb`` call. Lengths in mm; ``transform`` maps reference → cloud frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dapuzzo_nb.compare.distances import (
    METHODS,
    STATUS_DEGENERATE,
    STATUS_OK,
    STATUS_OUTSIDE,
    as_points,
    cloud_roughness_mm,
    cloud_spacing_mm,
    estimate_normals,
    facet_error_mm,
    point_distances,
    viewing_side,
)
from dapuzzo_nb.compare.icp import UNIT_SCALE_TO_MM, align, apply_transform, check_transform, detect_unit_mismatch
from dapuzzo_nb.compare.stats import DEFAULT_BANDS_MM, distance_stats
from dapuzzo_nb.errors import InputError, ResultError


@dataclass(frozen=True)
class ComparisonResult:
    """Outcome of :func:`compare_cloud_to_reference` (all lengths in mm).

    ``distances_mm`` are signed, "measured minus reference" along the measured surface's normal
    towards the viewer, NaN where ``status`` is not 0 (see :mod:`dapuzzo_nb.compare.distances`);
    the summary fields use the valid points only. ``alignment_rms_mm`` / ``alignment_mean_abs_mm``
    are the ICP's inlier residuals (thesis §6.3.1: average error 0.19 mm).

    Fit checks (``problems``, empty when the result can be trusted): the ICP did not converge; more
    than ``max_outlier_share`` of the reference points over the cloud lie farther than ``outlier_factor`` ×
    the median |d| from it (``outlier_share``: a reference that fits only a part, e.g. mirrored or of
    another object); the alignment residual is more than ``max_residual_ratio`` × the cloud's own
    roughness (``residual_ratio``, :func:`~dapuzzo_nb.compare.distances.cloud_roughness_mm`).
    :meth:`raise_problems` turns them into a :class:`~dapuzzo_nb.errors.ResultError`.
    """

    method: str
    n_reference: int
    n_used: int
    n_outside: int
    n_degenerate: int
    transform: np.ndarray
    alignment_rms_mm: float
    alignment_mean_abs_mm: float
    alignment_iterations: int
    alignment_converged: bool
    signed_mean_mm: float
    signed_std_mm: float
    abs_mean_mm: float
    abs_std_mm: float
    min_mm: float
    max_mm: float
    cloud_points: int
    cloud_spacing_mm: float
    curvature_radius_mm: float
    facet_error_mm: float
    reference_unit: str
    cloud_roughness_mm: float = float("nan")
    outlier_share: float = float("nan")
    residual_ratio: float = float("nan")
    problems: tuple = ()
    bands: dict = field(default_factory=dict)  # {tolerance_mm: share within ± [%]}
    distances_mm: np.ndarray = field(default=None, repr=False)
    status: np.ndarray = field(default=None, repr=False)
    reference_aligned_mm: np.ndarray = field(default=None, repr=False)
    foot_mm: np.ndarray = field(default=None, repr=False)

    @property
    def valid(self) -> np.ndarray:
        """Mask of the reference points whose distance is valid (status 0)."""
        return self.status == STATUS_OK

    def raise_problems(self, where: str = "") -> None:
        """Raise :class:`~dapuzzo_nb.errors.ResultError` with the first fit problem (if any)."""
        if self.problems:
            more = (
                f" (and {len(self.problems) - 1} more: {'; '.join(self.problems[1:])})"
                if len(self.problems) > 1
                else ""
            )
            raise ResultError(f"{where + ': ' if where else ''}{self.problems[0]}{more}")

    def to_dict(self, per_point: bool = False) -> dict:
        """JSON-ready summary (per-point distances and status with ``per_point``)."""
        out = {
            "method": self.method,
            "n_reference": self.n_reference,
            "n_used": self.n_used,
            "n_outside": self.n_outside,
            "n_degenerate": self.n_degenerate,
            "alignment_rms_mm": self.alignment_rms_mm,
            "alignment_mean_abs_mm": self.alignment_mean_abs_mm,
            "alignment_iterations": self.alignment_iterations,
            "alignment_converged": self.alignment_converged,
            "signed_mean_mm": self.signed_mean_mm,
            "signed_std_mm": self.signed_std_mm,
            "abs_mean_mm": self.abs_mean_mm,
            "abs_std_mm": self.abs_std_mm,
            "min_mm": self.min_mm,
            "max_mm": self.max_mm,
            "cloud_points": self.cloud_points,
            "cloud_spacing_mm": self.cloud_spacing_mm,
            "curvature_radius_mm": self.curvature_radius_mm,
            "facet_error_mm": self.facet_error_mm,
            "reference_unit": self.reference_unit,
            "cloud_roughness_mm": self.cloud_roughness_mm,
            "outlier_share": self.outlier_share,
            "residual_ratio": self.residual_ratio,
            "problems": list(self.problems),
            "tolerance_bands_percent": {f"{k:g}": v for k, v in self.bands.items()},
            "transform": np.asarray(self.transform).tolist(),
        }
        if per_point:
            out["distances_mm"] = [None if not np.isfinite(v) else float(v) for v in self.distances_mm]
            out["status"] = self.status.astype(int).tolist()
        return out


def scale_reference(reference_xyz, reference_unit: str) -> np.ndarray:
    """Reference coordinates converted to mm from ``reference_unit`` (mm, cm, m, in, um)."""
    if reference_unit not in UNIT_SCALE_TO_MM:
        raise InputError(f"reference_unit: expected one of {', '.join(UNIT_SCALE_TO_MM)}, got {reference_unit!r}")
    return as_points(reference_xyz, "reference") * UNIT_SCALE_TO_MM[reference_unit]


def compare_cloud_to_reference(
    cloud_xyz,
    reference_xyz,
    *,
    method: str = "3nn",
    initial_transform=None,
    align_reference: bool = True,
    reference_unit: str = "mm",
    check_units: bool = True,
    check_reflection: bool = True,
    curvature_radius_mm: float = 5.0,
    k: int = 8,
    towards=None,
    faces=None,
    min_overlap: int = 10,
    bands_mm=DEFAULT_BANDS_MM,
    icp_options: dict | None = None,
    max_outlier_share: float = 0.10,
    outlier_factor: float = 5.0,
    max_residual_ratio: float = 10.0,
    callback=None,
) -> ComparisonResult:
    """Align the reference to the cloud (ICP, §6.3.1) and measure each reference point's signed
    distance to it (§6.3.2, ``method`` "3nn" exactly as the thesis, "3nn-robust", "mesh", "plane" or "quadric").

    ``initial_transform`` (4×4, reference → cloud) replaces the coarse start; with
    ``align_reference=False`` it (or the identity) is used as is. ``curvature_radius_mm``: the
    smallest curvature radius assumed for the facet error (the thesis: 5 mm). Raises InputError for
    a unit mismatch (give ``reference_unit``), a mirrored reference, NaNs or an overlap of fewer than
    ``min_overlap`` reference points. The fit checks (``max_outlier_share``, ``outlier_factor``,
    ``max_residual_ratio``, non-convergence; see :class:`ComparisonResult`) fill ``problems`` and never
    raise here: call :meth:`ComparisonResult.raise_problems` (the CLI and the chapter-6 batch do).
    callback(stage, fraction): progress ("normals", "coarse start", "icp", "reflection check", "distances").
    """
    for name, v, lo in (("max_outlier_share", max_outlier_share, 0.0), ("outlier_factor", outlier_factor, 1.0)):
        if not (math.isfinite(v) and v >= lo):
            raise InputError(f"{name}: expected a finite value >= {lo}, got {v}")
    if not max_residual_ratio > 0:
        raise InputError(f"max_residual_ratio: expected a value > 0, got {max_residual_ratio}")
    report = callback if callback is not None else (lambda stage, fraction: None)
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    cloud = as_points(cloud_xyz, "cloud", min_points=6)
    ref = scale_reference(reference_xyz, reference_unit)
    if len(ref) < 6:
        raise InputError(f"reference: needs at least 6 points, got {len(ref)}")
    if check_units:
        msg = detect_unit_mismatch(ref, cloud)
        if msg:
            raise InputError(msg)
    tree = cKDTree(cloud)
    view = viewing_side(cloud) if towards is None else towards
    normals = estimate_normals(cloud, tree=tree, towards=view)
    report("normals", 1.0)
    opts = dict(icp_options or {})
    if align_reference:
        al = align(
            ref,
            cloud,
            initial_transform=initial_transform,
            check_reflection=check_reflection,
            cloud_normals=normals,
            tree=tree,
            callback=callback,
            **opts,
        )
        T = al.transform
        a_rms, a_mean, a_it, a_conv = al.rms_mm, al.mean_abs_mm, al.iterations, al.converged
    else:
        T = np.eye(4) if initial_transform is None else check_transform(initial_transform)
        a_rms = a_mean = float("nan")
        a_it, a_conv = 0, False
    ref_al = apply_transform(T, ref)
    pd_ = point_distances(ref_al, cloud, method=method, k=k, normals=normals, towards=view, faces=faces, tree=tree)
    ok = pd_.ok
    if int(ok.sum()) < min_overlap:
        raise InputError(
            f"no overlap: only {int(ok.sum())} of {len(ref)} reference points lie on the measured cloud "
            f"(need >= {min_overlap}); check the alignment, the units and that both show the same surface"
        )
    report("distances", 1.0)
    d = pd_.distance_mm[ok]
    problems = []
    if align_reference and not a_conv:
        problems.append(
            f"the alignment did not converge in {a_it} ICP iterations (alignment RMS {a_rms:.3g} mm): the distances "
            "describe a wrong placement; give a start (initial transform) or check that both data sets show the "
            "same surface"
        )
    # the fit checks use the local quadrics (as the ICP), not the reported method: the thesis's 3nn planes
    # through noisy, nearly collinear triples have heavy tails of their own
    if method == "quadric" or len(cloud) < 20:
        dq = d
    else:
        pq = point_distances(ref_al, cloud, method="quadric", k=20, normals=normals, towards=view, tree=tree)
        dq = pq.distance_mm[pq.ok]
    rough = cloud_roughness_mm(cloud) if len(cloud) >= 80 else float("nan")
    # the scale: the median |d| over the cloud, at least the cloud's roughness (exact data: |d| ~ 0)
    med = max(float(np.median(np.abs(dq))) if len(dq) else 0.0, rough if math.isfinite(rough) else 0.0)
    outlier_share = float(np.mean(np.abs(dq) > outlier_factor * med)) if med > 0 else 0.0
    if outlier_share > max_outlier_share:
        problems.append(
            f"the reference does not fit the cloud: {100 * outlier_share:.0f} % of the reference points over the cloud "
            f"lie farther than {outlier_factor:g}x the median distance ({outlier_factor * med:.3g} mm) from it "
            f"(allowed {100 * max_outlier_share:.0f} %): a mirrored axis, another object or a wrong start?"
        )
    ratio = float("nan")
    if align_reference and math.isfinite(rough):
        floor = 1e-9 * float(np.linalg.norm(cloud.max(axis=0) - cloud.min(axis=0)))
        ratio = float(a_mean / max(rough, floor))
        if ratio > max_residual_ratio:
            problems.append(
                f"the reference does not fit the cloud: the alignment's mean residual {a_mean:.3g} mm is {ratio:.3g}x "
                f"the cloud's own roughness {rough:.3g} mm (allowed {max_residual_ratio:g}x): a mirrored axis, "
                "another object or a wrong start?"
            )
    s = distance_stats(d, "signed distances")
    a = distance_stats(np.abs(d), "absolute distances")
    spacing = cloud_spacing_mm(cloud, tree=tree)
    radius = float(curvature_radius_mm)
    e = facet_error_mm(min(spacing, 2 * radius), radius)
    bands = {float(b): 100.0 * float(np.count_nonzero(np.abs(d) <= b)) / d.size for b in bands_mm}
    return ComparisonResult(
        method=method,
        n_reference=len(ref),
        n_used=int(ok.sum()),
        n_outside=int(np.count_nonzero(pd_.status == STATUS_OUTSIDE)),
        n_degenerate=int(np.count_nonzero(pd_.status == STATUS_DEGENERATE)),
        transform=T,
        alignment_rms_mm=a_rms,
        alignment_mean_abs_mm=a_mean,
        alignment_iterations=a_it,
        alignment_converged=a_conv,
        signed_mean_mm=s.mean_mm,
        signed_std_mm=s.std_mm,
        abs_mean_mm=a.mean_mm,
        abs_std_mm=a.std_mm,
        min_mm=s.min_mm,
        max_mm=s.max_mm,
        cloud_points=len(cloud),
        cloud_spacing_mm=spacing,
        curvature_radius_mm=radius,
        facet_error_mm=e,
        reference_unit=reference_unit,
        cloud_roughness_mm=rough,
        outlier_share=outlier_share,
        residual_ratio=ratio,
        problems=tuple(problems),
        bands=bands,
        distances_mm=np.where(ok, pd_.distance_mm, np.nan),
        status=pd_.status,
        reference_aligned_mm=ref_al,
        foot_mm=pd_.foot_mm,
    )


@dataclass(frozen=True)
class SurfaceStats:
    """Table 6.4 row: distances of a cloud's points to a reference cloud [mm] (absolute: average,
    std. dev., maximum; plus the signed mean, > 0 where the cloud lies in front of the reference
    cloud, towards the viewer) over the ``n_used`` points inside the overlap."""

    n_points: int
    n_used: int
    mean_mm: float
    std_mm: float
    max_mm: float
    signed_mean_mm: float


def surface_to_surface(
    cloud_xyz, reference_cloud_xyz, *, method: str = "3nn", k: int = 8, towards=None, faces=None, min_overlap: int = 10
) -> SurfaceStats:
    """Distance of every point of ``cloud_xyz`` to the surface of ``reference_cloud_xyz`` (same
    frame, no alignment; thesis §6.4.2, table 6.4: clouds at 2…8 px steps against the 1-px one).
    ``faces`` (with ``method="mesh"``): triangles of ``reference_cloud_xyz`` to use as its surface."""
    cloud = as_points(cloud_xyz, "cloud", min_points=1)
    refc = as_points(reference_cloud_xyz, "reference_cloud", min_points=6)
    view = viewing_side(refc) if towards is None else towards
    pd_ = point_distances(cloud, refc, method=method, k=k, towards=view, faces=faces)
    ok = pd_.ok
    if int(ok.sum()) < min(min_overlap, len(cloud)):
        raise InputError(f"no overlap: only {int(ok.sum())} of {len(cloud)} cloud points lie on the reference cloud")
    d = pd_.distance_mm[ok]
    a = distance_stats(np.abs(d), "absolute distances")
    # d is "reference surface minus cloud point"; report the cloud's offset from the reference surface
    return SurfaceStats(len(cloud), int(ok.sum()), a.mean_mm, a.std_mm, a.max_mm, float(-d.mean()))
