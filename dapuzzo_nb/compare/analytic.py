"""Analytic surfaces with exact ground truth for checking the comparison (lengths in mm).

- :func:`sphere_cap` — Fibonacci-sampled cap of a sphere (exact signed distance r − |p − c|
  in the "measured minus reference" sign of :mod:`dapuzzo_nb.compare.distances`);
- :func:`wavy_height_field` — z = A sin(2πx/λx) cos(2πy/λy) sampled on a jittered grid, and
  :func:`offset_along_normal`, which makes reference points with a known foot and distance;
- :func:`bumpy_ellipsoid` — an asymmetric star-shaped surface (ellipsoid + an off-centre "nose"),
  no symmetry, so that a rigid alignment is unique;
- :func:`random_rigid_transform` — a 4×4 transform of known angle and translation.
"""

from __future__ import annotations

import math

import numpy as np

# smallest curvature radius of bumpy_ellipsoid with the default shape: ≈ 14 mm (finite differences
# along θ-lines across the bump); this lower bound is used for the facet error in tests
BUMPY_MIN_RADIUS_MM = 10.0


def sphere_cap(radius_mm: float, half_angle_rad: float, spacing_mm: float) -> np.ndarray:
    """Points on the cap z > r cos(half_angle) of the sphere |p| = r, about ``spacing_mm`` apart."""
    area = 2.0 * math.pi * radius_mm**2 * (1.0 - math.cos(half_angle_rad))
    n = max(10, int(area / spacing_mm**2))
    i = np.arange(n) + 0.5
    z = 1.0 - i / n * (1.0 - math.cos(half_angle_rad))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return radius_mm * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def wavy_height(x, y, amplitude_mm=2.0, wavelength_mm=(40.0, 55.0)):
    """Height z [mm] and gradient (dz/dx, dz/dy) of the wavy field at (x, y)."""
    kx, ky = 2 * math.pi / wavelength_mm[0], 2 * math.pi / wavelength_mm[1]
    z = amplitude_mm * np.sin(kx * x) * np.cos(ky * y)
    gx = amplitude_mm * kx * np.cos(kx * x) * np.cos(ky * y)
    gy = -amplitude_mm * ky * np.sin(kx * x) * np.sin(ky * y)
    return z, gx, gy


def wavy_height_field(size_mm=(60.0, 50.0), spacing_mm=0.5, jitter=0.25, seed=0, **wave) -> np.ndarray:
    """Jittered grid samples of :func:`wavy_height` over [0, sx] × [0, sy] (jitter in spacings)."""
    rng = np.random.default_rng(seed)
    xs = np.arange(0.0, size_mm[0] + 1e-9, spacing_mm)
    ys = np.arange(0.0, size_mm[1] + 1e-9, spacing_mm)
    X, Y = np.meshgrid(xs, ys)
    x = X.ravel() + rng.uniform(-jitter, jitter, X.size) * spacing_mm
    y = Y.ravel() + rng.uniform(-jitter, jitter, X.size) * spacing_mm
    z, _, _ = wavy_height(x, y, **wave)
    return np.column_stack([x, y, z])


def wavy_normals(x, y, **wave) -> np.ndarray:
    """Unit upward normals (+z side) of the wavy field at (x, y)."""
    _, gx, gy = wavy_height(x, y, **wave)
    n = np.column_stack([-gx, -gy, np.ones_like(gx)])
    return n / np.linalg.norm(n, axis=1)[:, None]


def offset_along_normal(foot_mm, normals, offsets_mm) -> np.ndarray:
    """Reference points foot + t·n: for |t| below the local curvature radius the foot is the exact
    closest surface point and the "measured minus reference" signed distance is −t."""
    return np.asarray(foot_mm) + np.asarray(offsets_mm)[:, None] * np.asarray(normals)


def bumpy_ellipsoid(theta, phi, semi_axes_mm=(40.0, 55.0, 70.0), bump_mm=8.0) -> np.ndarray:
    """Points r(u)·u of an ellipsoid with an off-centre anisotropic Gaussian bump (a "nose" towards
    θ = 0.5, φ = 0.7; widths 0.16 and 0.25 rad): smooth, no symmetry. θ from +z, φ azimuth."""
    a, b, c = semi_axes_mm
    u = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    r = 1.0 / np.sqrt((u[:, 0] / a) ** 2 + (u[:, 1] / b) ** 2 + (u[:, 2] / c) ** 2)
    t0, p0 = 0.5, 0.7
    u0 = np.array([math.sin(t0) * math.cos(p0), math.sin(t0) * math.sin(p0), math.cos(t0)])
    e1 = np.array([math.cos(t0) * math.cos(p0), math.cos(t0) * math.sin(p0), -math.sin(t0)])
    e2 = np.cross(u0, e1)
    g = np.exp(-0.5 * ((u @ e1) / 0.16) ** 2 - 0.5 * ((u @ e2) / 0.25) ** 2) * (u @ u0 > 0)
    return u * (r + bump_mm * g)[:, None]


def bumpy_ellipsoid_cloud(
    n: int, max_theta_rad: float = 1.2, seed: int = 0, jitter: float = 0.3, **shape
) -> np.ndarray:
    """About n points on the cap θ < max_theta of :func:`bumpy_ellipsoid`: a Fibonacci spiral of
    directions (quasi-regular like a matching grid) jittered by ``jitter`` spacings (random ``seed``)."""
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    cz = 1.0 - i / n * (1.0 - math.cos(max_theta_rad))
    ph = i * math.pi * (3.0 - math.sqrt(5.0))
    step = math.sqrt(2.0 * math.pi * (1.0 - math.cos(max_theta_rad)) / n)  # angular spacing [rad]
    th = np.arccos(cz) + rng.uniform(-jitter, jitter, n) * step
    ph = ph + rng.uniform(-jitter, jitter, n) * step / np.maximum(np.sin(np.arccos(cz)), step)
    return bumpy_ellipsoid(np.clip(th, 0.0, max_theta_rad), ph, **shape)


def bumpy_ellipsoid_profiles(
    n_profiles: int = 20, n_points: int = 60, theta_range=(0.05, 1.1), phi_range=(0.0, math.pi), **shape
) -> tuple[np.ndarray, np.ndarray]:
    """CMM-like profiles (constant φ) on :func:`bumpy_ellipsoid`: points (n, 3) and profile ids (n,)."""
    th = np.linspace(*theta_range, n_points)
    ph = np.linspace(*phi_range, n_profiles)
    TH, PH = np.meshgrid(th, ph)
    ids = np.repeat(np.arange(n_profiles), n_points)
    return bumpy_ellipsoid(TH.ravel(), PH.ravel(), **shape), ids


def random_rigid_transform(angle_deg: float, translation_mm, seed: int = 0) -> np.ndarray:
    """4×4 rigid transform: rotation of ``angle_deg`` about a random axis, then ``translation_mm``."""
    rng = np.random.default_rng(seed)
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    th = math.radians(angle_deg)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)
    T[:3, 3] = translation_mm
    return T
