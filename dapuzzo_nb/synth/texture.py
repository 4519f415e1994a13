"""Shared pieces of the synthetic lab's renderers (dummy head: :mod:`.render`; moving body: :mod:`.body_render`).

Numba helpers: :func:`bicubic` (Keys cubic convolution of an image, used for the projector slide and
the background textures) and :func:`wave_sum` (a sum of random plane waves: the solid textures glued
to material points). Python: :func:`plane_waves` (the wave tables) and :func:`sensor_response` (grey
values from radiance: gain/offset, vignetting, optical blur, noise, 8-bit quantization).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit


@njit(cache=True, nogil=True, fastmath=False)
def cubic_weights(t):
    """Keys cubic convolution (a = −0.5) weights for the offsets −1, 0, 1, 2 of a fraction t in [0, 1)."""
    a = -0.5
    t1 = t + 1.0
    t2 = 1.0 - t
    t3 = 2.0 - t
    w0 = ((a * t1 - 5 * a) * t1 + 8 * a) * t1 - 4 * a
    w1 = ((a + 2) * t - (a + 3)) * t * t + 1
    w2 = ((a + 2) * t2 - (a + 3)) * t2 * t2 + 1
    w3 = ((a * t3 - 5 * a) * t3 + 8 * a) * t3 - 4 * a
    return w0, w1, w2, w3


@njit(cache=True, nogil=True, fastmath=False)
def bicubic(img, u, v):
    """Bicubic (Keys) value at pixel (u, v), integers are pixel centres; nan within 1 px of the border."""
    h, w = img.shape
    if not (u >= 1.0 and v >= 1.0 and u < w - 2.0 and v < h - 2.0):
        return np.nan
    j = int(np.floor(u))
    i = int(np.floor(v))
    wx0, wx1, wx2, wx3 = cubic_weights(u - j)
    wy0, wy1, wy2, wy3 = cubic_weights(v - i)
    s = 0.0
    for di in range(4):
        wy = wy0 if di == 0 else (wy1 if di == 1 else (wy2 if di == 2 else wy3))
        row = i - 1 + di
        s += wy * (wx0 * img[row, j - 1] + wx1 * img[row, j] + wx2 * img[row, j + 1] + wx3 * img[row, j + 2])
    return s


@njit(cache=True, nogil=True, fastmath=False)
def wave_sum(waves, x, y, z):
    """Σ_k a_k cos(k_k · (x, y, z) + φ_k) for the rows (kx, ky, kz [rad/mm], φ [rad], a) of ``waves``."""
    s = 0.0
    for k in range(waves.shape[0]):
        s += waves[k, 4] * np.cos(waves[k, 0] * x + waves[k, 1] * y + waves[k, 2] * z + waves[k, 3])
    return s


def plane_waves(rng, m: int, wavelength_mm, axis=None, spread: float = 1.0) -> np.ndarray:
    """(m, 5) plane waves (kx, ky, kz [rad/mm], phase [rad], amplitude) whose sum has unit std.

    Wavelengths log-uniform in ``wavelength_mm`` = (min, max). Directions uniform on the sphere, or, with
    ``axis``, perpendicular to it up to ``spread`` (0: exactly perpendicular → stripes along the axis;
    1: isotropic), so that zero lines of the sum run mostly along ``axis``.
    """
    d = rng.standard_normal((m, 3))
    if axis is not None:
        a = np.asarray(axis, float)
        a = a / np.linalg.norm(a)
        d -= (1.0 - float(spread)) * np.outer(d @ a, a)
    d /= np.linalg.norm(d, axis=1)[:, None]
    lo, hi = wavelength_mm
    lam = np.exp(rng.uniform(np.log(lo), np.log(hi), m))
    out = np.empty((m, 5))
    out[:, :3] = d * (2 * np.pi / lam)[:, None]
    out[:, 3] = rng.uniform(0, 2 * np.pi, m)
    out[:, 4] = np.sqrt(2.0 / m)
    return out


def sensor_response(
    radiance,
    rng,
    *,
    gain_grey: float,
    offset_grey: float,
    blur_sigma_px=0.0,
    noise_sigma_grey: float = 0.0,
    quantize: bool = True,
    vignetting=None,
    shot_noise_grey: float = 0.0,
):
    """Radiance (h, w) → (image, clean grey) as a camera records it.

    grey = offset + gain · radiance · vignetting (optional (h, w) factor), Gaussian optical blur
    ``blur_sigma_px`` (a number or (σ_u, σ_v) [px]), then noise of std √(noise_sigma_grey² +
    shot_noise_grey · max(grey − offset, 0)) (read noise and photon noise) and, with ``quantize``, rounding
    and clipping to uint8 (else float32). Returns (image, clean grey before the noise, float64).
    """
    grey = radiance if vignetting is None else radiance * vignetting
    grey = offset_grey + gain_grey * grey
    sx, sy = (blur_sigma_px, blur_sigma_px) if np.ndim(blur_sigma_px) == 0 else blur_sigma_px
    if sx > 0 or sy > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), float(sx), sigmaY=float(sy), borderType=cv2.BORDER_REFLECT)
    if shot_noise_grey > 0:
        sigma = np.sqrt(noise_sigma_grey**2 + shot_noise_grey * np.maximum(grey - offset_grey, 0.0))
        noisy = grey + sigma * rng.standard_normal(grey.shape)
    elif noise_sigma_grey > 0:
        noisy = grey + rng.normal(0.0, noise_sigma_grey, grey.shape)
    else:
        noisy = grey
    img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8) if quantize else noisy.astype(np.float32)
    return img, grey


# --- gradient noise (Perlin 2002, "improved noise"): the natural solid textures of the body and its clothes


def permutation(rng) -> np.ndarray:
    """A random permutation of 0…255, repeated twice (int64 (512,)), for :func:`gradient_noise`."""
    p = rng.permutation(256).astype(np.int64)
    return np.concatenate([p, p])


@njit(cache=True, nogil=True, fastmath=False)
def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@njit(cache=True, nogil=True, fastmath=False)
def _grad(h, x, y, z):
    h = h & 15
    u = x if h < 8 else y
    v = y if h < 4 else (x if (h == 12 or h == 14) else z)
    return (u if (h & 1) == 0 else -u) + (v if (h & 2) == 0 else -v)


@njit(cache=True, nogil=True, fastmath=False)
def gradient_noise(perm, x, y, z):
    """Perlin's improved gradient noise at (x, y, z) [lattice units]: smooth (C²), about [−1, 1], 0 on the lattice."""
    fx = np.floor(x)
    fy = np.floor(y)
    fz = np.floor(z)
    X = int(fx) & 255
    Y = int(fy) & 255
    Z = int(fz) & 255
    x -= fx
    y -= fy
    z -= fz
    u = _fade(x)
    v = _fade(y)
    w = _fade(z)
    A = perm[X] + Y
    AA = perm[A] + Z
    AB = perm[A + 1] + Z
    B = perm[X + 1] + Y
    BA = perm[B] + Z
    BB = perm[B + 1] + Z
    x1 = x - 1.0
    y1 = y - 1.0
    z1 = z - 1.0
    l00 = _grad(perm[AA], x, y, z) + u * (_grad(perm[BA], x1, y, z) - _grad(perm[AA], x, y, z))
    l10 = _grad(perm[AB], x, y1, z) + u * (_grad(perm[BB], x1, y1, z) - _grad(perm[AB], x, y1, z))
    l01 = _grad(perm[AA + 1], x, y, z1) + u * (_grad(perm[BA + 1], x1, y, z1) - _grad(perm[AA + 1], x, y, z1))
    l11 = _grad(perm[AB + 1], x, y1, z1) + u * (_grad(perm[BB + 1], x1, y1, z1) - _grad(perm[AB + 1], x, y1, z1))
    a = l00 + v * (l10 - l00)
    b = l01 + v * (l11 - l01)
    return a + w * (b - a)


@njit(cache=True, nogil=True, fastmath=False)
def fbm(perm, x, y, z, octaves):
    """Fractal sum Σ_o 2^(−o) noise(2^o p) of ``octaves`` octaves of :func:`gradient_noise`."""
    s = 0.0
    f = 1.0
    a = 1.0
    for _ in range(octaves):
        s += a * gradient_noise(perm, f * x + 17.3 * a, f * y + 31.1 * a, f * z + 5.7 * a)
        f *= 2.0
        a *= 0.5
    return s
