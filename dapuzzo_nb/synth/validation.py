"""The validation scene of thesis chapter 6 on the synthetic dummy head (lengths in mm).

- :func:`truth_clouds` — stand-ins for the measured clouds before the dense matcher is wired in:
  exact head surface points on a regular grid seen from the cameras (like matching every k-th
  pixel of the template image) plus Gaussian noise, Helmert σ = ``noise_mm`` (eq. 6.1); clearly
  *not* measurements;
- :func:`cmm_reference` — CMM-like profiles on a half side of the head (fig. 6.4: 2448 points in 37
  profiles, 5 µm), from :func:`dapuzzo_nb.synth.cmm.cmm_profiles` where that exists, else meridian
  profiles made here, given in the CMM's own frame with the transform to the object frame.
"""

from __future__ import annotations

import math

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.cmm import cmm_profiles


def _view_basis(view_dir):
    v = np.asarray(view_dir, dtype=float)
    v = v / np.linalg.norm(v)
    up = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(up, v)
    a /= np.linalg.norm(a)
    return v, a, np.cross(v, a)


def truth_cloud(
    head,
    spacing_mm: float,
    *,
    noise_mm: float = 0.2,
    view_dir=(0.0, -1.0, 0.0),
    max_incidence_deg: float = 70.0,
    extent_mm=(150.0, 200.0),
    seed: int = 0,
):
    """Head surface points on a regular grid of parallel rays (spacing [mm]) cast against
    ``view_dir`` (from the cameras' side; the head's face looks towards −Y), keeping surface parts
    seen at less than ``max_incidence_deg``, plus isotropic noise of Helmert σ = ``noise_mm``
    (per axis σ/√3). Returns (xyz (n, 3), sigma (n,), truth (n, 3) noise-free)."""
    if not spacing_mm > 0:
        raise InputError(f"spacing_mm must be > 0, got {spacing_mm}")
    if noise_mm < 0:
        raise InputError(f"noise_mm must be >= 0, got {noise_mm}")
    v, a, b = _view_basis(view_dir)
    c = head.centre_object_mm
    us = np.arange(-extent_mm[0] / 2, extent_mm[0] / 2 + 1e-9, spacing_mm)
    ws = np.arange(-extent_mm[1] / 2, extent_mm[1] / 2 + 1e-9, spacing_mm)
    U, W = np.meshgrid(us, ws)
    far = 3.0 * head.bounding_radius_mm
    orig = c + far * v + U.reshape(-1, 1) * a + W.reshape(-1, 1) * b
    dirs = np.repeat(-v[None, :], len(orig), axis=0)
    t, hit = head.intersect(orig, dirs)
    pts = orig[hit] + t[hit, None] * dirs[hit]
    nrm = head.normals(pts)
    keep = nrm @ v > math.cos(math.radians(max_incidence_deg))
    truth = pts[keep]
    rng = np.random.default_rng(seed)
    xyz = truth + rng.normal(0.0, noise_mm / math.sqrt(3.0), truth.shape) if noise_mm > 0 else truth.copy()
    return xyz, np.full(len(xyz), float(noise_mm)), truth


def truth_clouds(
    head, steps=(1, 2, 3, 4, 6, 8), *, pixel_spacing_mm: float = 0.5, noise_mm: float = 0.2, seed: int = 0, **kw
) -> dict:
    """:func:`truth_cloud` for each matching step (1, 2, … pixels at ``pixel_spacing_mm`` per pixel,
    the thesis: ≈ 0.5 mm): ``{"1 pixel": (xyz, sigma, truth), "2 pixels": …}``."""
    out = {}
    for i, s in enumerate(steps):
        name = f"{s} pixel" if s == 1 else f"{s} pixels"
        out[name] = truth_cloud(head, s * pixel_spacing_mm, noise_mm=noise_mm, seed=seed + i, **kw)
    return out


def cmm_reference(head, *, n_profiles: int = 37, n_points: int = 2448, noise_mm: float = 0.005, seed: int = 0):
    """CMM profiles on the head in the CMM's frame (:func:`dapuzzo_nb.synth.cmm.cmm_profiles`): (points (n, 3),
    profile ids (n,), T (4×4) CMM → object)."""
    pts, ids, T_obj_to_ref = cmm_profiles(head, n_profiles=n_profiles, n_points=n_points, noise_mm=noise_mm, seed=seed)
    return np.asarray(pts, float), np.asarray(ids), np.linalg.inv(np.asarray(T_obj_to_ref, float))


def truth_accuracy(cloud, head) -> dict:
    """Accuracy of a cloud against the analytic surface of the synthetic head: the one definition used by the
    notebooks, the batch and the benchmarks.

    d: signed distance of each point to the surface [mm] (the radial implicit distance for points so far off
    that the closest-point search does not converge: gross blunders); σ_n = √(nᵀ Σ n) the point's standard
    deviation along the true surface normal n; for honest σ, median(|d| / σ_n) ≈ 0.674. Blunders: |d| > 1 mm.
    """
    xyz = cloud.xyz
    foot, d, far = head._closest(xyz)
    far = np.asarray(far, bool)
    if far.any():
        d = np.where(far, head.implicit_value(xyz), d)
    row = {
        "points": len(xyz),
        "mean |d| [mm]": float(np.mean(np.abs(d))),
        "median |d| [mm]": float(np.median(np.abs(d))),
        "rms d [mm]": float(np.sqrt(np.mean(d**2))),
        "blunders |d|>1mm [%]": float(100.0 * np.mean(np.abs(d) > 1.0)),
        "mean |d| without blunders [mm]": float(np.mean(np.abs(d[np.abs(d) <= 1.0]))),
    }
    if cloud.cov is not None:
        near = ~far
        n = head.normals(foot[near])
        sn = np.sqrt(np.einsum("ni,nij,nj->n", n, cloud.cov[near], n))
        ok = sn > 0
        row["median |d|/σ_n"] = float(np.median(np.abs(d[near][ok]) / sn[ok]))
        row["mean σ_n [mm]"] = float(np.mean(sn[ok]))
    return row
