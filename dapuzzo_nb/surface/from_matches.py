"""From multi-image matching results to a measured point cloud (thesis 4.2.3 → 5.1.1 → 6.2).

The matcher (:func:`dapuzzo_nb.matching.multi.match_multi_cameras`) gives, per search image, the
matched position, its LSM precision σ_xy [px] and diagnostics. Here the template point and the
accepted search positions become the observations of the forward intersection.

σ_xy of LSM is the precision of the search position *relative to* the template patch: image noise of
both images is in it. With ``split_noise=True`` (default) the relative variance is shared equally:
each search observation gets σ_xy/√2 and the template observation the mean of those (noise of the
same level in every image; the template error is common to all search images, which the
intersection models by making it one observation). With ``split_noise=False`` the search
observations get σ_xy and the template ``template_sigma_px``. With the a-posteriori variance (the
thesis) only the relative weights matter.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dapuzzo_nb.camera.intersection import Intersection, blunder_rule, find_blunders, forward_intersection
from dapuzzo_nb.errors import InputError

from .cloud import PointCloud, cloud_from_intersection, colour_from_image

__all__ = ["observations_from_matches", "cloud_from_matches", "cloud_from_dense"]

_ACCEPTED = 0  # dapuzzo_nb.status.OK


def observations_from_matches(
    template_points_px, multi, *, template_sigma_px=None, split_noise: bool = True, min_sigma_px: float = 0.005
):
    """(image_points (n, 1+k, 2), sigma_px (n, 1+k, 2)) with the template first, NaN where not accepted.

    multi: a :class:`~dapuzzo_nb.matching.multi.MultiResult` (points (k, n, 2), status (k, n),
    per_image LSMResult with sigma_xy (n, 2)); split_noise: search σ = σ_xy/√2 (see the module
    docstring); template_sigma_px: scalar [px] or None (the mean search σ of each point);
    σ below ``min_sigma_px`` is raised to it.
    """
    tp = np.asarray(template_points_px, dtype=np.float64)
    pts = np.asarray(multi.points, dtype=np.float64)
    status = np.asarray(multi.status)
    if pts.ndim != 3 or pts.shape[2] != 2 or tp.shape != (pts.shape[1], 2) or status.shape != pts.shape[:2]:
        raise InputError(f"observations_from_matches: template points {tp.shape} do not fit matches {pts.shape}")
    k, n = status.shape
    if len(multi.per_image) != k:
        raise InputError("observations_from_matches: per_image results do not match the search images")
    if not min_sigma_px > 0:
        raise InputError("observations_from_matches: 'min_sigma_px' must be > 0")
    ok = status == _ACCEPTED  # (k, n)
    uv = np.full((n, k + 1, 2), np.nan)
    sig = np.full((n, k + 1, 2), np.nan)
    uv[:, 0] = tp
    for j in range(k):
        s = np.asarray(multi.per_image[j].sigma_xy, dtype=np.float64)
        good = ok[j] & np.isfinite(pts[j]).all(axis=1) & np.isfinite(s).all(axis=1)
        uv[good, j + 1] = pts[j, good]
        f = np.sqrt(0.5) if split_noise else 1.0
        sig[good, j + 1] = np.maximum(f * s[good], min_sigma_px)
    if template_sigma_px is None:
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(sig[:, 1:, 0])
            mean = np.where(
                seen.any(axis=1), np.nansum(sig[:, 1:], axis=(1, 2)) / np.maximum(2 * seen.sum(axis=1), 1), 1.0
            )
        sig[:, 0] = mean[:, None]
    else:
        if not float(template_sigma_px) > 0:
            raise InputError("observations_from_matches: 'template_sigma_px' must be > 0")
        sig[:, 0] = float(template_sigma_px)
    sig[~np.isfinite(sig)] = 1.0  # unseen observations: the weight is never used
    return uv, sig


def cloud_from_matches(
    template_camera,
    search_cameras,
    template_points_px,
    multi,
    *,
    template_image=None,
    variance: str = "a-posteriori",
    blunders="relative",
    keep: str = "ok",
    template_sigma_px=None,
    split_noise: bool = True,
    **intersection_kw,
) -> tuple[PointCloud, Intersection]:
    """Forward intersection of matched points and the point cloud (colour from the template image).

    blunders: a :class:`~dapuzzo_nb.camera.intersection.BlunderRule` or a name ("relative": scale-free rules of
    the point set, the default; "thesis": σ > 1.5 mm as in table 6.1 for the dummy head, with image residuals
    > 0.5 px; "off"). The absolute limits run inside the intersection, the relative ones after it
    (:func:`~dapuzzo_nb.camera.intersection.find_blunders`). ``intersection.messages`` says what they removed when
    it is more than a small share, and names a search camera that contributes to no point.
    Diagnostics per search camera ``<name>``: ``sigma0_<name>`` [grey levels], ``zncc_<name>``,
    ``a1_<name> a2_<name> b1_<name> b2_<name>``, ``lsm_status_<name>``; plus the intersection's
    status, sigma0, n_rays and angle_deg. Returns (cloud, intersection of all n points).
    """
    rule = blunder_rule(blunders)
    cams = [template_camera, *search_cameras]
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise InputError(f"cloud_from_matches: camera names must be unique, got {names}")
    uv, sig = observations_from_matches(
        template_points_px, multi, template_sigma_px=template_sigma_px, split_noise=split_noise
    )
    if uv.shape[1] != len(cams):
        raise InputError(
            f"cloud_from_matches: {uv.shape[1] - 1} search images matched but {len(search_cameras)} search "
            "cameras given"
        )
    for key in ("blunder_mm", "max_residual_px"):
        if key in intersection_kw:
            raise InputError(
                f"cloud_from_matches: give the absolute blunder limits in 'blunders' (BlunderRule), not {key}"
            )
    inter = forward_intersection(
        cams, uv, sig, variance=variance, blunder_mm=rule.sigma_mm, max_residual_px=rule.residual_px, **intersection_kw
    )
    inter = _report_absolute(inter, rule)
    inter, _ = find_blunders(cams, uv, inter, replace(rule, sigma_mm=None, residual_px=None))
    inter = _report_cameras(inter, uv)
    diag = {}
    for j, cam in enumerate(search_cameras):
        r = multi.per_image[j]
        diag[f"sigma0_{cam.name}"] = np.asarray(r.sigma0, dtype=np.float64)
        diag[f"zncc_{cam.name}"] = np.asarray(r.zncc, dtype=np.float64)
        aff = np.asarray(r.affine, dtype=np.float64)
        for key, col in (("a1", 1), ("a2", 2), ("b1", 4), ("b2", 5)):
            diag[f"{key}_{cam.name}"] = aff[:, col]
        diag[f"lsm_status_{cam.name}"] = np.asarray(multi.status[j]).astype(np.int32)
    colour = None
    if template_image is not None:
        img = np.asarray(template_image)
        if (img.shape[1], img.shape[0]) != tuple(template_camera.size):
            raise InputError(
                f"cloud_from_matches: template image {img.shape[1]}x{img.shape[0]} differs from camera "
                f"{template_camera.name!r} size {template_camera.size}"
            )
        colour = colour_from_image(img, uv[:, 0])
    return cloud_from_intersection(inter, uv, colour=colour, diagnostics=diag, keep=keep), inter


def _report_absolute(inter: Intersection, rule) -> Intersection:
    """A message when the absolute limits (inside the intersection) flagged more than a small share."""
    from dapuzzo_nb import status as S

    if rule.sigma_mm is None and rule.residual_px is None:
        return inter
    n_bad = int((inter.status == S.BLUNDER).sum())
    n_in = n_bad + int((inter.status == S.OK).sum())
    limits = [f"sigma > {rule.sigma_mm:g} mm"] if rule.sigma_mm is not None else []
    limits += [f"image residual > {rule.residual_px:g} px"] if rule.residual_px is not None else []
    msg = S.discard_message(
        "forward intersection", n_bad, n_in, "the absolute blunder rule (" + ", ".join(limits) + ")"
    )
    return replace(inter, messages=inter.messages + (msg,)) if msg else inter


def _report_cameras(inter: Intersection, uv) -> Intersection:
    """A message naming each camera whose observations are in no accepted point (when some points are accepted)."""
    from dapuzzo_nb import status as S

    ok = inter.status == S.OK
    if not ok.any():
        return inter  # no point at all: the blunder message says why
    seen = np.isfinite(uv).all(axis=2)  # (n, k)
    msgs = [
        f"camera {name!r} contributes to no point ({int(seen[:, j].sum())} matched observations, none in an accepted "
        "point)"
        for j, name in enumerate(inter.camera_names)
        if not (seen[:, j] & ok).any()
    ]
    return replace(inter, messages=inter.messages + tuple(msgs)) if msgs else inter


def cloud_from_dense(
    result,
    template_camera,
    search_cameras,
    template_image=None,
    *,
    variance: str = "pooled",
    blunders="relative",
):
    """Forward intersection of dense matches (a :class:`~dapuzzo_nb.matching.DenseResult`) → (PointCloud,
    Intersection) (thesis 5.1.1).

    variance: "pooled" (default) scales Qxx by one σ̂0² pooled over all points of the set (measured honest on
    the synthetic head: median |d|/σ_n 0.59-0.77); "a-posteriori" (the thesis) by each point's own σ̂0² (with 2-3
    rays it rests on 1-3 residuals: median |d|/σ_n 0.92-0.96, too optimistic); "a-priori" takes the LSM σ of the
    matched positions as true (C = Qxx; measured ≈ 25 % optimistic on the exact plane: median |e|/σ 0.85-0.89
    instead of 0.674). blunders: the blunder rule (:func:`cloud_from_matches`): by default relative to the point set
    (scale-free), "thesis" for the dummy-head tables (σ > 1.5 mm; image residuals > 0.5 px).
    """
    if result.n_points == 0:
        raise InputError("no matched points to intersect")
    return cloud_from_matches(
        template_camera,
        list(search_cameras),
        result.template_points,
        result.multi,
        template_image=template_image,
        variance=variance,
        blunders=blunders,
    )
