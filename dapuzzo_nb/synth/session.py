"""Write a synthetic measurement session of the dummy head (layout: docs/synth.md, docs/formats.md).

``calibration.toml`` (the rig's true cameras), ``images/<camera>/<frame:06d>.png`` (8-bit grey),
``reference/cmm_profiles.csv`` (the simulated CMM reference of thesis 6.1 in its own frame) and the
ground truth under ``truth/``. Frame 0 is the rest head (identity pose, mouth closed), the one the
CMM measured; frames 1… follow one of the motions of :mod:`dapuzzo_nb.synth.head_motion`.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.camera import write_calibration
from dapuzzo_nb.errors import InputError

from . import rigs
from .cmm import cmm_profiles
from .head import DummyHead
from .head_motion import MOTIONS, frame_motion, head_at
from .render import RENDER_VERSION, RenderSettings, render_views, slide_pattern


def _save_png(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img):
        raise InputError(f"could not write image {path}")


def write_dummy_head_session(
    out_dir,
    rig: str = "validation-triplet",
    seed: int = 0,
    projection: bool = True,
    scale: float = 1.0,
    settings: RenderSettings | None = None,
    frames: int = 1,
    head: DummyHead | None = None,
    progress: bool = False,
    motion: str = "nod",
) -> Path:
    """Render the dummy head with a thesis rig and write a session folder; returns its path.

    rig: one of :data:`dapuzzo_nb.synth.rigs.RIG_NAMES`. seed: slide pattern, skin texture, noise
    and CMM. projection: random-pattern slide projector (thesis 5.4 / 6.1) or room light only.
    scale: image size factor (0.5 → 320×240). frames: number of frames; motion: one of
    :data:`~dapuzzo_nb.synth.head_motion.MOTIONS` ("nod", "expression", "turn"). head: the rest head (default
    :class:`DummyHead`). For tracking sequences use ``projection=False`` with a skin texture strong enough to
    match (:func:`dapuzzo_nb.synth.render.tracking_skin`): a projected pattern does not move with the skin.
    """
    if rig not in rigs.RIG_NAMES:
        raise InputError(f"unknown rig {rig!r}; known rigs: {', '.join(rigs.RIG_NAMES)}")
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise InputError(f"scale must be a number, got {scale!r}") from None
    if not (math.isfinite(scale) and 0.05 <= scale <= 4.0):
        raise InputError(f"scale must be in [0.05, 4], got {scale}")
    if int(frames) != frames or frames < 1 or frames > 10000:
        raise InputError(f"frames must be an integer in 1..10000, got {frames!r}")
    if motion not in MOTIONS:
        raise InputError(f"motion {motion!r}: use one of {', '.join(MOTIONS)}")
    if int(seed) != seed or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    frames, seed = int(frames), int(seed)
    settings = settings or RenderSettings()
    if not settings.quantize:
        raise InputError("RenderSettings.quantize must be True for a session (8-bit PNG images)")
    head = head or DummyHead()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and (out / "images").exists() and any((out / "images").iterdir()):
        raise InputError(f"{out}: already holds a session (images/); choose an empty folder")
    cams = rigs.rig(rig, scale=scale)
    proj = rigs.projector(rig) if projection else None
    pattern = slide_pattern(proj.size, settings.pattern_sigma_px, settings.pattern_contrast, seed) if proj else None
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth"
    for cam in cams:
        (out / "images" / cam.name).mkdir(parents=True, exist_ok=True)
        (truth / cam.name).mkdir(parents=True, exist_ok=True)
    (out / "reference").mkdir(exist_ok=True)
    meta = {
        "synthetic": True,
        "rig": rig,
        "seed": seed,
        "scale": scale,
        "projection": bool(projection),
        "motion": motion,
    }
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*shear.*")
        write_calibration(out / "calibration.toml", cams, metadata=meta)
        if proj is not None:
            write_calibration(truth / "projector.toml", [proj], metadata={"synthetic": True})
    if pattern is not None:
        _save_png(truth / "slide.png", np.clip(np.rint(pattern * 255), 0, 255).astype(np.uint8))

    # CMM reference of the rest head (frame 0)
    ref, ids, T, true_pts = cmm_profiles(head.rest(), seed=seed, return_true_points=True)
    _write_csv(out / "reference" / "cmm_profiles.csv", ids, ref)
    _write_csv(truth / "cmm_profiles_object.csv", ids, true_pts)
    (truth / "cmm_transform.json").write_text(
        json.dumps(
            {
                "reference_from_object": T.tolist(),
                "description": "X_ref = R X_object + t as a 4x4 matrix; reference/cmm_profiles.csv is in the "
                "reference frame",
                "noise_mm": 0.005,
                "n_profiles": 37,
                "n_points": int(len(ids)),
            },
            indent=1,
        )
    )
    (truth / "head.json").write_text(head.rest().to_json())
    (truth / "settings.json").write_text(
        json.dumps(
            {
                "render_settings": settings.to_dict(),
                "render_version": RENDER_VERSION,
                **meta,
                "frames": frames,
                "cameras": [c.name for c in cams],
                "files": {
                    "xyz": "truth/<camera>/xyz_<frame>.npy float32 (h, w, 3) mm, NaN off the head",
                    "depth": "truth/<camera>/depth_<frame>.npy float32 (h, w) mm along the optical axis, NaN "
                    "off the head",
                    "hit": "truth/<camera>/hit_<frame>.png 255 where the pixel centre's ray hits the head",
                    "visible": "truth/<camera>/visible_<frame>.png 255 where hit and lit",
                    "material": "truth/<camera>/material_<frame>.npy float32 (h, w, 3) rest-head point "
                    "(tracking truth)",
                },
            },
            indent=1,
        )
    )

    motions = []
    rng_frames = range(frames)
    if progress:
        from dapuzzo_nb.progress import progress as _progress

        rng_frames = _progress(rng_frames, total=frames, desc="rendering frames")
    for f in rng_frames:
        m = frame_motion(f, frames, motion) if frames > 1 else frame_motion(0, 1, motion)
        hf = head_at(head.rest(), m)
        motions.append(
            {
                "frame": f,
                "rotation": np.asarray(m["rotation"]).tolist(),
                "translation_mm": np.asarray(m["translation_mm"]).tolist(),
                "mouth_open": m["mouth_open"],
                "cheeks": m["cheeks"],
                "brows": m["brows"],
            }
        )
        views = render_views(cams, hf, settings, projector=proj, seed=seed, pattern=pattern, frame=f, rest=head.rest())
        for cam, (img, tr) in zip(cams, views):
            _save_png(out / "images" / cam.name / f"{f:06d}.png", img)
            d = truth / cam.name
            np.save(d / f"xyz_{f:06d}.npy", tr["xyz_mm"].astype(np.float32))
            np.save(d / f"depth_{f:06d}.npy", tr["depth_mm"].astype(np.float32))
            np.save(d / f"material_{f:06d}.npy", tr["material_mm"].astype(np.float32))
            _save_png(d / f"hit_{f:06d}.png", tr["hit"].astype(np.uint8) * 255)
            _save_png(d / f"visible_{f:06d}.png", tr["visible"].astype(np.uint8) * 255)
        # written after every frame: a stopped run keeps the frames done so far, described
        (truth / "frames.json").write_text(
            json.dumps(
                {
                    "description": "per frame: object point = rotation @ p_head + translation_mm; mouth_open, "
                    "cheeks, brows 0..1 (synth.head_motion.head_at)",
                    "frames": motions,
                },
                indent=1,
            )
        )
    return out


def _write_csv(path: Path, ids, pts) -> None:
    lines = ["profile,x_mm,y_mm,z_mm"]
    lines += [f"{int(i)},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}" for i, p in zip(ids, pts)]
    path.write_text("\n".join(lines) + "\n")


def read_truth(session_dir, camera: str, frame: int = 0) -> dict:
    """Ground truth of one camera and frame written by :func:`write_dummy_head_session`.

    Returns {"xyz_mm", "depth_mm" (float32 arrays), "hit", "visible" (bool), "material_mm"}.
    """
    d = Path(session_dir) / "truth" / camera
    if not d.is_dir():
        raise InputError(f"{d}: no ground truth for camera {camera!r}")
    out = {}
    for key, name in (("xyz_mm", "xyz"), ("depth_mm", "depth"), ("material_mm", "material")):
        p = d / f"{name}_{frame:06d}.npy"
        if not p.exists():
            raise InputError(f"{p}: missing ground truth file")
        out[key] = np.load(p)
    for key in ("hit", "visible"):
        p = d / f"{key}_{frame:06d}.png"
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"{p}: missing or unreadable ground truth mask")
        out[key] = img > 127
    return out


def read_cmm_reference(session_dir) -> tuple[np.ndarray, np.ndarray]:
    """``reference/cmm_profiles.csv`` → (points (n, 3) [mm, reference frame], profile ids (n,))."""
    p = Path(session_dir) / "reference" / "cmm_profiles.csv"
    if not p.exists():
        raise InputError(f"{p}: missing CMM reference")
    try:
        data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{p}: not a profile,x_mm,y_mm,z_mm table ({exc})") from None
    if data.shape[1] != 4 or not np.isfinite(data).all():
        raise InputError(f"{p}: expected 4 finite columns profile,x_mm,y_mm,z_mm")
    return data[:, 1:4], data[:, 0].astype(np.int64)
