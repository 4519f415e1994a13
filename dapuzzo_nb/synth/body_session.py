"""Write a synthetic full-body sequence (thesis 7.7) as a session folder, with exact truth (docs/synth.md).

``calibration.toml`` (the processed cameras), ``images/<camera>/<frame:06d>.png`` (8-bit grey; for the
interlaced ``walking-pair`` the odd fields, 768×288), ``interlaced/`` (walking-pair only: the full 768×576
frames with both fields and their frame cameras) and ``truth/``: per pixel and frame the material point
seen (or the background), the joint centres per frame, and a fixed set of material points with their
true positions, projections and visibility in every camera and frame.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.camera import Camera, write_calibration
from dapuzzo_nb.errors import InputError

from . import rigs
from .body import MATERIALS, BodyPose, HumanBody
from .body_appearance import Room
from .body_motion import MOTION_NAMES, motion, motion_pose
from .body_render import LABEL_BODY, BodyRenderSettings, frame_camera, render_body, render_interlaced

#: rigs whose cameras are the odd fields of interlaced frame cameras (section 7.7.1)
INTERLACED_RIGS = ("walking-pair",)
TRACKS_FILE = "tracks.parquet"


def sample_material_points(body: HumanBody, poses, n: int, seed: int = 0):
    """``n`` material points spread uniformly over the rest skin, each rigidly attached to one part in every
    pose of ``poses`` (points that enter a joint's blend zone in some pose are left out: their position is
    not a rigid function of one bone). Returns (material points (n, 3) [mm, rest frame], parts (n,))."""
    n = int(n)
    if n < 0:
        raise InputError(f"truth points must be >= 0, got {n}")
    rest = body.rest_pose()
    spacing = 6.0 * body.height_mm / 1750.0
    v, f = rest.mesh(spacing)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng([int(seed), 0x7A11])
    out_m, out_p = [], []
    got = 0
    for _ in range(20):
        if got >= n:
            break
        m = max(2 * (n - got), 256)
        k = rng.choice(len(f), size=m, p=area / area.sum())
        r1, r2 = rng.random(m), rng.random(m)
        s = np.sqrt(r1)
        p = (1 - s)[:, None] * tri[k, 0] + (s * (1 - r2))[:, None] * tri[k, 1] + (s * r2)[:, None] * tri[k, 2]
        p = rest.project_to_surface(p)
        _, part, wd = rest.material_points(p)
        ok = (wd == 1.0) & (np.abs(rest.implicit(p)) < 1e-6)
        p, part = p[ok], part[ok]
        for pose in poses:
            if not len(p):
                break
            ok = _rigid_state(pose, p, part) >= 0
            p, part = p[ok], part[ok]
        out_m.append(p)
        out_p.append(part)
        got += len(p)
    m = np.concatenate(out_m)[:n] if out_m else np.zeros((0, 3))
    part = np.concatenate(out_p)[:n] if out_p else np.zeros(0, np.int64)
    return m, part.astype(np.int64)


def _rigid_state(pose: BodyPose, material_mm, parts) -> np.ndarray:
    """Per point at this pose: 1 on the skin (exactly: its own part alone gives F = 0 there), 0 buried inside
    another part, −1 in a blend zone of its own part (not rigidly attached to its bone there)."""
    X = pose.to_world(material_mm, parts)
    f, w = pose.part_weights(X)
    own = w[np.arange(len(parts)), parts]
    state = np.full(len(parts), -1)
    state[(own == 1.0) & (np.abs(f) < 1e-6)] = 1
    state[(own == 0.0) & (f < -1e-6)] = 0
    return state


def point_truth(pose: BodyPose, material_mm, parts, cameras, room: Room | None = None) -> dict:
    """True state of material points at one pose: X (n, 3) [mm], on_surface (n,), and per camera
    u, v [px] (projection, NaN behind the camera), cos (of the angle between normal and line of sight) and
    visible (on the skin and in the room — above its floor, before its wall —, facing the camera, inside its
    image, the line of sight free of the body)."""
    X = pose.to_world(material_mm, parts)
    state = _rigid_state(pose, material_mm, parts)
    on = state == 1
    if room is not None:
        on &= (X[:, 2] > room.floor_z_mm) & (X[:, 1] < room.wall_y_mm)
    nrm = pose.normals(X)
    out = {"X": X, "on_surface": on, "cameras": {}}
    for cam in cameras:
        uv = cam.project(X)
        d = cam.projection_centre_mm - X
        cos = np.einsum("ij,ij->i", nrm, d / np.linalg.norm(d, axis=1)[:, None])
        vis = on & (cos > 0) & cam.in_image(uv, 0.0)
        if vis.any():
            sel = np.flatnonzero(vis)
            vis[sel] = pose.unblocked(X[sel], cam.projection_centre_mm, 0.01, nrm[sel])
        out["cameras"][cam.name] = {"uv": uv, "cos": cos, "visible": vis}
    return out


def _save_png(path: Path, img: np.ndarray) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), img):
        raise InputError(f"could not write image {path}")
    os.replace(tmp, path)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _save_pixel_truth(path: Path, truth: dict, camera: Camera) -> None:
    body = truth["body"]
    idx = np.flatnonzero(body.ravel()).astype(np.int32)
    dist = np.linalg.norm(truth["xyz_mm"].reshape(-1, 3)[idx] - camera.projection_centre_mm, axis=1)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(
        tmp,
        label=truth["label"],
        blend=truth["blend"],
        body_index=idx,
        body_range_mm=dist.astype(np.float32),
        body_material_mm=truth["material_mm"].reshape(-1, 3)[idx].astype(np.float32),
        body_normal=truth["normal"].reshape(-1, 3)[idx].astype(np.float16),
    )
    os.replace(tmp, path)


def _check_args(motion_name, rig, frames, scale, seed, truth_points):
    if motion_name not in MOTION_NAMES:
        raise InputError(f"unknown motion {motion_name!r}; known motions: {', '.join(MOTION_NAMES)}")
    m = motion(motion_name)
    rig = m.rig if rig is None else rig
    if rig not in rigs.RIG_NAMES:
        raise InputError(f"unknown rig {rig!r}; known rigs: {', '.join(rigs.RIG_NAMES)}")
    frames = m.frames if frames is None else frames
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or not 1 <= frames <= 10000:
        raise InputError(f"frames must be an integer in 1..10000, got {frames!r}")
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise InputError(f"scale must be a number, got {scale!r}") from None
    if not (math.isfinite(scale) and 0.05 <= scale <= 4.0):
        raise InputError(f"scale must be in [0.05, 4], got {scale}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    if (
        isinstance(truth_points, bool)
        or not isinstance(truth_points, (int, np.integer))
        or not 0 <= truth_points <= 10**6
    ):
        raise InputError(f"truth_points must be an integer in 0..1000000, got {truth_points!r}")
    return m, rig, int(frames), scale, int(seed), int(truth_points)


def write_body_session(
    out_dir,
    motion_name: str = "walking",
    rig: str | None = None,
    frames: int | None = None,
    scale: float = 1.0,
    seed: int = 0,
    settings: BodyRenderSettings | None = None,
    body: HumanBody | None = None,
    truth_points: int = 5000,
    progress: bool = False,
) -> Path:
    """Render a full-body sequence and write a session folder; returns its path.

    motion_name: ``walking`` or ``pitch`` (:mod:`.body_motion`); rig: a thesis rig (default: the motion's:
    walking-pair / baseball-triplet); frames: default the thesis's 55 / 71; scale: image size factor;
    seed: textures, noise, truth points; truth_points: how many material points the track truth follows.
    With the interlaced ``walking-pair`` frame f's odd field is exposed at t = f and its even field at
    t = f + ½ (frames); every truth refers to t = f.
    """
    m, rig, frames, scale, seed, truth_points = _check_args(motion_name, rig, frames, scale, seed, truth_points)
    settings = settings or BodyRenderSettings()
    if not isinstance(settings, BodyRenderSettings):
        raise InputError(f"settings must be BodyRenderSettings, got {type(settings).__name__}")
    if not settings.quantize:
        raise InputError("BodyRenderSettings.quantize must be True for a session (8-bit PNG images)")
    body = body or HumanBody()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and (out / "images").exists() and any((out / "images").iterdir()):
        raise InputError(f"{out}: already holds a session (images/); choose an empty folder")
    interlaced = rig in INTERLACED_RIGS
    cams = rigs.rig(rig, scale=scale)
    room = Room(floor_z_mm=m.floor_z_mm, seed=seed)
    truth = out / "truth"
    for cam in cams:
        (out / "images" / cam.name).mkdir(parents=True, exist_ok=True)
        (truth / cam.name).mkdir(parents=True, exist_ok=True)
        if interlaced:
            (out / "interlaced" / "images" / cam.name).mkdir(parents=True, exist_ok=True)
    meta = {
        "synthetic": True,
        "subject": "body",
        "motion": m.name,
        "rig": rig,
        "seed": seed,
        "scale": scale,
        "frame_rate_hz": m.frame_rate_hz,
    }
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*shear.*")
        write_calibration(out / "calibration.toml", cams, metadata={**meta, **({"field": "odd"} if interlaced else {})})
        if interlaced:
            write_calibration(
                out / "interlaced" / "calibration.toml",
                [frame_camera(c) for c in cams],
                metadata={**meta, "interlaced": True},
            )
    _write_text(truth / "body.json", json.dumps(body.to_dict(), indent=1))
    _write_text(
        truth / "settings.json",
        json.dumps(_settings_json(meta, settings, room, frames, cams, interlaced, truth_points), indent=1),
    )

    poses = [motion_pose(body, m.name, f) for f in range(frames)]
    mat_pts, parts = sample_material_points(body, poses, truth_points, seed)
    _write_points_csv(truth / "points.csv", body, mat_pts, parts)

    rng_frames = range(frames)
    if progress:
        from dapuzzo_nb.progress import progress as _progress

        rng_frames = _progress(rng_frames, total=frames, desc="rendering frames")
    joint_rows, track_parts = [], []
    for f in rng_frames:
        pose = poses[f]
        if interlaced:
            views = []
            for k, cam in enumerate(cams):
                full, odd, tr, _ = render_interlaced(
                    frame_camera(cam), pose, motion_pose(body, m.name, f + 0.5), settings, room, seed, f, k
                )
                _save_png(out / "interlaced" / "images" / cam.name / f"{f:06d}.png", full)
                views.append((odd, tr))
        else:
            views = render_body(cams, pose, settings, room, seed, f)
        for cam, (img, tr) in zip(cams, views):
            _save_png(out / "images" / cam.name / f"{f:06d}.png", img)
            _save_pixel_truth(truth / cam.name / f"{f:06d}.npz", tr, cam)
        for name, p in pose.joint_positions().items():
            joint_rows.append(f"{f},{f / m.frame_rate_hz:.6f},{name},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}")
        _write_text(truth / "joints.csv", "frame,time_s,joint,X,Y,Z\n" + "\n".join(joint_rows) + "\n")
        track_parts.append(_track_frame(f, point_truth(pose, mat_pts, parts, cams, room), parts, cams))
        _write_tracks(truth / TRACKS_FILE, track_parts, meta)
    return out


def _settings_json(meta, settings, room, frames, cams, interlaced, truth_points) -> dict:
    return {
        **meta,
        "frames": frames,
        "cameras": [c.name for c in cams],
        "interlaced": interlaced,
        "field_times": "odd field (images/) at t = f, even field at t = f + 0.5 frames" if interlaced else None,
        "render_settings": settings.to_dict(),
        "room": room.to_dict(),
        "truth_points": truth_points,
        "labels": {"0": "nothing", "1": "wall", "2": "floor", f"{LABEL_BODY}+i": "body part i (truth/body.json parts)"},
        "materials": list(MATERIALS),
        "files": {
            "pixels": "truth/<camera>/<frame:06d>.npz: label (h, w) uint8, blend (h, w) bool, body_index (n,) int32 "
            "flat pixel indices on the body, body_range_mm (n,) float32 distance from the projection centre along "
            "the pixel's ray, body_material_mm (n, 3) float32, body_normal (n, 3) float16 (read with read_body_truth)",
            "joints": "truth/joints.csv: frame, time_s, joint, X, Y, Z [mm] (world)",
            "points": "truth/points.csv: point_id, part, part_name, material, x_mm, y_mm, z_mm (rest frame)",
            "tracks": "truth/tracks.parquet: point_id, frame, X, Y, Z [mm] (float64), part, on_surface, and per "
            "camera u_<cam>, v_<cam> [px], cos_<cam> (float32), visible_<cam>",
        },
    }


def _write_points_csv(path: Path, body: HumanBody, mat_pts, parts) -> None:
    names = body.part_names
    lines = ["point_id,part,part_name,material,x_mm,y_mm,z_mm"]
    for i, (p, k) in enumerate(zip(mat_pts, parts)):
        part = body.parts[k]
        s = (p - np.asarray(part.split_point_mm)) @ np.asarray(part.split_normal) / np.linalg.norm(part.split_normal)
        mat = MATERIALS[part.materials[0] if s < 0 else part.materials[1]]
        lines.append(f"{i},{k},{names[k]},{mat},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f}")
    _write_text(path, "\n".join(lines) + "\n")


def _track_frame(frame: int, pt: dict, parts, cams) -> dict:
    n = len(parts)
    cols = {
        "point_id": np.arange(n, dtype=np.int64),
        "frame": np.full(n, frame, dtype=np.int64),
        "X": pt["X"][:, 0],
        "Y": pt["X"][:, 1],
        "Z": pt["X"][:, 2],
        "part": parts.astype(np.int64),
        "on_surface": pt["on_surface"],
    }
    for cam in cams:
        c = pt["cameras"][cam.name]
        cols[f"u_{cam.name}"] = c["uv"][:, 0].astype(np.float32)
        cols[f"v_{cam.name}"] = c["uv"][:, 1].astype(np.float32)
        cols[f"cos_{cam.name}"] = c["cos"].astype(np.float32)
        cols[f"visible_{cam.name}"] = c["visible"]
    return cols


def _write_tracks(path: Path, frames: list, meta: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
    table = pa.table(cols).replace_schema_metadata({b"dapuzzo_nb": json.dumps({**meta, "units": "mm"}).encode()})
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


# --- readers ---------------------------------------------------------------------------------------


def read_body_truth(session_dir, camera: str, frame: int = 0) -> dict:
    """Per-pixel truth of one camera and frame written by :func:`write_body_session`.

    Returns {"label" (h, w) uint8, "body", "blend" (h, w) bool, "xyz_mm" (h, w, 3) float64 (body and background:
    the wall / floor point is recomputed from the calibration and the room), "material_mm", "normal"
    (h, w, 3) float64, NaN off the body}.
    """
    from dapuzzo_nb.camera import read_calibration

    s = Path(session_dir)
    p = s / "truth" / camera / f"{int(frame):06d}.npz"
    if not p.exists():
        raise InputError(f"{p}: missing ground truth file")
    try:
        z = np.load(p)
        label, blend, idx = z["label"], z["blend"], z["body_index"]
        rng_mm, bm, bn = z["body_range_mm"], z["body_material_mm"], z["body_normal"]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{p}: not a body truth file ({exc})") from None
    cams = {c.name: c for c in read_calibration(s / "calibration.toml")}
    if camera not in cams:
        raise InputError(f"{s / 'calibration.toml'}: no camera {camera!r}")
    cam = cams[camera]
    h, w = label.shape
    out = {"label": label, "blend": blend, "body": label >= LABEL_BODY}
    vv, uu = np.divmod(idx.astype(np.int64), w)
    ray = cam.rays(np.column_stack([uu, vv]).astype(float), tol_px=1e-9) if len(idx) else np.zeros((0, 3))
    bx = cam.projection_centre_mm + rng_mm.astype(np.float64)[:, None] * ray
    for key, vals in (("xyz_mm", bx), ("material_mm", bm), ("normal", bn)):
        a = np.full((h * w, 3), np.nan)
        a[idx] = vals
        out[key] = a.reshape(h, w, 3)
    room = json.loads((s / "truth" / "settings.json").read_text())["room"]
    _background_xyz(cam, out["xyz_mm"], label, room)
    return out


def _background_xyz(cam: Camera, xyz, label, room) -> None:
    for lab, axis, value in ((1, 1, room["wall_y_mm"]), (2, 2, room["floor_z_mm"])):
        vv, uu = np.nonzero(label == lab)
        if not len(vv):
            continue
        d = cam.rays(np.column_stack([uu, vv]).astype(float))
        c = cam.projection_centre_mm
        t = (value - c[axis]) / d[:, axis]
        xyz[vv, uu] = c + t[:, None] * d


def read_tracks(session_dir):
    """``truth/tracks.parquet`` as a pandas DataFrame (one row per material point and frame)."""
    import pandas as pd

    p = Path(session_dir) / "truth" / TRACKS_FILE
    if not p.exists():
        raise InputError(f"{p}: missing track truth")
    return pd.read_parquet(p)


def read_joints(session_dir):
    """``truth/joints.csv`` as a pandas DataFrame (frame, time_s, joint, X, Y, Z)."""
    import pandas as pd

    p = Path(session_dir) / "truth" / "joints.csv"
    if not p.exists():
        raise InputError(f"{p}: missing joint truth")
    return pd.read_csv(p)
