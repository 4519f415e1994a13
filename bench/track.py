"""Surface tracking against the truth of a synthetic sequence, and against OpenCV pyramidal Lucas-Kanade.

    python bench/track.py --json bench/out/track.json [--motion nod] [--frames 16] [--scale 1] [--rig ...]
                          [--modes reference,frame-to-frame] [--no-lk] [--memory] [--sequence DIR]

One process, one sequence (rendered once into ``bench/out/sequences/``, or ``--sequence DIR``: a synthetic
session with ``truth/``), one first-frame cloud (``dapuzzo measure`` defaults at a pixel shift of 2, table 7.1)
for every method:

- ours: :func:`dapuzzo_nb.pipeline.track.track_session` in each mode of ``--modes`` (the table C.2 "walking"
  preset; surface measurement and density refill every 2 frames), warm (a short run first compiles and loads
  everything);
- OpenCV ``calcOpticalFlowPyrLK`` (21 × 21 window, 3 pyramid levels, frame to frame, the same first points in
  every camera) plus the same forward intersection: a point lives while the template camera and one other
  keep it (no refill: LK tracks points, not a surface).

Reported per method: point-frames, point-frames per second (tracking only, and the whole run with the surface
measurements and the writing), the 3-D error against the true position of the material point each trajectory
started on (median, 95th percentile, blunders > 1 mm), the drift ratio (median error at the last frame over the
second), density (tracked points at the last frame over the first) and the mean trajectory length over the
sequence length. ``--memory``: peak RSS of ``track_session`` over 50 and over 200 frames of a long cheap
sequence (12 rendered frames at scale 0.3 played back and forth), each in a fresh process, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from dapuzzo_nb import status as S
from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.camera.intersection import forward_intersection
from dapuzzo_nb.pipeline.measure import measure_session
from dapuzzo_nb.pipeline.track import cloud_observations, track_session
from dapuzzo_nb.surface import read_point_cloud, write_point_cloud
from dapuzzo_nb.synth.render import RENDER_VERSION, tracking_skin
from dapuzzo_nb.synth.session import write_dummy_head_session
from dapuzzo_nb.synth.tracking_truth import error_summary, tracking_errors
from dapuzzo_nb.tracking import table as T

OUT = Path(__file__).resolve().parent / "out"


def sequence(motion: str, frames: int, scale: float, rig: str, seed: int) -> Path:
    """The rendered sequence (cached under bench/out/sequences)."""
    d = OUT / "sequences" / f"{rig}_{motion}_{frames}f_s{scale:g}_seed{seed}_r{RENDER_VERSION}"
    if not (d / "truth" / "frames.json").is_file():
        tmp = Path(tempfile.mkdtemp(dir=OUT / "sequences" if (OUT / "sequences").exists() else None))
        shutil.rmtree(tmp)
        write_dummy_head_session(
            tmp,
            rig=rig,
            seed=seed,
            projection=False,
            scale=scale,
            settings=tracking_skin(scale),
            frames=frames,
            motion=motion,
            progress=True,
        )
        d.parent.mkdir(parents=True, exist_ok=True)
        if d.exists():
            shutil.rmtree(d)
        os.rename(tmp, d)
    return d


def first_cloud(seq: Path) -> tuple[Path, float]:
    """The first frame measured with the defaults of ``dapuzzo measure`` at a pixel shift of 2 (table 7.1)."""
    ses = Session.open(seq)
    path = seq.parent / f"{seq.name}_frame0.ply"
    t0 = time.perf_counter()
    m = measure_session(ses, frame=ses.frames[0], step=2)  # the template: the session's default
    dt = time.perf_counter() - t0
    if not path.is_file():
        write_point_cloud(path, m.cloud)
    return path, dt


def judge(table: pd.DataFrame, seq: Path, template: str, n_frames: int) -> dict:
    e = tracking_errors(table, seq, template)
    out = {k: round(v, 5) if isinstance(v, float) else v for k, v in error_summary(e).items()}
    per_frame = T.tracked_rows(table).groupby("frame").size()
    lengths = T.tracked_rows(table).groupby("point_id").size()
    out["density_last_over_first"] = round(float(per_frame.iloc[-1] / per_frame.iloc[0]), 4)
    out["mean_length_frames"] = round(float(lengths.mean()), 3)
    out["mean_length_of_sequence"] = round(float(lengths.mean() / n_frames), 4)
    out["median_error_per_frame_mm"] = {
        int(f): round(float(v), 5) for f, v in e.groupby("frame")["error_mm"].median().items()
    }
    return out


def ours(seq: Path, cloud: Path, mode: str, frames: str, template: str) -> tuple[dict, pd.DataFrame]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "t.parquet"
        s = track_session(seq, out=out, cloud=cloud, template=template, mode=mode, frames=frames)
        table = pd.read_parquet(out)
    t = s.timings_s
    res = {
        "point_frames": s.point_frames,
        "trajectories": s.trajectories,
        "refilled": s.refilled,
        "timings_s": {k: round(v, 3) for k, v in t.items()},
        "point_frames_per_s_tracking": round(s.point_frames / t["track"]),
        "point_frames_per_s_total": round(s.point_frames / t["total"]),
        "ends": s.ends,
    }
    return res, table


def lk_peer(seq: Path, cloud: Path, frames: list[int], template: str) -> tuple[dict, pd.DataFrame]:
    """OpenCV pyramidal LK (21 × 21, maxLevel 2 = 3 levels) frame to frame in every camera + forward intersection."""
    ses = Session.open(seq)
    names = list(ses.camera_names)
    cams = [ses.camera(n) for n in names]
    t_idx = names.index(template)
    uv0, _ = cloud_observations(read_point_cloud(cloud), names, cams)
    keep = np.isfinite(uv0[:, t_idx, 0]) & (np.isfinite(uv0[:, :, 0]).sum(axis=1) >= 2)
    uv = uv0[keep].astype(np.float32)
    ids = np.nonzero(keep)[0]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
    rows = []
    t_track = 0.0
    images = [ses.image(n, frames[0], dtype=np.uint8) for n in names]
    alive = np.isfinite(uv[:, :, 0])
    for i, f in enumerate(frames):
        if i > 0:
            nxt = [ses.image(n, f, dtype=np.uint8) for n in names]
            t0 = time.perf_counter()
            for c in range(len(names)):
                m = alive[:, c]
                if not m.any():
                    continue
                p1, st, _ = cv2.calcOpticalFlowPyrLK(
                    images[c], nxt[c], uv[m, c].reshape(-1, 1, 2), None, winSize=(21, 21), maxLevel=2, criteria=crit
                )
                ok = st.ravel() == 1
                idx = np.nonzero(m)[0]
                uv[idx, c] = p1.reshape(-1, 2)
                alive[idx[~ok], c] = False
            t_track += time.perf_counter() - t0
            images = nxt
        live = alive[:, t_idx] & (alive.sum(axis=1) >= 2)
        alive &= live[:, None]
        t0 = time.perf_counter()
        obs = np.where(alive[:, :, None], uv, np.nan).astype(np.float64)
        a = np.nonzero(live)[0]
        inter = forward_intersection(cams, obs[a], np.full_like(obs[a], 0.05), variance="pooled", blunder_mm=None)
        t_track += time.perf_counter() - t0
        df = pd.DataFrame({"point_id": ids[a], "frame": f, "status": np.where(inter.status == S.OK, 0, S.TRACK_NO_3D)})
        df[list(T.XYZ)] = inter.xyz
        for c, n in enumerate(names):
            df[f"u_{n}"] = obs[a, c, 0]
            df[f"v_{n}"] = obs[a, c, 1]
        rows.append(df)
    table = pd.concat(rows, ignore_index=True)
    pf = int((table["status"] == 0).sum())
    return {
        "point_frames": pf,
        "timings_s": {"track": round(t_track, 3)},
        "point_frames_per_s_tracking": round(pf / t_track),
    }, table


def long_sequence(src_frames: int = 12, n: int = 200) -> Path:
    """A long cheap sequence: ``src_frames`` rendered nod frames at scale 0.3, played back and forth to n frames
    (hard links; the memory test needs a long sequence, not new images)."""
    src = sequence("nod", src_frames, 0.3, "validation-triplet", 0)
    d = OUT / "sequences" / f"long_{n}f"
    if (d / "calibration.toml").is_file():
        return d
    if d.exists():
        shutil.rmtree(d)
    cycle = list(range(src_frames)) + list(range(src_frames - 2, 0, -1))
    for cam_dir in (src / "images").iterdir():
        (d / "images" / cam_dir.name).mkdir(parents=True)
        for k in range(n):
            os.link(cam_dir / f"{cycle[k % len(cycle)]:06d}.png", d / "images" / cam_dir.name / f"{k:06d}.png")
    shutil.copy(src / "calibration.toml", d / "calibration.toml")
    return d


MEMORY_CHILD = """
import resource, sys, tempfile
from pathlib import Path
from dapuzzo_nb.pipeline.track import track_session
with tempfile.TemporaryDirectory() as tmp:
    s = track_session(sys.argv[1], out=Path(tmp) / "t.parquet", frames=sys.argv[2])
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, s.point_frames)
"""


def memory(n_short: int = 50, n_long: int = 200) -> dict:
    seq = long_sequence(n=n_long)
    out = {}
    for n in (n_short, n_long):
        r = subprocess.run(
            [sys.executable, "-c", MEMORY_CHILD, str(seq), f"0:{n - 1}"], capture_output=True, text=True, check=True
        )
        kb, pf = r.stdout.split()[-2:]
        out[f"peak_rss_mb_{n}_frames"] = round(int(kb) / 1024, 1)
        out[f"point_frames_{n}_frames"] = int(pf)
    out["ratio"] = round(out[f"peak_rss_mb_{n_long}_frames"] / out[f"peak_rss_mb_{n_short}_frames"], 3)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--motion", default="nod")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--rig", default="validation-triplet")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sequence", help="a synthetic session with truth/ instead of rendering one")
    ap.add_argument("--modes", default="reference,frame-to-frame")
    ap.add_argument("--no-lk", action="store_true")
    ap.add_argument("--memory", action="store_true")
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    seq = Path(a.sequence) if a.sequence else sequence(a.motion, a.frames, a.scale, a.rig, a.seed)
    ses = Session.open(seq)
    frames = list(ses.frames)
    span = f"{frames[0]}:{frames[-1]}"
    cloud, t_cloud = first_cloud(seq)
    template = read_point_cloud(cloud).camera_names[0]  # the cloud's template camera (tracking's default)
    # warm: compile and load everything on a short run
    with tempfile.TemporaryDirectory() as tmp:
        track_session(
            seq, out=Path(tmp) / "w.parquet", cloud=cloud, template=template, frames=f"{frames[0]}:{frames[2]}"
        )
    res = {
        "sequence": str(seq),
        "frames": len(frames),
        "cameras": list(ses.camera_names),
        "template": template,
        "first_cloud_points": int(len(read_point_cloud(cloud).xyz)),
        "first_cloud_measure_s": round(t_cloud, 2),
        "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count())),
        "load_average": os.getloadavg(),
        "methods": {},
    }
    for mode in [m.strip() for m in a.modes.split(",") if m.strip()]:
        r, table = ours(seq, cloud, mode, span, template)
        r.update(judge(table, seq, template, len(frames)))
        res["methods"][f"ours-{mode}"] = r
        print(
            f"ours {mode}: {r['point_frames_per_s_tracking']} pf/s tracking, {r['point_frames_per_s_total']} total, "
            f"median {r['median_mm']} mm, p95 {r['p95_mm']}, blunders {r['blunders_pct']} %, drift {r['drift_ratio']}, "
            f"density {r['density_last_over_first']}, length {r['mean_length_of_sequence']}",
            flush=True,
        )
    if not a.no_lk:
        r, table = lk_peer(seq, cloud, frames, template)
        r.update(judge(table, seq, template, len(frames)))
        res["methods"]["opencv-lk21x3"] = r
        print(
            f"LK: {r['point_frames_per_s_tracking']} pf/s, median {r['median_mm']} mm, p95 {r['p95_mm']}, "
            f"blunders {r['blunders_pct']} %, drift {r['drift_ratio']}, density {r['density_last_over_first']}",
            flush=True,
        )
        ref = res["methods"].get("ours-reference")
        if ref:
            res["ratios_ours_reference_over_lk"] = {
                "speed_tracking": round(ref["point_frames_per_s_tracking"] / r["point_frames_per_s_tracking"], 3),
                "median_error": round(ref["median_mm"] / r["median_mm"], 3),
                "p95_error": round(ref["p95_mm"] / r["p95_mm"], 3),
            }
    if a.memory:
        res["memory"] = memory()
        print("memory", res["memory"], flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
