"""Chessboard stereo calibration: ours against OpenCV ``stereoCalibrate`` on a real image set.

    python bench/chessboard_opencv.py 'DIR/left*.jpg' 'DIR/right*.jpg' --target chessboard:9x6,25 \
        [--detector sb|classic] [--free c,xh,yh,k1,k2,p1,p2,sc,sh] [--json OUT.json] [--no-jackknife]

The two globs are the two cameras; a frame number is the digits of a file name (left07.jpg → 7),
the images are copied into a temporary session (images/<camera>/<frame:06d>.png). The image sets
are not part of the repository (e.g. OpenCV's samples/data left01..14.jpg / right01..14.jpg).

- ours: ``calibrate_session(session, "chessboard:...")`` (detection, orientation, self-calibrating
  bundle with data snooping), σ̂0 [px per coordinate], the RMS of the residual vectors [px] over the
  used observations and over all, fx fy per camera, the baseline with its σ from the covariance and
  from the pose jackknife of the result, and (unless ``--no-jackknife``) the spread of a full
  leave-one-pose-out run (each pose left out, everything from the approximations on repeated);
- OpenCV on *the same corners of the same frames*: ``calibrateCamera`` per camera (k1 k2 p1 p2 k3),
  then ``stereoCalibrate`` with ``CALIB_USE_INTRINSIC_GUESS`` (everything refined jointly, as our
  bundle); its RMS is that of the residual vectors over both images (OpenCV's definition);
- OpenCV's own pipeline as in its ``stereo_calib`` sample: ``findChessboardCorners`` +
  ``cornerSubPix`` (11 × 11), the same two calls, on the frames where it finds the board in both.
The epipolar error is the RMS distance of each corner from its partner's epipolar line (both
directions, ideal images), for both calibrations.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.acquisition.session import write_image
from dapuzzo_nb.calibration import calibrate_session
from dapuzzo_nb.calibration.chessboard import ChessboardOptions, parse_chessboard
from dapuzzo_nb.calibration.stereo import epipolar_distances_px
from dapuzzo_nb.calibration.validate import leave_one_pose_out
from dapuzzo_nb.camera import from_opencv, to_opencv


def frame_number(path: str) -> int:
    digits = re.findall(r"\d+", Path(path).stem)
    if not digits:
        raise SystemExit(f"{path}: no digits in the file name")
    return int(digits[-1])


def build_session(folder: Path, globs: dict) -> dict:
    """The recipe of docs/formats.md: images/<camera>/<frame:06d>.png, frame numbers from the file names."""
    files = {}
    for cam, pattern in globs.items():
        for p in sorted(glob.glob(pattern)):
            img = cv2.imread(p, cv2.IMREAD_UNCHANGED)
            if img is None:
                print(f"  unreadable, left out: {p}", file=sys.stderr)
                continue
            f = frame_number(p)
            write_image(folder, cam, f, img if img.ndim == 2 else img[..., ::-1])
            files[(cam, f)] = p
    return files


def opencv_stereo(names, sizes, uv_a, uv_b, X):
    """calibrateCamera per camera, then stereoCalibrate (USE_INTRINSIC_GUESS) on the same views.
    X: the board points (n, 3), or one array per view."""
    obj = [np.asarray(x, np.float32) for x in X] if isinstance(X, list) else [X.astype(np.float32)] * len(uv_a)
    ia = [u.astype(np.float32).reshape(-1, 1, 2) for u in uv_a]
    ib = [u.astype(np.float32).reshape(-1, 1, 2) for u in uv_b]
    rms_a, Ka, da, _, _ = cv2.calibrateCamera(obj, ia, sizes[0], None, None)
    rms_b, Kb, db, _, _ = cv2.calibrateCamera(obj, ib, sizes[1], None, None)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-9)
    rms, Ka, da, Kb, db, R, T, E, F = cv2.stereoCalibrate(
        obj, ia, ib, Ka, da, Kb, db, sizes[0], criteria=crit, flags=cv2.CALIB_USE_INTRINSIC_GUESS
    )
    ca = from_opencv(names[0], sizes[0], Ka, da.ravel(), np.eye(3), np.zeros(3))
    cb = from_opencv(names[1], sizes[1], Kb, db.ravel(), R, T.ravel())
    epi = epipolar_distances_px(ca, cb, np.concatenate(uv_a), np.concatenate(uv_b))
    return {
        "rms_px": float(rms),
        "mono_rms_px": [float(rms_a), float(rms_b)],
        "fx": [float(Ka[0, 0]), float(Kb[0, 0])],
        "fy": [float(Ka[1, 1]), float(Kb[1, 1])],
        "baseline_mm": float(np.linalg.norm(T)),
        "rotation_deg": float(np.degrees(np.linalg.norm(cv2.Rodrigues(R)[0]))),
        "epipolar_rms_px": float(np.sqrt(np.mean(epi**2))),
        "views": len(uv_a),
    }


def opencv_sample_corners(files, names, board, frames):
    """OpenCV's stereo_calib sample: findChessboardCorners + cornerSubPix(11×11) where found in both images."""
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 0.01)
    out = {n: [] for n in names}
    for f in frames:
        got = []
        for n in names:
            p = files.get((n, f))
            img = cv2.imread(p, cv2.IMREAD_GRAYSCALE) if p else None
            ok, c = (
                (False, None)
                if img is None
                else cv2.findChessboardCorners(
                    img, board.pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
                )
            )
            if not ok:
                break
            got.append(cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit).reshape(-1, 2))
        if len(got) == len(names):
            for n, g in zip(names, got):
                out[n].append(g)
    return out


