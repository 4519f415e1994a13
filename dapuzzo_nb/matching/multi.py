"""Multi-image matching: one template against k search images independently (thesis 4.2.3, 7.1.1).

The thesis matches the template image against each search image separately (not MPGC): every
image gets its own LSM with its own epipolar constraint and diagnostics; a point is a correspondence
in all images when every per-image match is accepted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMParams, LSMResult, _points, epipolar_lines, match_points
from dapuzzo_nb.matching.search import ncc_search_epipolar
from dapuzzo_nb.matching.status import LSMStatus


@dataclass(frozen=True)
class MultiResult:
    """Correspondences of n template points in k search images.

    points (k, n, 2) [px]; status (k, n); per_image: the k :class:`LSMResult` (all diagnostics);
    search_status (k, n): status of the approximation search (0 where approximations were given).
    """

    points: np.ndarray
    status: np.ndarray
    per_image: tuple[LSMResult, ...]
    search_status: np.ndarray

    @property
    def accepted_all(self) -> np.ndarray:
        """(n,) True where the point was accepted in every search image."""
        return (self.status == LSMStatus.ACCEPTED).all(axis=0)

    @property
    def n_accepted(self) -> np.ndarray:
        """(n,) number of search images in which the point was accepted."""
        return (self.status == LSMStatus.ACCEPTED).sum(axis=0)


def match_multi(
    template_image,
    search_images,
    template_points,
    approx_points,
    *,
    params: LSMParams | None = None,
    interpolation: str = "bilinear",
    epipolar=None,
) -> MultiResult:
    """LSM of the template points in each of k search images (approx_points: k arrays (n, 2)).

    epipolar: None or a sequence of k (n, 4) local epipolar lines (None entries allowed).
    """
    k = len(search_images)
    if k == 0:
        raise InputError("match_multi: search_images is empty")
    tp = _points(template_points, "template_points")
    if len(approx_points) != k:
        raise InputError(f"match_multi: {len(approx_points)} approximation arrays for {k} search images")
    epis = [None] * k if epipolar is None else list(epipolar)
    if len(epis) != k:
        raise InputError(f"match_multi: {len(epis)} epipolar arrays for {k} search images")
    results = []
    for i in range(k):
        ap = _points(approx_points[i], f"approx_points[{i}]", len(tp))
        results.append(
            match_points(
                template_image, search_images[i], tp, ap, params=params, interpolation=interpolation, epipolar=epis[i]
            )
        )
    return MultiResult(
        points=np.stack([r.points for r in results]),
        status=np.stack([r.status for r in results]),
        per_image=tuple(results),
        search_status=np.zeros((k, len(tp)), dtype=np.int32),
    )


def match_multi_cameras(
    template_image,
    template_camera,
    search_images,
    search_cameras,
    template_points,
    depth_range_mm,
    *,
    params: LSMParams | None = None,
    interpolation: str = "bilinear",
    search_patch=13,
    min_zncc: float = 0.6,
    use_epipolar: bool = True,
) -> MultiResult:
    """The thesis scheme with cameras: per search image, ZNCC along the epipolar curve for the depth
    range gives the approximation, then LSM with the epipolar constraint (camera model, distortion
    included). Points whose search failed get status SEARCH_FAILED in that image.
    """
    k = len(search_images)
    if k == 0 or len(search_cameras) != k:
        raise InputError(f"match_multi_cameras: {k} search images and {len(search_cameras)} search cameras")
    tp = _points(template_points, "template_points")
    n = len(tp)
    results, search_status = [], []
    for i in range(k):
        s = ncc_search_epipolar(
            template_image,
            search_images[i],
            tp,
            template_camera,
            search_cameras[i],
            depth_range_mm,
            patch=search_patch,
            min_zncc=min_zncc,
        )
        search_status.append(s.status)
        ok = s.found
        out = np.full(n, int(LSMStatus.SEARCH_FAILED), dtype=np.int32)
        res = None
        if ok.any():
            epi = (
                epipolar_lines(template_camera, search_cameras[i], tp[ok], depth_range_mm, near_points=s.points[ok])
                if use_epipolar
                else None
            )
            res = match_points(
                template_image,
                search_images[i],
                tp[ok],
                s.points[ok],
                params=params,
                interpolation=interpolation,
                epipolar=epi,
            )
            out[ok] = res.status
        results.append(_expand(res, ok, out))
    return MultiResult(
        points=np.stack([r.points for r in results]),
        status=np.stack([r.status for r in results]),
        per_image=tuple(results),
        search_status=np.stack(search_status),
    )


def _expand(res: LSMResult | None, mask: np.ndarray, status: np.ndarray) -> LSMResult:
    """Full-length LSMResult with NaN diagnostics where the search failed (status says why)."""
    n = len(mask)
    vals = {}
    for name in ("points", "sigma0", "sigma_xy", "zncc", "affine", "radiometric", "epipolar_distance", "shift"):
        shape = {"points": (n, 2), "sigma_xy": (n, 2), "affine": (n, 6), "radiometric": (n, 2), "shift": (n, 2)}.get(
            name, (n,)
        )
        a = np.full(shape, np.nan)
        if res is not None:
            a[mask] = getattr(res, name)
        vals[name] = a
    it = np.zeros(n, dtype=np.int32)
    npar = np.zeros(n, dtype=np.int32)
    if res is not None:
        it[mask] = res.iterations
        npar[mask] = res.n_params
    return LSMResult(iterations=it, n_params=npar, status=status, **vals)
