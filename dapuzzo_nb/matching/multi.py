"""Multi-image matching: one template against k search images independently (thesis 4.2.3, 7.1.1).

The thesis matches the template image against each search image separately (not MPGC): every
image gets its own LSM with its own epipolar constraint and diagnostics; a point is a correspondence
in all images when every per-image match is accepted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dapuzzo_nb import status as S
from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMParams, LSMResult, epipolar_lines, failed_rows, lsm_rows, match_points
from dapuzzo_nb.matching.search import ncc_search_epipolar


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
        return (self.status == S.OK).all(axis=0)

    @property
    def n_accepted(self) -> np.ndarray:
        """(n,) number of search images in which the point was accepted."""
        return (self.status == S.OK).sum(axis=0)


def match_multi(
    template_image,
    search_images,
    template_points,
    approx_points,
    *,
    params: LSMParams | None = None,
    epipolar=None,
) -> MultiResult:
    """LSM of the template points in each of k search images (approx_points: k arrays (n, 2)).

    epipolar: None or a sequence of k (n, 4) local epipolar lines (None entries allowed).
    """
    k = len(search_images)
    if k == 0:
        raise InputError("match_multi: search_images is empty")
    tp = V.points(template_points, "template_points")
    if len(approx_points) != k:
        raise InputError(f"match_multi: {len(approx_points)} approximation arrays for {k} search images")
    epis = [None] * k if epipolar is None else list(epipolar)
    if len(epis) != k:
        raise InputError(f"match_multi: {len(epis)} epipolar arrays for {k} search images")
    results = []
    for i in range(k):
        ap = V.points(approx_points[i], f"approx_points[{i}]", n=len(tp))
        results.append(match_points(template_image, search_images[i], tp, ap, params=params, epipolar=epis[i]))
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
    tp = V.points(template_points, "template_points")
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
        rows = failed_rows(n, S.SEARCH_FAILED)
        if ok.any():
            epi = (
                epipolar_lines(template_camera, search_cameras[i], tp[ok], depth_range_mm, near_points=s.points[ok])
                if use_epipolar
                else None
            )
            rows[ok] = lsm_rows(template_image, search_images[i], tp[ok], s.points[ok], params=params, epipolar=epi)
        results.append(LSMResult.from_kernel(rows))
    return MultiResult(
        points=np.stack([r.points for r in results]),
        status=np.stack([r.status for r in results]),
        per_image=tuple(results),
        search_status=np.stack(search_status),
    )
