"""Grey-level scale of an image: its white level (bit depth) and its noise, so that thresholds given in the
grey levels of one kind of image (the thesis's: 8-bit CCD images) can be applied to others.

- :func:`white_level`: the full-scale value of the image's grey levels, from its data: 1.0 for floating-point
  images in [0, 1]; else 2^b − 1 for the smallest bit depth b ≥ 8 that holds the largest value (an 8-bit image
  → 255, 12-bit data in 16-bit containers → 4095, 16-bit → 65535). Images arrive as float64 from the session
  reader, so the container's dtype is not used.
- :func:`noise_sigma`: the standard deviation of the image noise [grey levels] by Immerkær's operator (1996,
  "Fast noise variance estimation"): the image convolved with the difference of two Laplacians
  [[1, −2, 1], [−2, 4, −2], [1, −2, 1]] (which cancels every linear and most smooth structure) has, for white
  noise of σ, the standard deviation 6σ; its median absolute value / (0.6745 · 6) estimates σ robustly
  (texture edges are the outliers). Measured: 2.2-2.5 grey on the synthetic head (rendered with σ = 2 and 8-bit
  rounding), 3.2 / 5.6 / 9.4 with σ = 2 / 5 / 10 more added.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dapuzzo_nb.errors import InputError

_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def _grey(image, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2 or min(a.shape) < 3:
        raise InputError(f"{name}: expected a 2-D grey image of at least 3 x 3 pixels, got shape {a.shape}")
    return a


def white_level(image, name: str = "image") -> float:
    """Full-scale grey value of ``image`` (see the module docstring): 1.0, 255, 1023, 4095, 65535, …"""
    a = _grey(image, name)
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
    if finite.size == 0:
        raise InputError(f"{name}: no finite grey value")
    top = float(finite.max())
    if a.dtype.kind == "f" and top <= 1.0 and not np.array_equal(finite, np.round(finite)):
        return 1.0
    bits = max(8, int(np.ceil(np.log2(max(top, 1.0) + 1.0))))
    return float(2**bits - 1)


def noise_sigma(image, name: str = "image") -> float:
    """Noise standard deviation [grey levels of the image] (Immerkær operator, median absolute value)."""
    a = _grey(image, name).astype(np.float64)
    if not np.isfinite(a).all():
        raise InputError(f"{name}: contains NaN or inf grey values")
    r = ndimage.convolve(a, _IMMERKAER, mode="reflect")[1:-1, 1:-1]
    return float(np.median(np.abs(r)) / (0.6745 * 6.0))


__all__ = ["white_level", "noise_sigma"]
