"""Checks of a calibration beyond its own residuals.

- :func:`leave_one_pose_out`: the adjustment of a rigid-target calibration (chessboard, ChArUco,
  moved field) repeated with each board pose left out; the jackknife spread of the stereo baselines
  is the empirical counterpart of their σ from the covariance (Efron & Stein 1981:
  σ_J² = (n − 1)/n · Σ (b_i − b̄)²).
- :func:`truth_projection_error`: for the synthetic lab, how far the calibrated cameras project the
  target points of every pose from where the true cameras do [px] (the world of a board calibration
  is the board at its reference frame, so no datum needs to be fitted).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dapuzzo_nb.errors import InputError

from .core import CalibrationResult, calibrate_rigid


def leave_one_pose_out(result: CalibrationResult, frames=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Repeat the adjustment of ``result`` without each board pose in turn.

    Returns (per_pose: frame, sigma0_px and one ``baseline_mm <a>-<b>`` column per camera pair;
    per_pair: camera_a, camera_b, baseline_mm, baseline_sigma_mm (covariance), jackknife_sigma_mm,
    ratio = jackknife / covariance σ, n_poses). Needs the observations kept by :func:`calibrate_rigid`.
    """
    ex = result.extras
    if "observations" not in ex:
        raise InputError("leave-one-pose-out needs a rigid-target calibration (chessboard, ChArUco, moved field)")
    obs, local = ex["observations"], ex["local"]
    all_frames = sorted(int(f) for f in np.unique(obs.frame))
    frames = all_frames if frames is None else [int(f) for f in frames]
    if len(all_frames) < 3:
        raise InputError(f"leave-one-pose-out needs at least 3 board poses, the calibration has {len(all_frames)}")
    initial = {c.name: c for c in result.cameras}
    pairs = [(r.camera_a, r.camera_b) for r in result.stereo.itertuples()]
    rows = []
    for f in frames:
        try:
            r = calibrate_rigid(
                obs.subset(obs.frame != f),
                local,
                ex["pixel_mm"],
                free=ex["free"],
                initial=initial,
                target=result.target,
                adjust_ids=ex.get("adjust_ids"),
                check_ids=ex.get("check_ids", ()),
                jackknife=False,
            )
        except InputError as exc:
            rows.append({"frame": f, "sigma0_px": np.nan, "note": str(exc)})
            continue
        row = {"frame": f, "sigma0_px": r.sigma0_px, "note": ""}
        st = {(s.camera_a, s.camera_b): s.baseline_mm for s in r.stereo.itertuples()}
        for a, b in pairs:
            row[f"baseline_mm {a}-{b}"] = st.get((a, b), np.nan)
        rows.append(row)
    per_pose = pd.DataFrame(rows)
    out = []
    for s in result.stereo.itertuples():
        col = f"baseline_mm {s.camera_a}-{s.camera_b}"
        b = per_pose[col].dropna().to_numpy() if col in per_pose else np.zeros(0)
        n = len(b)
        jk = float(np.sqrt((n - 1) / n * np.sum((b - b.mean()) ** 2))) if n >= 2 else np.nan
        out.append((s.camera_a, s.camera_b, s.baseline_mm, s.baseline_sigma_mm, jk, jk / s.baseline_sigma_mm, n))
    per_pair = pd.DataFrame(
        out,
        columns=[
            "camera_a",
            "camera_b",
            "baseline_mm",
            "baseline_sigma_mm",
            "jackknife_sigma_mm",
            "ratio",
            "n_poses",
        ],
    )
    return per_pose, per_pair


def truth_projection_error(result: CalibrationResult, true_cameras, poses, local: dict) -> pd.DataFrame:
    """RMS and max distance [px] between the projections of the target points of every pose through the
    calibrated and the true cameras (points inside the true image only), per camera.

    poses: true (R, t) target → object per frame (index = frame number); local: {id: xyz [mm]}.
    """
    ref = result.extras.get("reference_frame")
    if ref is None:
        raise InputError("truth_projection_error needs a rigid-target calibration (its reference frame)")
    R0, t0 = (np.asarray(a, float) for a in poses[int(ref)])
    X = np.array(list(local.values()), float)
    truth = {c.name: c for c in true_cameras}
    rows = []
    for cam in result.cameras:
        tc = truth[cam.name]
        d = []
        for R, t in poses:
            Xo = X @ np.asarray(R).T + np.asarray(t)
            ok = tc.depth(Xo) > 0
            uv_t = tc.project(Xo[ok])
            uv_e = cam.project((Xo[ok] - t0) @ R0)  # object → world (the board at the reference frame)
            ins = tc.in_image(uv_t)
            d.append(np.hypot(*(uv_e[ins] - uv_t[ins]).T))
        d = np.concatenate(d)
        rows.append((cam.name, float(np.sqrt(np.mean(d**2))), float(d.max()), len(d)))
    return pd.DataFrame(rows, columns=["camera", "rms_px", "max_px", "n"])
