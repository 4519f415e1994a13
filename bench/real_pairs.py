"""Benchmark: dense matching of real rectified stereo pairs with ground truth, side by side with OpenCV StereoSGBM.

Pairs (``--pair``, repeatable):

- ``motorcycle``: scikit-image's ``data.stereo_motorcycle()`` (Middlebury 2014 "Motorcycle", down-sampled 4×,
  741 × 500; shipped with scikit-image, offline), with the calibration its docstring gives for the down-sampled
  images (focal length 994.978 px, principal point (311.193, 254.877) px, right principal point 31.086 px farther
  right, baseline 193.001 mm): a scene 2-5 m away;
- ``middlebury2003=DIR``: a Middlebury 2003 pair (``im2.png``, ``im6.png``, ground truth ``disp2.png`` or
  ``disp2.pgm`` in quarter pixels, 0 = unknown). No calibration is published: two parallel cameras with the focal
  length = the image width and a 100 mm baseline (image-space results do not depend on these);
- ``middlebury2014=DIR``: a Middlebury 2014 / MiddEval3 folder (``im0.png``, ``im1.png``, ``disp0.pfm`` or
  ``disp0GT.pfm``, ``calib.txt``).

Rectified pairs become two parallel cameras (:func:`dapuzzo_nb.camera.opencv.from_opencv`); the left image is the
template. Ours: :func:`dapuzzo_nb.matching.match_dense` (preset "dummy", pixel shift ``--step``, automatic seeds,
ROI and depth range) and :func:`dapuzzo_nb.surface.cloud_from_dense` (default, scale-free blunder rules): the
points the user gets. The disparity of a point is u_left − u_right of its match, compared with the ground truth
at its template pixel. Peer: ``cv2.StereoSGBM`` (block 5, P1 = 8·25, P2 = 32·25, uniqueness 5, mode HH, the
disparity range of the ground truth rounded up to 16 — the range given to it, ours finds its own). Reported per
pair: coverage (points / ground-truth pixels of the whole image), median |error| [px], share of points beyond
0.5 px and 1 px, time [s] (ours after a warm-up run that compiles the kernels), and the ratios ours / SGBM.

    .venv/bin/python bench/real_pairs.py --pair motorcycle --pair middlebury2003=/path/to/cones --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np


def _parallel_cameras(size, f_px, cx_left, cy, cx_right, baseline_mm):
    from dapuzzo_nb.camera.opencv import from_opencv

    K0 = np.array([[f_px, 0.0, cx_left], [0.0, f_px, cy], [0.0, 0.0, 1.0]])
    K1 = K0.copy()
    K1[0, 2] = cx_right
    z = np.zeros(5)
    left = from_opencv("left", size, K0, z, R=np.eye(3), t=np.zeros(3), pixel_mm=0.005)
    right = from_opencv("right", size, K1, z, R=np.eye(3), t=np.array([-baseline_mm, 0.0, 0.0]), pixel_mm=0.005)
    return left, right


def _grey(img):
    import cv2

    a = np.asarray(img)
    return cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) if a.ndim == 3 else a


def load_motorcycle():
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    disp = np.where(np.isfinite(disp), disp, np.nan)  # NaN and inf: no ground truth
    h, w = disp.shape
    cams = _parallel_cameras((w, h), 994.978, 311.193, 254.877, 311.193 + 31.086, 193.001)
    return "motorcycle (scikit-image)", _grey(left), _grey(right), disp.astype(np.float64), cams


def load_middlebury2003(folder):
    import cv2

    d = Path(folder)
    left = cv2.imread(str(d / "im2.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(d / "im6.png"), cv2.IMREAD_GRAYSCALE)
    gt_path = d / "disp2.png" if (d / "disp2.png").exists() else d / "disp2.pgm"
    gt = cv2.imread(str(gt_path), cv2.IMREAD_GRAYSCALE)
    if left is None or right is None or gt is None:
        raise SystemExit(f"{d}: expected im2.png, im6.png and disp2.png (or disp2.pgm)")
    disp = np.where(gt > 0, gt / 4.0, np.nan)
    h, w = disp.shape
    cams = _parallel_cameras((w, h), float(w), (w - 1) / 2, (h - 1) / 2, (w - 1) / 2, 100.0)
    return f"Middlebury 2003 {d.name}", left, right, disp, cams


def _read_pfm(path):
    with open(path, "rb") as fh:
        kind = fh.readline().strip()
        w, h = map(int, fh.readline().split())
        scale = float(fh.readline())
        data = np.fromfile(fh, "<f4" if scale < 0 else ">f4")
    a = data.reshape(h, w, 3 if kind == b"PF" else 1)[..., 0]
    return np.flipud(a).astype(np.float64)


def load_middlebury2014(folder):
    import cv2

    d = Path(folder)
    calib = {}
    for line in (d / "calib.txt").read_text().splitlines():
        if "=" in line:
            k, v = line.split("=", 1)
            calib[k.strip()] = v.strip()
    K0 = np.array([[float(x) for x in row.split()] for row in calib["cam0"].strip("[]").split(";")])
    K1 = np.array([[float(x) for x in row.split()] for row in calib["cam1"].strip("[]").split(";")])
    left = cv2.imread(str(d / "im0.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(d / "im1.png"), cv2.IMREAD_GRAYSCALE)
    gtp = d / "disp0.pfm" if (d / "disp0.pfm").exists() else d / "disp0GT.pfm"
    disp = _read_pfm(gtp)
    disp[~np.isfinite(disp) | (disp <= 0)] = np.nan
    h, w = disp.shape
    cams = _parallel_cameras((w, h), K0[0, 0], K0[0, 2], K0[1, 2], K1[0, 2], float(calib["baseline"]))
    return f"Middlebury 2014 {d.name}", left, right, disp, cams


def ours(left, right, cams, step):
    from dapuzzo_nb.matching.dense import match_dense
    from dapuzzo_nb.matching.presets import dense_preset
    from dapuzzo_nb.surface import cloud_from_dense

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = match_dense(
            left,
            [right],
            template_camera=cams[0],
            search_cameras=[cams[1]],
            params=dense_preset("dummy", pixel_shift=step),
        )
        cloud, inter = cloud_from_dense(r, cams[0], [cams[1]])
    dt = time.perf_counter() - t0
    ok = inter.status == 0
    tp = r.template_points[ok]
    d = tp[:, 0] - r.multi.points[0][ok, 0]
    info = {
        "matched": r.n_points,
        "points": int(ok.sum()),
        "seeds": f"{int(r.seeds.accepted.sum())} of {len(r.seeds)}",
        "restarts": [(x["accepted"], x["new_nodes"]) for x in r.restarts],
        "timings_s": {k: round(v, 2) for k, v in r.timings_s.items()},
        "messages": list(r.messages) + list(inter.messages),
    }
    return tp, d, dt, info


def sgbm(left, right, gt):
    import cv2

    nd = int(np.ceil((np.nanmax(gt) + 1) / 16.0) * 16)
    bs = 5
    m = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=nd,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        uniquenessRatio=5,
        mode=cv2.STEREO_SGBM_MODE_HH,
    )
    t0 = time.perf_counter()
    disp = m.compute(left, right).astype(np.float64) / 16.0
    dt = time.perf_counter() - t0
    vv, uu = np.nonzero(disp >= 0)
    return np.c_[uu, vv].astype(float), disp[vv, uu], dt, {"numDisparities": nd}, np.where(disp >= 0, disp, np.nan)


def score(tp, d, gt):
    g = gt[tp[:, 1].astype(int), tp[:, 0].astype(int)]
    fin = np.isfinite(g)
    e = np.abs(d[fin] - g[fin])
    n_gt = int(np.isfinite(gt).sum())
    return {
        "coverage": float(fin.sum() / n_gt),
        "median_error_px": float(np.median(e)) if len(e) else float("nan"),
        "share_beyond_0.5px": float((e > 0.5).mean()) if len(e) else float("nan"),
        "share_beyond_1px": float((e > 1.0).mean()) if len(e) else float("nan"),
        "signed_median_px": float(np.median(d[fin] - g[fin])) if len(e) else float("nan"),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--pair", action="append", default=None, help="motorcycle | middlebury2003=DIR | middlebury2014=DIR"
    )
    ap.add_argument("--step", type=int, default=1, help="pixel shift of ours [px]")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    pairs = args.pair or ["motorcycle"]
    loaded = []
    for spec in pairs:
        kind, _, folder = spec.partition("=")
        loader = {
            "motorcycle": load_motorcycle,
            "middlebury2003": load_middlebury2003,
            "middlebury2014": load_middlebury2014,
        }.get(kind)
        if loader is None:
            raise SystemExit(f"--pair {spec}: unknown kind {kind!r}")
        loaded.append(loader(folder) if folder else loader())
    # warm-up: compile the kernels on the first pair at a pixel shift of 4 (not timed)
    name, left, right, gt, cams = loaded[0]
    t0 = time.perf_counter()
    ours(left, right, cams, 4)
    warm = time.perf_counter() - t0
    rows = []
    for name, left, right, gt, cams in loaded:
        tp, d, dt, info = ours(left, right, cams, args.step)
        s_ours = score(tp, d, gt) | {"time_s": dt}
        tq, dq, dtq, iq, dmap = sgbm(left, right, gt)
        s_sgbm = score(tq, dq, gt) | {"time_s": dtq}
        # like for like: SGBM on the pixels that ours measured, and on the others
        mine = np.zeros(gt.shape, bool)
        mine[tp[:, 1].astype(int), tp[:, 0].astype(int)] = True
        for lab, m in (("sgbm_on_our_pixels", mine), ("sgbm_on_the_other_pixels", ~mine)):
            vv, uu = np.nonzero(m & np.isfinite(dmap) & np.isfinite(gt))
            e = np.abs(dmap[vv, uu] - gt[vv, uu])
            iq[lab] = {
                "pixels": len(e),
                "median_error_px": float(np.median(e)),
                "share_beyond_0.5px": float((e > 0.5).mean()),
            }
        ratio = {k: (s_ours[k] / s_sgbm[k] if s_sgbm[k] else float("nan")) for k in s_ours if k != "signed_median_px"}
        rows.append(
            {
                "pair": name,
                "size": list(left.shape[::-1]),
                "ours": s_ours | info,
                "sgbm": s_sgbm | iq,
                "ratio_ours_over_sgbm": ratio,
            }
        )
        print(
            f"\n{name} ({left.shape[1]} x {left.shape[0]}), ground truth on {np.isfinite(gt).mean():.1%} of the pixels"
        )
        print(f"  {'':8s} {'coverage':>9s} {'median':>8s} {'>0.5px':>7s} {'>1px':>7s} {'signed':>7s} {'time':>7s}")
        for lab, s in (("ours", s_ours), ("SGBM", s_sgbm), ("ratio", ratio)):
            print(
                f"  {lab:8s} {s['coverage']:9.3f} {s['median_error_px']:8.3f} {s['share_beyond_0.5px']:7.3f} "
                f"{s['share_beyond_1px']:7.3f} {s.get('signed_median_px', float('nan')):7.3f} {s['time_s']:7.2f}"
            )
        for lab in ("sgbm_on_our_pixels", "sgbm_on_the_other_pixels"):
            q = iq[lab]
            print(f"  {lab}: {q['pixels']} px, median {q['median_error_px']:.3f}, >0.5px {q['share_beyond_0.5px']:.3f}")
        print(
            f"  ours: {info['points']} points of {info['matched']} matches, seeds {info['seeds']}, restarts "
            f"{info['restarts']}, {info['timings_s']}"
        )
        for m in info["messages"]:
            print(f"  message: {m}")
    load = os.getloadavg()
    out = {"pairs": rows, "step_px": args.step, "warm_up_s": warm, "load_average": load, "python": sys.version}
    print(f"\nwarm-up (compilation) {warm:.1f} s; load average {load[0]:.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
