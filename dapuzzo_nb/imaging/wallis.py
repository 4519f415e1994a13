"""Wallis filter: local contrast and brightness equalisation before matching (thesis 4.1; anchors.md §3).

In a square window around each pixel the local mean m_g and standard deviation s_g are forced toward
targets m_f and s_f:

    r1 = c s_f / (c s_g + (1 − c) s_f),   r0 = b m_f + (1 − b − r1) m_g,   g' = r1 g + r0

with the brightness forcing b ∈ [0, 1] and the contrast expansion c ∈ [0, 1] (Wallis 1976; Baltsavias
1991). The local statistics come from a box filter (:func:`scipy.ndimage.uniform_filter`, reflected
borders), computed on the image minus its global mean for numerical stability.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy import ndimage

from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.imaging.levels import white_level

MIN_STD = 1e-3  # local std floor [grey levels]: keeps r1 finite on flat patches when c = 1


def local_mean_std(image, window: int = 21) -> tuple[np.ndarray, np.ndarray]:
    """Local mean and (population) standard deviation [grey levels] in a ``window`` × ``window`` box."""
    g = _as_grey(image)
    _check_window(window, g.shape)
    m0 = float(g.mean())
    d = g - m0
    m = ndimage.uniform_filter(d, size=window, mode="reflect")
    m2 = ndimage.uniform_filter(d * d, size=window, mode="reflect")
    var = np.maximum(m2 - m * m, 0.0)
    return m + m0, np.sqrt(var)


def wallis_filter(
    image,
    window: int = 21,
    b: float = 1.0,
    c: float = 0.94,
    target_mean: float = 127.0,
    target_std: float = 40.0,
) -> np.ndarray:
    """Wallis-filtered image (float64, same shape, not clipped) of a grey image (uint8, uint16 or float).

    window: odd box size [px]; b: brightness forcing (1 = local mean becomes ``target_mean``);
    c: contrast expansion (1 = local std becomes ``target_std``); targets in grey levels.
    """
    g = _as_grey(image)
    _check_window(window, g.shape)
    b = float(b)
    c = float(c)
    if not 0.0 <= b <= 1.0:
        raise InputError(f"wallis_filter: b must be in [0, 1], got {b}")
    if not 0.0 <= c <= 1.0:
        raise InputError(f"wallis_filter: c must be in [0, 1], got {c}")
    if not np.isfinite(target_mean):
        raise InputError(f"wallis_filter: target_mean must be finite, got {target_mean}")
    if not (np.isfinite(target_std) and target_std > 0):
        raise InputError(f"wallis_filter: target_std must be > 0, got {target_std}")
    m_g, s_g = local_mean_std(g, window)
    s_g = np.maximum(s_g, MIN_STD)
    r1 = c * target_std / (c * s_g + (1.0 - c) * target_std)
    # g' = r1 g + r0 with r0 = b m_f + (1 − b − r1) m_g, written around m_g for stability
    return r1 * (g - m_g) + b * target_mean + (1.0 - b) * m_g


@dataclass(frozen=True)
class WallisParams:
    """The Wallis prefilter of a measurement or tracking run (thesis 7.7.3, fig. 7.19: the baseball sequence).

    window: odd box size [px] of the local statistics; b: brightness forcing; c: contrast expansion (see
    :func:`wallis_filter`). mean_fraction / std_fraction: the target local mean and standard deviation as fractions
    of the image's white level (:func:`~dapuzzo_nb.imaging.levels.white_level`; 127/255 and 40/255: 127 and 40 grey
    levels of an 8-bit image, 33 000 and 10 300 of a 16-bit one), so the same parameters mean the same on any bit
    depth. The result is clipped to [0, white level], as an 8-bit frame grabber's output would be.
    """

    window: int = 21
    b: float = 1.0
    c: float = 0.94
    mean_fraction: float = 127.0 / 255.0
    std_fraction: float = 40.0 / 255.0

    def validated(self) -> WallisParams:
        V.integer(self.window, "WallisParams.window", minimum=3, odd=True)
        V.number(self.b, "WallisParams.b", minimum=0.0, maximum=1.0, strict=False)
        V.number(self.c, "WallisParams.c", minimum=0.0, maximum=1.0, strict=False)
        V.number(self.mean_fraction, "WallisParams.mean_fraction", minimum=0.0, maximum=1.0)
        V.number(self.std_fraction, "WallisParams.std_fraction", minimum=0.0, maximum=1.0)
        return self

    def apply(self, image, name: str = "image") -> np.ndarray:
        """The filtered image (float64, the image's grey-level scale, clipped to [0, white level])."""
        white = white_level(image, name)
        out = wallis_filter(image, self.window, self.b, self.c, self.mean_fraction * white, self.std_fraction * white)
        return np.clip(out, 0.0, white)

    def to_dict(self) -> dict:
        return asdict(self)


def parse_wallis(text, name: str = "--wallis") -> WallisParams | None:
    """``"off"`` → None; ``"on"`` → the defaults; ``"window=31,c=0.8"`` → the defaults with those changed."""
    t = str(text).strip()
    if t.lower() in ("off", "none", "no"):
        return None
    if t.lower() in ("on", "", "yes", "default"):
        return WallisParams()
    fields = {f: type(getattr(WallisParams(), f)) for f in WallisParams.__dataclass_fields__}
    changes = {}
    for part in t.split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise InputError(f"{name} {t!r}: expected on, off or KEY=VALUE,... with keys {', '.join(fields)}")
        try:
            changes[key] = fields[key](value.strip())
        except ValueError:
            raise InputError(f"{name}: {key}={value.strip()!r} is not a {fields[key].__name__}") from None
    try:
        return replace(WallisParams(), **changes).validated()
    except InputError as e:
        raise InputError(f"{name} {t!r}: {e}") from None


def _as_grey(image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"wallis_filter: expected a grey image (h, w), got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise InputError(f"wallis_filter: unsupported image dtype {a.dtype}")
    g = a.astype(np.float64)
    if not np.isfinite(g).all():
        raise InputError("wallis_filter: image contains NaN or infinite values")
    return g


def _check_window(window, shape) -> None:
    if int(window) != window or window < 3 or window % 2 == 0:
        raise InputError(f"wallis_filter: window must be an odd integer >= 3, got {window}")
    if window > min(shape):
        raise InputError(f"wallis_filter: window {window} larger than the image {shape[::-1]}")
