"""Appearance of the moving body and its room: clothes, skin and hair glued to material points; a static
textured wall and floor (thesis 7.7: natural texture, no projected pattern).

Body albedo at material point m (rest frame, mm) of material k:

    a(m) = base_k · Π_c (1 + term_c(s_c(m))) · Π_spots (1 + amp · exp(−½ |(m − c)/σ|²))

with s_c a fractal sum of gradient noise (:func:`dapuzzo_nb.synth.texture.fbm`, normalised to unit std)
of m / λ_c, stretched along the rest frame's z axis by ``stretch`` (elongated features: vertical folds,
hair strands) and turned by a random rotation (no lattice directions). Each component's term is one of:
``linear`` amp · s; ``patches`` amp · tanh(gain · s) (blotches of print and dirt); ``creases``
−amp · exp(−(s / width)²) (dark bands along the zero lines of s: folds). Face spots (eyes, brows, mouth)
are fixed on the rest head. ``contrast`` scales every amplitude.

Background: a wall (plane y = wall_y) and a floor (plane z = floor_z), each an albedo image of
``texel_mm`` texels (plaster blotches, posters and panels, a skirting board; floor tiles with grout), looked
up bicubically. Everything is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError

from .body import HAIR, MATERIALS, SHIRT, SHOES, SKIN, TROUSERS
from .texture import fbm, permutation

LINEAR, PATCHES, CREASES = 0, 1, 2
# component table columns: material, kind, amplitude, parameter (gain / width), 1/λ [1/mm], octaves,
# 1/stretch, normalisation, rotation (9), offset (3)
C_MAT, C_KIND, C_AMP, C_PAR, C_ILAM, C_OCT, C_ISTR, C_NORM, C_ROT, C_OFF = 0, 1, 2, 3, 4, 5, 6, 7, 8, 17
N_C = 20
# spot table: centre (3), 1/σ (3), amplitude
N_SPOT = 7

#: material → (base albedo, components (kind, wavelength [mm], octaves, amplitude, parameter, stretch along z))
MATERIAL_TEXTURES = {
    SKIN: (0.60, ((LINEAR, 6.0, 2, 0.05, 0.0, 1.0), (PATCHES, 40.0, 2, 0.05, 1.5, 1.0))),
    HAIR: (0.20, ((LINEAR, 2.0, 2, 0.25, 0.0, 4.0), (PATCHES, 25.0, 2, 0.10, 1.5, 1.0))),
    SHIRT: (
        0.55,
        (
            (PATCHES, 90.0, 3, 0.16, 2.0, 1.0),
            (CREASES, 60.0, 2, 0.18, 0.6, 3.0),
            (LINEAR, 15.0, 2, 0.08, 0.0, 1.0),
            (LINEAR, 2.5, 1, 0.03, 0.0, 1.0),
        ),
    ),
    TROUSERS: (
        0.32,
        (
            (PATCHES, 140.0, 2, 0.07, 1.5, 1.0),
            (CREASES, 80.0, 2, 0.15, 0.6, 3.0),
            (LINEAR, 20.0, 2, 0.04, 0.0, 1.0),
            (LINEAR, 2.5, 1, 0.03, 0.0, 1.0),
        ),
    ),
    SHOES: (0.12, ((LINEAR, 15.0, 2, 0.08, 0.0, 1.0),)),
}

#: face spots on the rest head (1.75 m body): centre [mm], σ [mm], relative amplitude
FACE_SPOTS = (
    ((-32.0, -85.0, 1672.0), (8.0, 6.0, 5.0), -0.45),
    ((32.0, -85.0, 1672.0), (8.0, 6.0, 5.0), -0.45),
    ((-33.0, -86.0, 1690.0), (14.0, 6.0, 3.0), -0.30),
    ((33.0, -86.0, 1690.0), (14.0, 6.0, 3.0), -0.30),
    ((0.0, -91.0, 1598.0), (18.0, 6.0, 4.0), -0.30),
)


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def body_texture_tables(seed: int = 0, contrast: float = 1.0, height_scale: float = 1.0):
    """(base albedo per material (n_mat,), components (n_c, N_C), permutation (512,), spots (n_s, 7)).

    Wavelengths and spots scale with the body (``height_scale`` = height / 1.75 m)."""
    if not (math.isfinite(contrast) and 0 <= contrast <= 3):
        raise InputError(f"texture contrast must be in [0, 3], got {contrast!r}")
    rng = np.random.default_rng([int(seed), 0xB0D7])
    perm = permutation(rng)
    base = np.zeros(len(MATERIALS))
    comps = []
    for mat in range(len(MATERIALS)):
        b, cs = MATERIAL_TEXTURES[mat]
        base[mat] = b
        for kind, lam, octaves, amp, par, stretch in cs:
            row = np.zeros(N_C)
            row[[C_MAT, C_KIND, C_AMP, C_PAR, C_OCT]] = mat, kind, amp * contrast, par, octaves
            row[C_ILAM] = 1.0 / (lam * height_scale)
            row[C_ISTR] = 1.0 / stretch
            row[C_ROT : C_ROT + 9] = _random_rotation(rng).ravel()
            row[C_OFF : C_OFF + 3] = rng.uniform(0, 256, 3)
            row[C_NORM] = 1.0 / _fbm_std(perm, octaves, rng)
            comps.append(row)
    spots = np.array(
        [
            (*np.asarray(c) * height_scale, *(1.0 / (np.asarray(s) * height_scale)), a * contrast)
            for c, s, a in FACE_SPOTS
        ]
    )
    return base, np.array(comps), perm, spots


def _fbm_std(perm, octaves, rng, n=4000) -> float:
    p = rng.uniform(0, 256, (n, 3))
    return float(np.std([fbm(perm, x, y, z, int(octaves)) for x, y, z in p]))


# --- background ---------------------------------------------------------------------------------


def _noise(rng, shape, sigma_px):
    """Unit-std Gaussian-filtered white noise; broad filters are drawn at a reduced size and upsampled."""
    h, w = shape
    f = max(1.0, sigma_px / 3.0)
    hs, ws = max(2, int(math.ceil(h / f)) + 2), max(2, int(math.ceil(w / f)) + 2)
    z = rng.standard_normal((hs, ws)).astype(np.float32)
    s = sigma_px / f
    if s > 0:
        z = cv2.GaussianBlur(z, (0, 0), float(s), borderType=cv2.BORDER_REFLECT)
    if f > 1.0:
        z = cv2.resize(z, (int(round(ws * f)), int(round(hs * f))), interpolation=cv2.INTER_CUBIC)
    z = z[:h, :w].astype(np.float64)
    return (z - z.mean()) / max(z.std(), 1e-12)


def _soft_box(h, w, x0, y0, x1, y1, soft=1.0):
    """(row slice, column slice, mask) of a rectangle with soft edges, clipped to the image."""
    r0, r1 = max(0, int(y0) - 2), min(h, int(y1) + 3)
    c0, c1 = max(0, int(x0) - 2), min(w, int(x1) + 3)
    yy = np.arange(r0, r1)[:, None]
    xx = np.arange(c0, c1)[None, :]
    fx = np.clip((xx - x0) / soft, 0, 1) * np.clip((x1 - xx) / soft, 0, 1)
    fy = np.clip((yy - y0) / soft, 0, 1) * np.clip((y1 - yy) / soft, 0, 1)
    return slice(r0, r1), slice(c0, c1), fx * fy


def wall_texture(rng, width_mm: float, height_mm: float, texel_mm: float) -> np.ndarray:
    """Albedo image of the wall (row 0 at the top): plaster, posters / panels, a skirting board at the bottom."""
    w, h = int(width_mm / texel_mm), int(height_mm / texel_mm)
    t = 1.0 / texel_mm
    a = 0.55 * (
        1 + 0.05 * _noise(rng, (h, w), 400 * t) + 0.03 * _noise(rng, (h, w), 25 * t) + 0.03 * _noise(rng, (h, w), 1.2)
    )
    for _ in range(int(width_mm / 1500) + 2):  # posters, panels, a door
        pw, ph = rng.uniform(400, 1200) * t, rng.uniform(400, 1400) * t
        x0 = rng.uniform(0, w - pw)
        y0 = rng.uniform(0.05 * h, max(0.06 * h, h - ph - 150 * t))
        rs, cs, m = _soft_box(h, w, x0, y0, x0 + pw, y0 + ph, 1.5)
        shp = m.shape
        inner = rng.uniform(0.3, 0.75) * (
            1 + 0.12 * _noise(rng, shp, rng.uniform(8, 40) * t) + 0.05 * _noise(rng, shp, 1.0)
        )
        a[rs, cs] = (1 - m) * a[rs, cs] + m * inner
    skirt = np.clip((np.arange(h)[:, None] - (h - 100 * t)) / 1.5, 0, 1)
    a = (1 - skirt) * a + skirt * 0.3 * (1 + 0.05 * _noise(rng, (h, w), 2.0))
    return np.ascontiguousarray(np.clip(a, 0.02, 1.0))


def floor_texture(rng, width_mm: float, depth_mm: float, texel_mm: float, tile_mm: float = 400.0) -> np.ndarray:
    """Albedo image of the floor (row 0 at the far end, near the wall): tiles with grout and fine noise."""
    w, h = int(width_mm / texel_mm), int(depth_mm / texel_mm)
    t = 1.0 / texel_mm
    xx = np.arange(w) * texel_mm
    yy = np.arange(h) * texel_mm
    ti = np.floor(yy / tile_mm).astype(int)[:, None]
    tj = np.floor(xx / tile_mm).astype(int)[None, :]
    jitter = rng.uniform(-0.06, 0.06, (ti.max() + 1, tj.max() + 1))[ti, tj]
    a = 0.36 * (1 + jitter + 0.05 * _noise(rng, (h, w), 60 * t) + 0.04 * _noise(rng, (h, w), 1.2))
    gx = np.minimum(xx % tile_mm, tile_mm - xx % tile_mm)[None, :]
    gy = np.minimum(yy % tile_mm, tile_mm - yy % tile_mm)[:, None]
    grout = np.exp(-0.5 * (np.minimum(gx, gy) / 3.0) ** 2)
    a = a * (1 - 0.35 * grout)
    return np.ascontiguousarray(np.clip(a, 0.02, 1.0))


@dataclass(frozen=True, eq=False)
class Room:
    """The static background: a wall at y = ``wall_y_mm`` and a floor at z = ``floor_z_mm`` (world, mm),
    textured over x ∈ [−half_width_mm, half_width_mm], the wall up to ``wall_height_mm`` above the floor and
    the floor from y = ``near_y_mm`` to the wall, with ``texel_mm`` texels; ``seed`` draws the textures."""

    floor_z_mm: float = -880.0
    wall_y_mm: float = 1500.0
    half_width_mm: float = 6000.0
    wall_height_mm: float = 4000.0
    near_y_mm: float = -4000.0
    texel_mm: float = 4.0
    seed: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        vals = (self.floor_z_mm, self.wall_y_mm, self.half_width_mm, self.wall_height_mm, self.near_y_mm, self.texel_mm)
        if not all(math.isfinite(float(v)) for v in vals):
            raise InputError("Room: every dimension must be finite")
        if (
            self.texel_mm < 0.5
            or self.half_width_mm <= 0
            or self.wall_height_mm <= 0
            or self.near_y_mm >= self.wall_y_mm
        ):
            raise InputError("Room: need texel_mm >= 0.5, positive sizes and near_y_mm < wall_y_mm")
        if self.half_width_mm * 2 * max(self.wall_height_mm, self.wall_y_mm - self.near_y_mm) / self.texel_mm**2 > 3e7:
            raise InputError("Room: the textures would exceed 3e7 texels; use larger texel_mm")

    def textures(self) -> tuple[np.ndarray, np.ndarray]:
        """(wall albedo (h, w), floor albedo (h, w)), generated once."""
        if "tex" not in self._cache:
            rng = np.random.default_rng([int(self.seed), 0x3A11])
            wall = wall_texture(rng, 2 * self.half_width_mm, self.wall_height_mm, self.texel_mm)
            floor = floor_texture(rng, 2 * self.half_width_mm, self.wall_y_mm - self.near_y_mm, self.texel_mm)
            self._cache["tex"] = (wall, floor)
        return self._cache["tex"]

    def packed(self) -> np.ndarray:
        """(wall_y, floor_z, x0, wall top z, floor far y, texel) for the kernels."""
        return np.array(
            [
                self.wall_y_mm,
                self.floor_z_mm,
                -self.half_width_mm,
                self.floor_z_mm + self.wall_height_mm,
                self.wall_y_mm,
                self.texel_mm,
            ]
        )

    def to_dict(self) -> dict:
        return {
            k: getattr(self, k)
            for k in ("floor_z_mm", "wall_y_mm", "half_width_mm", "wall_height_mm", "near_y_mm", "texel_mm", "seed")
        }
