"""Benchmark: dense matching of the synthetic dummy head (validation triplet, 640x480, noise 2, blur 0.5).

Reports, for pixel shift 1 (and optionally others): cold run (compilation included when the numba
cache is empty) and warm run times, coverage of the template pixels that all cameras see, accuracy
against the analytic head (mean |d|, blunders |d| > 1 mm) and the honesty of the reported precision
(median |d| / σ_n, σ_n = √(nᵀ C n) along the true normal). Side by side: OpenCV StereoSGBM +
triangulation on the rectified centre/left pair (same images; left = first camera of the pair).

    .venv/bin/python bench/dense.py [--scale 1.0] [--shifts 1 2 4] [--cache /tmp/dense_head.npz]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def render(scale: float, cache: Path | None):
    from dapuzzo_nb.synth import DummyHead, RenderSettings, projector, render_views, rig

    cams = rig("validation-triplet", scale=scale)
    if cache is not None and cache.exists():
        d = np.load(cache)
        if d["imgs"].shape[1:] == (cams[0].size[1], cams[0].size[0]):
            return cams, d["imgs"], d["xyz"], d["vis"]
    views = render_views(cams, DummyHead(), RenderSettings(), projector=projector("validation-triplet"), seed=1)
    imgs = np.stack([v[0] for v in views])
    xyz = np.stack([v[1]["xyz_mm"] for v in views])
    vis = np.stack([v[1]["visible"] for v in views])
    if cache is not None:
        np.savez(cache, imgs=imgs, xyz=xyz, vis=vis)
    return cams, imgs, xyz, vis


def all_see(cams, xyz, vis, t=1, others=(0, 2)):
    h, w = vis.shape[1:]
    X = xyz[t].reshape(-1, 3)
    ok = vis[t].ravel().copy()
    for j in others:
        p = cams[j].project(np.nan_to_num(X))
        inside = cams[j].in_image(p, 0)
        iu = np.clip(np.rint(np.nan_to_num(p[:, 0])).astype(int), 0, w - 1)
        iv = np.clip(np.rint(np.nan_to_num(p[:, 1])).astype(int), 0, h - 1)
        ok &= inside & vis[j][iv, iu] & (np.linalg.norm(xyz[j][iv, iu] - X, axis=1) < 1.0)
    return ok.reshape(h, w)


def sgbm(cams, imgs, head, t=0, s=1):
    import cv2

    from dapuzzo_nb.camera.opencv import to_opencv

    a, b = to_opencv(cams[t]), to_opencv(cams[s])
    size = tuple(cams[t].size)
    R = b.R @ a.R.T
    T = (b.t - R @ a.t).reshape(3, 1)
    # converging cameras: keep both principal points (flags=0), disparities then hold their difference
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(a.K, a.dist, b.K, b.dist, size, R, T, flags=0, alpha=-1)
    m1 = cv2.initUndistortRectifyMap(a.K, a.dist, R1, P1, size, cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(b.K, b.dist, R2, P2, size, cv2.CV_32FC1)
    r1 = cv2.remap(imgs[t], *m1, cv2.INTER_LINEAR)
    r2 = cv2.remap(imgs[s], *m2, cv2.INTER_LINEAR)
    L, Rr = (r1, r2) if P2[0, 3] < 0 else (r2, r1)  # SGBM wants the left image first
    matcher = cv2.StereoSGBM_create(
        minDisparity=-128,
        numDisparities=256,
        blockSize=5,
        P1=8 * 25,
        P2=32 * 25,
        uniquenessRatio=5,
        mode=cv2.STEREO_SGBM_MODE_HH,
    )
    t0 = time.perf_counter()
    disp = matcher.compute(L, Rr).astype(np.float32) / 16.0
    dt = time.perf_counter() - t0
    # back to the original (distorted) pixels through the rectification maps, then our own forward
    # intersection with the thesis cameras (no frame conversions to get wrong)
    vv, uu = np.nonzero(disp > -128)
    if P2[0, 3] >= 0:  # the pair was swapped for SGBM
        raise RuntimeError("unexpected rectification order")
    ua = np.c_[m1[0][vv, uu], m1[1][vv, uu]].astype(np.float64)
    xs = (uu - disp[vv, uu]).astype(np.float32)
    from scipy.ndimage import map_coordinates

    coords = np.vstack([vv.astype(np.float64), xs.astype(np.float64)])
    ub = np.c_[map_coordinates(m2[0], coords, order=1), map_coordinates(m2[1], coords, order=1)].astype(np.float64)
    from dapuzzo_nb.surface import forward_intersection

    inter = forward_intersection([cams[t], cams[s]], np.stack([ua, ub], axis=1), 1.0, blunder_mm=None)
    Xo = inter.xyz[np.isfinite(inter.xyz).all(axis=1)]
    Xo = Xo[np.linalg.norm(Xo - head.centre_object_mm, axis=1) < head.bounding_radius_mm + 5.0]
    d = head.implicit_value(Xo)  # radial distance [mm] (signed_distance does not converge far off the surface)
    good = np.abs(d) < 50
    dg = np.abs(d[good])
    return dt, int(good.sum()), float(dg.mean()), float(np.median(dg)), float((dg > 1).mean())


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--shifts", type=int, nargs="*", default=[1])
    ap.add_argument("--cache", default="/tmp/dense_head.npz")
    ap.add_argument(
        "--min-images", type=int, default=1, help="search images a point needs (default 1, as dapuzzo measure; 0 = all)"
    )
    ap.add_argument("--warp", default="quadratic", choices=["affine", "quadratic"], help="LSM shape function")
    ap.add_argument("--interpolation", default="bilinear", choices=["bilinear", "bicubic", "bspline3"])
    args = ap.parse_args(argv)
    from dapuzzo_nb.matching.dense import match_dense
    from dapuzzo_nb.matching.presets import dense_preset
    from dapuzzo_nb.surface import cloud_from_dense
    from dapuzzo_nb.synth import DummyHead
    from dapuzzo_nb.synth.validation import truth_accuracy

    head = DummyHead()
    t0 = time.perf_counter()
    cams, imgs, xyz, vis = render(args.scale, Path(args.cache) if args.cache else None)
    print(f"render/load {time.perf_counter() - t0:.1f} s, images {imgs.shape}")
    sees = all_see(cams, xyz, vis)
    lsm = dict(warp=args.warp, interpolation=args.interpolation)
    for ps in args.shifts:
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            r = match_dense(
                imgs[1],
                [imgs[0], imgs[2]],
                template_camera=cams[1],
                search_cameras=[cams[0], cams[2]],
                min_images=args.min_images or None,
                params=dense_preset("dummy", pixel_shift=ps, lsm=lsm),
            )
            times.append(time.perf_counter() - t0)
        cloud, _ = cloud_from_dense(r, cams[1], [cams[0], cams[2]])
        acc = truth_accuracy(cloud, head)
        m, bl, ratio = acc["mean |d| [mm]"], acc["blunders |d|>1mm [%]"] / 100, acc["median |d|/σ_n"]
        cov = r.coverage(sees & r.roi_mask)
        print(
            f"warp {args.warp}, {args.interpolation}, pixel shift {ps}: points {len(cloud)}, first run "
            f"{times[0]:.2f} s, warm {times[1]:.2f} s "
            f"({r.timings_s}), coverage {100 * cov:.1f} % of {(sees & r.roi_mask).sum()} all-see ROI pixels, "
            f"mean|d| {m:.4f} mm, blunders {100 * bl:.3f} %, median |d|/sigma_n {ratio:.3f}, sigma mean "
            f"{cloud.sigma.mean():.4f} mm"
        )
    dt, n, md, med, bl = sgbm(cams, imgs, head)
    print(
        "OpenCV StereoSGBM (left/centre rectified, HH, block 5, unfiltered, points within the head's sphere): "
        f"{dt:.2f} s, "
        f"{n} points, mean|d| {md:.3f} mm, median |d| {med:.3f} mm, |d| > 1 mm {100 * bl:.2f} %"
    )


if __name__ == "__main__":
    main()
