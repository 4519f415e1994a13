"""Teaching tools: the iterations of one LSM point, and resampled patches (notebook 03)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dapuzzo_nb import status as S
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.lsm import INTERPOLATIONS, LSMParams, match_points, prepare_image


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
    return C.resample_patch_kernel(img, a0, a1, a2, b0, b1, b2, int(hx), int(hy), INTERPOLATIONS[interpolation])


def trace_point(template_image, search_image, template_point, approx_point, *, params=None, max_steps=None) -> LSMTrace:
    """Re-run the kernel with 1, 2, … iterations for one point and collect every state (for teaching)."""
    params = params or LSMParams()
    tu, tv = map(float, np.asarray(template_point, float).ravel())
    k_max = int(max_steps or params.max_iterations)
    px, py = params.patch_xy
    hx, hy = px // 2, py // 2
    states = [
        match_points(
            template_image,
            search_image,
            [[tu, tv]],
            [approx_point],
            params=params.replace(max_iterations=k),
            serial=True,
        )
        for k in range(1, k_max + 1)
    ]
    # stop after the iteration that converged
    last = next((k for k, r in enumerate(states) if r.iterations[0] < k + 1), len(states) - 1)
    states = states[: last + 1] if last < len(states) - 1 else states
    a_start = np.array([approx_point[0], 1.0, 0.0, approx_point[1], 0.0, 1.0])
    affine = np.vstack([a_start] + [r.affine[0] for r in states])
    rad = np.vstack([[0.0, 1.0]] + [r.radiometric[0] for r in states])
    interp = params.interpolation
    tpatch = resample_patch(template_image, (tu, 1, 0, tv, 0, 1), (hx, hy), interp)
    spatches = np.stack([resample_patch(search_image, a, (hx, hy), interp) for a in affine])
    resid = tpatch[None] - (rad[:, 0, None, None] + rad[:, 1, None, None] * spatches)
    return LSMTrace(
        positions=affine[:, [0, 3]],
        affine=affine,
        radiometric=rad,
        sigma0=np.concatenate([[np.nan], [r.sigma0[0] for r in states]]),
        template_patch=tpatch,
        search_patches=spatches,
        residuals=resid,
        status=np.concatenate([[S.NOT_CONVERGED], [r.status[0] for r in states]]).astype(int),
    )


__all__ = ["LSMTrace", "resample_patch", "trace_point"]
