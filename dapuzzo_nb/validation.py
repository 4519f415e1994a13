"""The one validation module: checks of points, images, cameras and option values, used by every step.

Each check returns the value in the form the kernels need (contiguous float64 arrays, Python numbers) or
raises :class:`~dapuzzo_nb.errors.InputError` naming the parameter (``name``) and what was expected. The
library names parameters as the Python API does; the CLI maps them to its flags.
"""

from __future__ import annotations

import numpy as np

from dapuzzo_nb.errors import InputError


def points(a, name: str, dim: int = 2, n: int | None = None, finite: bool = False) -> np.ndarray:
    """(n, dim) float64 C-contiguous array of points; a single point of ``dim`` values becomes (1, dim).

    ``n``: the required number of rows; ``finite``: reject NaN / inf."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr.reshape(1, dim)
    if arr.ndim != 2 or arr.shape[1] != dim:
        what = "pixels (u, v)" if dim == 2 else "points (X, Y, Z) [mm]" if dim == 3 else f"{dim}-vectors"
        raise InputError(f"{name}: expected an (n, {dim}) array of {what}, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise InputError(f"{name}: {arr.shape[0]} rows, expected {n} (one per point)")
    if finite and not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise InputError(f"{name}: row {i} holds NaN or inf")
    return np.ascontiguousarray(arr)


def image(img, name: str, min_size: int = 4, finite: bool = True) -> np.ndarray:
    """A 2-D grey image as a C-contiguous float64 array (at least ``min_size`` pixels on each side)."""
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise InputError(f"{name}: expected a 2-D grey image, got shape {arr.shape}")
    if min(arr.shape) < min_size:
        raise InputError(f"{name}: image of shape {arr.shape} is too small (at least {min_size} px a side)")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if finite and not np.isfinite(arr).all():
        raise InputError(f"{name}: contains NaN or inf grey values")
    return arr


def camera_fits_image(camera, img, name: str) -> None:
    """The camera's size (w, h) must equal the image's."""
    h, w = np.shape(img)[:2]
    if tuple(camera.size) != (w, h):
        raise InputError(f"{name}: camera {camera.name!r} has size {tuple(camera.size)} but its image is {w}x{h}")


def number(value, name: str, *, minimum=None, maximum=None, strict: bool = True, finite: bool = True) -> float:
    """A real number; ``minimum``/``maximum`` bounds (exclusive with ``strict``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: must be a number") from None
    if finite and not np.isfinite(v):
        raise InputError(f"{name} = {value!r}: must be finite")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise InputError(f"{name} = {value!r}: must be {'>' if strict else '>='} {minimum}")
    if maximum is not None and (v >= maximum if strict else v > maximum):
        raise InputError(f"{name} = {value!r}: must be {'<' if strict else '<='} {maximum}")
    return v


def positive(value, name: str) -> float:
    """A finite number > 0."""
    return number(value, name, minimum=0.0)


def integer(value, name: str, *, minimum: int | None = None, odd: bool = False) -> int:
    """An integer (given as int or integral float) >= ``minimum``; ``odd``: must be odd (patch sizes)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: must be an integer") from None
    if not np.isfinite(v) or v != int(v):
        raise InputError(f"{name} = {value!r}: must be an integer")
    i = int(v)
    if minimum is not None and i < minimum:
        raise InputError(f"{name} = {value!r}: must be an integer >= {minimum}")
    if odd and i % 2 == 0:
        raise InputError(f"{name} = {value!r}: must be odd")
    return i


def choice(value, name: str, choices) -> str:
    """One of ``choices`` (strings)."""
    if value not in choices:
        raise InputError(f"{name} = {value!r}: use one of {', '.join(map(repr, choices))}")
    return value


def points_in_image(pts, size, name: str, mask=None) -> np.ndarray:
    """Finite (n, 2) pixels inside the image of size (w, h) (and, with ``mask`` (h, w), at least one inside it)."""
    w, h = size
    tp = points(pts, name, finite=True)
    if len(tp) == 0:
        raise InputError(f"{name}: no points")
    outside = (tp[:, 0] < 0) | (tp[:, 1] < 0) | (tp[:, 0] > w - 1) | (tp[:, 1] > h - 1)
    if outside.any():
        i = int(np.nonzero(outside)[0][0])
        raise InputError(f"{name}: point {i} at {tp[i].tolist()} lies outside the image ({w}x{h})")
    if mask is not None:
        m = np.asarray(mask, bool)
        inside = m[np.rint(tp[:, 1]).astype(int), np.rint(tp[:, 0]).astype(int)]
        if not inside.any():
            raise InputError(f"{name}: none of the {len(tp)} points lies inside the ROI (region of interest)")
    return tp


__all__ = [
    "points",
    "image",
    "camera_fits_image",
    "number",
    "positive",
    "integer",
    "choice",
    "points_in_image",
]