def run(globs, target, detector, free, jackknife):
    board = parse_chessboard(target.partition(":")[2], target)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        files = build_session(folder, globs)
        t0 = time.perf_counter()
        res = calibrate_session(folder, target, free=free, chessboard=ChessboardOptions(detector=detector))
        t_ours = time.perf_counter() - t0
    r = res.residuals
    used = r[r.used]
    ours = {
        "sigma0_px": float(res.sigma0_px),
        "rms_used_px": float(np.sqrt(np.mean(used.du**2 + used.dv**2))),
        "used": int(r.used.sum()),
        "observations": len(r),
        "fx": [float(to_opencv(c).K[0, 0]) for c in res.cameras],
        "fy": [float(to_opencv(c).K[1, 1]) for c in res.cameras],
        "baseline_mm": float(res.stereo.baseline_mm.iloc[0]),
        "baseline_sigma_mm": float(res.stereo.baseline_sigma_mm.iloc[0]),
        "baseline_sigma_jk_mm": float(res.stereo.get("baseline_sigma_jk_mm", [np.nan])[0]),
        "rotation_deg": float(res.stereo.rotation_deg.iloc[0]),
        "epipolar_rms_px": float(res.stereo.epipolar_rms_px.iloc[0]),
        "cameras": [c.name for c in res.cameras],
        "views": int(r.frame.nunique()),
        "seconds": t_ours,
        "skipped": [f"{s.camera} {s.frame}: {s.reason}" for s in res.skipped.itertuples()],
    }
    # all observations (rejected ones too): residuals from the adjusted cameras and poses
    ex = res.extras
    obs = ex["observations"]
    cams = {c.name: c for c in res.cameras}
    fr = {f: k for k, f in enumerate(ex["frames"])}
    X = board.corners_mm()
    d2 = []
    for c, f, i, uv in zip(obs.cam, obs.frame, obs.point, obs.uv):
        cam = cams[obs.camera_names[c]]
        R, t = ex["poses_R"][fr[int(f)]], ex["poses_t"][fr[int(f)]]
        d2.append(np.sum((cam.project((R @ X[i] + t)[None])[0] - uv) ** 2))
    ours["rms_all_px"] = float(np.sqrt(np.mean(d2)))
    if jackknife:
        t0 = time.perf_counter()
        _, pair = leave_one_pose_out(res)
        ours["jackknife_sigma_mm"] = float(pair.jackknife_sigma_mm.iloc[0])
        ours["jackknife_ratio"] = float(pair.ratio.iloc[0])
        ours["jackknife_seconds"] = time.perf_counter() - t0
    # OpenCV on the same corners of the same frames (the frames both cameras kept)
    order = [c.name for c in res.cameras]
    by = {}
    for c, f, i, uv in zip(obs.cam, obs.frame, obs.point, obs.uv):
        by.setdefault((obs.camera_names[c], int(f)), {})[int(i)] = uv
    frames = sorted(f for f in {f for _, f in by} if all((n, f) in by for n in order))
    uv = {n: [np.array([by[(n, f)][i] for i in range(len(X))]) for f in frames] for n in order}
    sizes = [tuple(int(s) for s in cams[n].size) for n in order]
    same = opencv_stereo(order, sizes, uv[order[0]], uv[order[1]], X)
    # the same, without the corners our data snooping rejected (in either image of the pair)
    bad = {(row.camera, int(row.frame), int(row.point)) for row in r[~r.used].itertuples()}
    keep = [[i for i in range(len(X)) if not any((n, f, i) in bad for n in order)] for f in frames]
    clean = opencv_stereo(
        order,
        sizes,
        [u[k] for u, k in zip(uv[order[0]], keep)],
        [u[k] for u, k in zip(uv[order[1]], keep)],
        [X[k] for k in keep],
    )
    all_frames = sorted({f for _, f in files})
    sample = opencv_sample_corners(files, order, board, all_frames)
    own = opencv_stereo(order, sizes, sample[order[0]], sample[order[1]], X) if len(sample[order[0]]) >= 3 else None
    return {
        "target": target,
        "detector": detector,
        "free": list(free),
        "ours": ours,
        "opencv_same_corners": same,
        "opencv_same_corners_clean": clean,
        "opencv_sample": own,
    }


