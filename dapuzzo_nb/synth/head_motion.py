"""Motions of the dummy head for synthetic sequences, and where a material point is in every frame.

A motion gives, per frame, the rigid pose (head → object) and the non-rigid state of the head (mouth opening,
the amplitudes of the cheek bumps, the brows' elevation). :func:`head_at` builds that frame's
:class:`~dapuzzo_nb.synth.head.DummyHead`; :func:`material_positions` gives the object position of material
points (points of the rest head, as in the ``material_<frame>.npy`` truth) in any frame: the texture is glued
to the material points, so these are the true trajectories of tracked surface points.

Motions (``MOTIONS``):

- ``"nod"``: yaw 3° sin(2π f/12), pitch 1.5° sin(2π f/8), drift (0.8 f, 0, 0.4 f) mm, the mouth opening to 0.8
  and closing once over the sequence (the original sequence of the lab);
- ``"expression"``: a strong non-rigid motion with little pose change: the mouth opens fully, the cheeks puff
  (cheek hollows −4 → +5 mm, cheekbones +3 mm), the brows rise; yaw 2°, drift 0.3 mm/frame;
- ``"turn"``: the head turns by up to 35° to its left and nods 4°, so that a side camera loses part of the face
  (occlusion by the nose and the cheek, surface turning away), with a slow drift.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from dapuzzo_nb.errors import InputError

from .head import DummyHead

MOTIONS = ("nod", "expression", "turn")


def _rot(yaw: float, pitch: float) -> np.ndarray:
    cz, sz = math.cos(yaw), math.sin(yaw)
    cx, sx = math.cos(pitch), math.sin(pitch)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return Rz @ Rx


def frame_motion(frame: int, frames: int, motion: str = "nod") -> dict:
    """Motion of frame ``frame`` of ``frames``: {"rotation" 3×3 (head → object), "translation_mm" (3,),
    "mouth_open" 0…1, "cheeks" 0…1, "brows" 0…1}; frame 0 is the rest state."""
    if motion not in MOTIONS:
        raise InputError(f"motion {motion!r}: use one of {', '.join(MOTIONS)}")
    f = float(frame)
    n = max(int(frames), 2)
    ph = 2 * math.pi * f / n
    s = 0.5 * (1 - math.cos(ph))  # 0 → 1 → 0 over the sequence
    if motion == "nod":
        R = _rot(math.radians(3.0) * math.sin(2 * math.pi * f / 12), math.radians(1.5) * math.sin(2 * math.pi * f / 8))
        t = np.array([0.8 * f, 0.0, 0.4 * f])
        return {"rotation": R, "translation_mm": t, "mouth_open": 0.8 * s, "cheeks": 0.0, "brows": 0.0}
    if motion == "expression":
        R = _rot(math.radians(2.0) * math.sin(ph), 0.0)
        t = np.array([0.3 * f, 0.0, 0.15 * f])
        return {"rotation": R, "translation_mm": t, "mouth_open": s, "cheeks": s, "brows": s}
    # turn: monotone to 35 degrees over the sequence
    ramp = 0.5 * (1 - math.cos(math.pi * min(1.0, f / max(n - 1, 1))))
    R = _rot(math.radians(35.0) * ramp, math.radians(4.0) * math.sin(ph))
    t = np.array([0.4 * f, 0.0, 0.2 * f])
    return {"rotation": R, "translation_mm": t, "mouth_open": 0.3 * s, "cheeks": 0.0, "brows": 0.0}


def head_at(rest: DummyHead, state: dict) -> DummyHead:
    """The head of one frame: the rest head's features changed by the non-rigid state, then posed."""
    feats = []
    cheeks = float(state.get("cheeks", 0.0))
    brows = float(state.get("brows", 0.0))
    for ft in rest.features:
        if cheeks and ft.name.startswith("cheek hollow"):
            ft = replace(ft, amplitude_mm=ft.amplitude_mm + 9.0 * cheeks)
        elif cheeks and ft.name.startswith("cheekbone"):
            ft = replace(ft, amplitude_mm=ft.amplitude_mm + 3.0 * cheeks)
        elif brows and ft.name.startswith("brow"):
            ft = replace(ft, elevation_rad=ft.elevation_rad + 0.05 * brows)
        feats.append(ft)
    h = rest.replace(features=tuple(feats), mouth_open=float(state.get("mouth_open", 0.0)))
    return h.with_pose(np.asarray(state["rotation"], float), np.asarray(state["translation_mm"], float))


def material_positions(rest: DummyHead, state: dict, material_mm) -> np.ndarray:
    """Object positions (n, 3) [mm] in the frame of ``state`` of material points (n, 3) given on the rest head
    (the ``material_<frame>.npy`` truth): the surface point of that frame's head in the same head-frame
    direction from the centre, posed."""
    m = np.asarray(material_mm, float).reshape(-1, 3)
    hf = head_at(rest, state)
    d = m - np.asarray(rest.centre_mm)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    ok = np.isfinite(norm[:, 0]) & (norm[:, 0] > 0)
    out = np.full_like(m, np.nan)
    if ok.any():
        # DummyHead.surface_points works in the head frame and returns object points (posed)
        out[ok] = hf.surface_points(d[ok] / norm[ok])
    return out


__all__ = ["MOTIONS", "frame_motion", "head_at", "material_positions"]
