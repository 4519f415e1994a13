"""Simulated coordinate-measuring-machine reference of the dummy head (thesis section 6.1, fig. 6.4).

The thesis's reference: a Carl Zeiss UMC 550S measured 2448 points in 37 profiles on one half side
of the head with 5 µm accuracy, in the machine's own coordinate frame (so the comparison of section
6.3 needs an alignment first). Here: 37 vertical profiles (planes x = const on the head's right
half, x > 0, from near the mid-plane to the side), each from the chin to the forehead on the face
side, points equally spaced along the profile's arc length, the number of points per profile in
proportion to its length; Gaussian noise, then an unknown rigid transform to a "reference" frame.
"""

from __future__ import annotations

import math

import numpy as np

from dapuzzo_nb.errors import InputError

from .head import DummyHead


def _profile_points(head: DummyHead, x_mm: float, alphas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Head's outer surface in the plane x = x_mm (object frame), rays cast inward at angles α [rad]."""
    c = head.centre_object_mm
    inner = np.array([x_mm, c[1], c[2]])
    d = np.column_stack([np.zeros_like(alphas), -np.cos(alphas), np.sin(alphas)])
    origins = inner + 2.0 * head.bounding_radius_mm * d
    t, hit = head.intersect(origins, -d)
    return origins - t[:, None] * d, hit


def _rotation(axis, angle):
    a = np.asarray(axis, float)
    a /= np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def cmm_profiles(
    head: DummyHead,
    n_profiles: int = 37,
    n_points: int = 2448,
    noise_mm: float = 0.005,
    seed: int = 0,
    x_range_mm: tuple[float, float] = (1.0, 73.0),
    elevation_range_rad: tuple[float, float] = (-1.15, 1.0),
    rotation_deg: tuple[float, float] = (5.0, 15.0),
    translation_mm: tuple[float, float] = (20.0, 60.0),
    return_true_points: bool = False,
):
    """CMM reference profiles of ``head``.

    Returns ``(points_in_reference_frame (n, 3) [mm], profile_ids (n,) int, transform (4, 4))`` where
    ``transform`` maps object → reference coordinates (X_ref = R X + t, "reference ← object").
    ``x_range_mm``: profile planes x = const in the object frame; ``elevation_range_rad``: angular span
    (from below the chin to the forehead) of the profile rays around the head centre;
    ``rotation_deg`` / ``translation_mm``: range of the random rotation angle [deg] about a random axis and
    of each translation component's magnitude [mm]. ``return_true_points`` adds the noise-free points in
    the object frame as a fourth value.
    """
    if not isinstance(head, DummyHead):
        raise InputError(f"head must be a DummyHead, got {type(head).__name__}")
    n_profiles, n_points = int(n_profiles), int(n_points)
    if n_profiles < 1:
        raise InputError(f"n_profiles must be >= 1, got {n_profiles}")
    if n_points < 2 * n_profiles:
        raise InputError(f"n_points must be >= 2 per profile ({2 * n_profiles}), got {n_points}")
    if not (math.isfinite(noise_mm) and noise_mm >= 0):
        raise InputError(f"noise_mm must be a finite number >= 0, got {noise_mm}")
    x0, x1 = map(float, x_range_mm)
    if not (0 <= x0 <= x1):
        raise InputError(f"x_range_mm must satisfy 0 <= min <= max, got {x_range_mm}")
    rng = np.random.default_rng([int(seed), 0xC111])
    xs = np.linspace(x0, x1, n_profiles)
    alphas = np.linspace(*elevation_range_rad, 3001)
    curves, lengths = [], []
    for x in xs:
        p, hit = _profile_points(head, x, alphas)
        if not hit.all():
            raise InputError(f"profile plane x = {x:.1f} mm does not cut the head everywhere; narrow x_range_mm")
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        curves.append(s)
        lengths.append(s[-1])
    lengths = np.asarray(lengths)
    # points per profile ∝ length (largest remainder), at least 2 each
    share = 2 + (n_points - 2 * n_profiles) * lengths / lengths.sum()
    counts = np.floor(share).astype(int)
    rest = n_points - counts.sum()
    counts[np.argsort(share - counts)[::-1][:rest]] += 1
    pts, ids = [], []
    for k, (x, s, m) in enumerate(zip(xs, curves, counts)):
        a = np.interp(np.linspace(0.0, s[-1], m), s, alphas)  # equal arc-length steps
        p, hit = _profile_points(head, x, a)
        pts.append(p)
        ids.append(np.full(m, k, dtype=np.int64))
    true_pts = np.concatenate(pts)
    ids = np.concatenate(ids)
    noisy = true_pts + rng.normal(0.0, noise_mm, true_pts.shape) if noise_mm > 0 else true_pts.copy()
    axis = rng.standard_normal(3)
    angle = math.radians(rng.uniform(*rotation_deg))
    R = _rotation(axis, angle)
    t = rng.uniform(*translation_mm, 3) * rng.choice([-1.0, 1.0], 3)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    ref = noisy @ R.T + t
    if return_true_points:
        return ref, ids, T, true_pts
    return ref, ids, T