def table(out) -> str:
    o, s, c, p = out["ours"], out["opencv_same_corners"], out["opencv_same_corners_clean"], out["opencv_sample"]
    peers = [s, c, p]

    def cells(fn):
        return " | ".join(fn(x) if x else "-" for x in peers)

    lines = [
        f"| free: {','.join(out['free'])} | ours ({out['detector']}) | OpenCV, same corners | OpenCV, same corners "
        "without those our data snooping rejected | OpenCV sample pipeline (11x11) |",
        "|---|---|---|---|---|",
        f"| poses (image pairs) | {o['views']} | " + cells(lambda x: str(x["views"])) + " |",
        f"| σ0 [px/coord] / RMS of the residual vectors [px] | {o['sigma0_px']:.4f} / {o['rms_used_px']:.4f} "
        f"(all obs. {o['rms_all_px']:.4f}; {o['observations'] - o['used']} rejected) | "
        + cells(lambda x: f"RMS {x['rms_px']:.4f}")
        + " |",
    ]
    for k in range(2):
        lines.append(
            f"| fx / fy {o['cameras'][k]} [px] | {o['fx'][k]:.2f} / {o['fy'][k]:.2f} | "
            + cells(lambda x, k=k: f"{x['fx'][k]:.2f} / {x['fy'][k]:.2f}")
            + " |"
        )
    jk = f"; pose jackknife σ {o['baseline_sigma_jk_mm']:.4f}"
    if "jackknife_sigma_mm" in o:
        jk += f", full leave-one-pose-out σ {o['jackknife_sigma_mm']:.4f}"
    lines.append(
        f"| baseline [mm] | {o['baseline_mm']:.4f} ± {o['baseline_sigma_mm']:.4f}{jk} | "
        + cells(lambda x: f"{x['baseline_mm']:.4f}")
        + " |"
    )
    lines.append(
        f"| epipolar RMS [px] | {o['epipolar_rms_px']:.4f} | " + cells(lambda x: f"{x['epipolar_rms_px']:.4f}") + " |"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("left")
    ap.add_argument("right")
    ap.add_argument("--target", required=True)
    ap.add_argument("--names", default="left,right")
    ap.add_argument("--detector", default="classic")
    ap.add_argument("--free", default="c,xh,yh,k1,k2,p1,p2,sc,sh")
    ap.add_argument("--no-jackknife", action="store_true")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    names = a.names.split(",")
    out = run({names[0]: a.left, names[1]: a.right}, a.target, a.detector, tuple(a.free.split(",")), not a.no_jackknife)
    out["load_average"] = os.getloadavg()
    print(table(out))
    for s in out["ours"]["skipped"]:
        print("  skipped", s)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
