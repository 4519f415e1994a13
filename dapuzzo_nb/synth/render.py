"""Ray-cast rendering of the dummy head for the synthetic lab (thesis sections 5.4 and 6.1).

Each pixel's rays come from the camera model (:func:`dapuzzo_nb.camera.kernels.pixel_to_ray_point`,
which removes the Brown/affinity/shear distortion exactly), so the images carry the rig's lens
distortion. Per pixel: ``supersampling²`` rays for the grey value plus one exact ray through the
pixel centre for the ground truth. Radiance is Lambertian and view independent:

    L = albedo(X) · (P · slide(X) · max(0, n·l_p) · (D0/d)² · lit + A · (a0 + (1 − a0) · max(0, n·l_room)))

with ``slide(X)`` the projector slide (a band-limited random pattern) looked up by bicubic
interpolation at the projection of X into the projector, ``lit`` from a shadow ray cast to the
projector, and ``albedo(X)`` a weak 3-D solid skin noise attached to the material point (sum of
random plane waves). Then optical blur, gain/offset, Gaussian noise and 8-bit quantization.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np
from numba import njit, prange

from dapuzzo_nb.camera import Camera
from dapuzzo_nb.camera import kernels as CK
from dapuzzo_nb.errors import InputError

from . import head as H
from .texture import bicubic, plane_waves, sensor_response, wave_sum


@dataclass(frozen=True)
class RenderSettings:
    """Every rendering parameter with its default (units in the names).

    supersampling: anti-aliasing rays per pixel along each axis (n × n, regular grid) [1…8].
    blur_sigma_px: Gaussian optical blur σ [px] (0 = none).
    noise_sigma_grey: Gaussian image noise σ [grey levels] (added after blur, before quantization).
    quantize: round and clip to 8 bits (False: the image is float32 grey, noisy, neither rounded nor clipped).
    gain_grey: grey level of radiance 1. offset_grey: dark level [grey].
    background_radiance: the black cloth behind the head.
    projector_power: radiance factor of the slide projector (irradiance 1 at D0, normal incidence).
    ambient_with_projector / ambient_without_projector: room light A with / without the projector.
    ambient_diffuse_fraction: a0, the share of room light that does not depend on the normal.
    room_light_direction: direction toward the room light (object frame, normalised here).
    skin_albedo: mean albedo of the head. skin_contrast: relative std of the solid skin texture.
    skin_wavelength_mm: (min, max) wavelength of the skin texture's plane waves [mm]. skin_waves: count.
    pattern_sigma_px: Gaussian σ of the slide's white noise [slide px] (speckle ≈ 2–4 image px at the
    validation triplet's sampling). pattern_contrast: tanh gain of the slide values (0…1 grey).
    min_step_mm: smallest ray-marching step [mm].
    """

    supersampling: int = 2
    blur_sigma_px: float = 0.5
    noise_sigma_grey: float = 2.0
    quantize: bool = True
    gain_grey: float = 210.0
    offset_grey: float = 6.0
    background_radiance: float = 0.02
    projector_power: float = 1.0
    ambient_with_projector: float = 0.12
    ambient_without_projector: float = 0.9
    ambient_diffuse_fraction: float = 0.35
    room_light_direction: tuple[float, float, float] = (0.3, -1.0, 0.6)
    skin_albedo: float = 0.8
    skin_contrast: float = 0.08
    skin_wavelength_mm: tuple[float, float] = (2.0, 8.0)
    skin_waves: int = 24
    pattern_sigma_px: float = 1.0
    pattern_contrast: float = 1.5
    min_step_mm: float = 0.05

    def __post_init__(self):
        def bad(name, why):
            raise InputError(f"RenderSettings.{name}: {why} (got {getattr(self, name)!r})")

        if not (1 <= int(self.supersampling) <= 8) or int(self.supersampling) != self.supersampling:
            bad("supersampling", "must be an integer in 1..8")
        for name in (
            "blur_sigma_px",
            "noise_sigma_grey",
            "background_radiance",
            "projector_power",
            "ambient_with_projector",
            "ambient_without_projector",
            "skin_contrast",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                bad(name, "must be a finite number >= 0")
        for name in ("gain_grey", "skin_albedo", "pattern_sigma_px", "pattern_contrast", "min_step_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                bad(name, "must be a finite number > 0")
        if not (0 <= self.ambient_diffuse_fraction <= 1):
            bad("ambient_diffuse_fraction", "must be in [0, 1]")
        lo, hi = self.skin_wavelength_mm
        if not (0 < lo <= hi):
            bad("skin_wavelength_mm", "must be (min, max) with 0 < min <= max")
        if int(self.skin_waves) < 1:
            bad("skin_waves", "must be >= 1")
        if np.linalg.norm(self.room_light_direction) == 0:
            bad("room_light_direction", "must be non-zero")

    def to_dict(self) -> dict:
        return asdict(self)


def tracking_skin(scale: float = 1.0, **changes) -> RenderSettings:
    """Render settings with a skin texture strong enough to track and match without projection (sequences: a
    projected pattern does not move with the skin): solid plane-wave noise on the material points, 35 % contrast,
    wavelengths 1.5-5 mm at the rigs' full size (3-10 px in the validation triplet), longer for smaller images
    (÷ ``scale``), so that the cameras resolve it at any ``scale`` ≤ 1."""
    f = 1.0 / min(1.0, float(scale))
    return RenderSettings(skin_contrast=0.35, skin_wavelength_mm=(1.5 * f, 5.0 * f), skin_waves=64, **changes)


def slide_pattern(size=(1024, 768), sigma_px: float = 1.0, contrast: float = 1.5, seed: int = 0) -> np.ndarray:
    """Random slide of the projector (section 5.4): Gaussian-filtered white noise → (h, w) float64 in (0, 1)."""
    w, h = int(size[0]), int(size[1])
    if w < 8 or h < 8:
        raise InputError(f"slide size must be at least 8×8, got {size}")
    rng = np.random.default_rng([int(seed), 0x5EED])
    z = rng.standard_normal((h, w)).astype(np.float32)
    z = cv2.GaussianBlur(z, (0, 0), float(sigma_px), borderType=cv2.BORDER_REFLECT).astype(np.float64)
    z = (z - z.mean()) / z.std()
    return 0.5 + 0.5 * np.tanh(float(contrast) * z)


def skin_waves(settings: RenderSettings, seed: int = 0) -> np.ndarray:
    """Plane waves of the solid skin texture: (m, 5) rows (kx, ky, kz [rad/mm], phase [rad], amplitude)."""
    return plane_waves(np.random.default_rng([int(seed), 0x5C1]), int(settings.skin_waves), settings.skin_wavelength_mm)


# --- kernels -----------------------------------------------------------------------------------

# params vector
Q_AMB, Q_A0, Q_LX, Q_LY, Q_LZ, Q_ALB, Q_CON, Q_BG, Q_PPOW, Q_D0, Q_STEP, Q_HASP = range(12)
#: bumped whenever the same arguments render other images or truth (caches of rendered sequences key on it);
#: 2: the skin glued to the sequence's rest head where the expression moves the features (cheeks, brows)
RENDER_VERSION = 2

N_Q = 12


@njit(cache=True, nogil=True, fastmath=False)
def _material_point(shape, bumps, rest_bumps, x, y, z):
    """Object point on the (posed, deformed) head → material point on the rest head [mm, head frame]."""
    hx, hy, hz = H.to_head(shape, x, y, z)
    px = hx - shape[H.S_C]
    py = hy - shape[H.S_C + 1]
    pz = hz - shape[H.S_C + 2]
    rho = np.sqrt(px * px + py * py + pz * pz)
    ux = px / rho
    uy = py / rho
    uz = pz / rho
    r0 = H.radius(shape, rest_bumps, ux, uy, uz)
    return shape[H.S_C] + r0 * ux, shape[H.S_C + 1] + r0 * uy, shape[H.S_C + 2] + r0 * uz


@njit(cache=True, nogil=True, fastmath=False)
def _projector_light(shape, bumps, proj, slide, q, x, y, z, nx, ny, nz, rec_t, rec_f, nrec, mode, ref):
    """(slide irradiance ≥ 0, lit flag, records) of the projector at surface point X with normal n.

    The shadow ray to the projector is cast plainly (mode 0), recorded into rec_t/rec_f and its origin
    and direction written to ref[0:6] (mode 1), or guided by that record (mode 2).
    """
    lx = proj[CK.P_X0] - x
    ly = proj[CK.P_X0 + 1] - y
    lz = proj[CK.P_X0 + 2] - z
    d = np.sqrt(lx * lx + ly * ly + lz * lz)
    lx /= d
    ly /= d
    lz /= d
    cosi = nx * lx + ny * ly + nz * lz
    if cosi <= 0.0:
        return 0.0, False, 0
    su, sv = CK.project_point(proj, x, y, z)
    if np.isnan(su):
        return 0.0, False, 0
    g = bicubic(slide, su, sv)
    if np.isnan(g):
        return 0.0, False, 0
    # shadow ray toward the projector, starting just off the surface
    eps = 1e-3
    ox = x + eps * nx
    oy = y + eps * ny
    oz = z + eps * nz
    n_out = 0
    if mode == 1:
        t, n_out = H.cast_ray_record(shape, bumps, ox, oy, oz, lx, ly, lz, 0.0, d, q[Q_STEP], rec_t, rec_f, True)
        ref[0] = ox
        ref[1] = oy
        ref[2] = oz
        ref[3] = lx
        ref[4] = ly
        ref[5] = lz
    elif mode == 2 and nrec > 0:
        t = H.cast_ray_guided(
            shape,
            bumps,
            ox,
            oy,
            oz,
            lx,
            ly,
            lz,
            0.0,
            d,
            q[Q_STEP],
            rec_t,
            rec_f,
            nrec,
            ref[0],
            ref[1],
            ref[2],
            ref[3],
            ref[4],
            ref[5],
            1e-8,
            True,
        )
    else:
        t = H.cast_ray(shape, bumps, ox, oy, oz, lx, ly, lz, 0.0, d, q[Q_STEP])
    if t >= 0.0:
        return 0.0, False, n_out
    if g < 0.0:
        g = 0.0
    f = q[Q_D0] / d
    return q[Q_PPOW] * g * cosi * f * f, True, n_out


@njit(cache=True, nogil=True, fastmath=False)
def _radiance(shape, bumps, rest_bumps, proj, slide, waves, q, x, y, z, rec_t, rec_f, nrec, mode, ref):
    nx, ny, nz = H.normal_at(shape, bumps, x, y, z)
    mx, my, mz = _material_point(shape, bumps, rest_bumps, x, y, z)
    albedo = q[Q_ALB] * (1.0 + q[Q_CON] * wave_sum(waves, mx, my, mz))
    cl = nx * q[Q_LX] + ny * q[Q_LY] + nz * q[Q_LZ]
    if cl < 0.0:
        cl = 0.0
    L = q[Q_AMB] * (q[Q_A0] + (1.0 - q[Q_A0]) * cl)
    lit = True
    n_out = 0
    if q[Q_HASP] > 0.5:
        e, lit, n_out = _projector_light(
            shape, bumps, proj, slide, q, x, y, z, nx, ny, nz, rec_t, rec_f, nrec, mode, ref
        )
        L += e
    return albedo * L, lit, nx, ny, nz, mx, my, mz, n_out


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _render_kernel(cam, shape, bumps, rest_bumps, proj, slide, waves, q, ns, rad, xyz, hit, lit, nrm, mat):
    h, w = rad.shape
    X0 = cam[CK.P_X0]
    Y0 = cam[CK.P_X0 + 1]
    Z0 = cam[CK.P_X0 + 2]
    for i in prange(h):
        rp_t = np.empty(256)
        rp_f = np.empty(256)
        rs_t = np.empty(256)
        rs_f = np.empty(256)
        ref = np.empty(6)
        for j in range(w):
            # ground truth: the exact ray through the pixel centre (recorded to guide the sub-pixel rays)
            cdx, cdy, cdz = CK.pixel_to_ray_point(cam, float(j), float(i), 1e-9)
            t, npr = H.cast_ray_record(shape, bumps, X0, Y0, Z0, cdx, cdy, cdz, 0.0, 1e9, q[Q_STEP], rp_t, rp_f)
            nsr = 0
            if t >= 0.0:
                x = X0 + t * cdx
                y = Y0 + t * cdy
                z = Z0 + t * cdz
                _, lt, nx, ny, nz, mx, my, mz, nsr = _radiance(
                    shape, bumps, rest_bumps, proj, slide, waves, q, x, y, z, rs_t, rs_f, 0, 1, ref
                )
                hit[i, j] = True
                lit[i, j] = lt
                xyz[i, j, 0] = x
                xyz[i, j, 1] = y
                xyz[i, j, 2] = z
                nrm[i, j, 0] = nx
                nrm[i, j, 1] = ny
                nrm[i, j, 2] = nz
                mat[i, j, 0] = mx
                mat[i, j, 1] = my
                mat[i, j, 2] = mz
            else:
                hit[i, j] = False
                lit[i, j] = False
                for k in range(3):
                    xyz[i, j, k] = np.nan
                    nrm[i, j, k] = np.nan
                    mat[i, j, k] = np.nan
            # grey value: ns × ns sub-pixel rays (box filter over the pixel)
            acc = 0.0
            for a in range(ns):
                for b in range(ns):
                    u = j - 0.5 + (b + 0.5) / ns
                    v = i - 0.5 + (a + 0.5) / ns
                    dx, dy, dz = CK.pixel_to_ray_point(cam, u, v, 1e-6)
                    t = H.cast_ray_guided(
                        shape,
                        bumps,
                        X0,
                        Y0,
                        Z0,
                        dx,
                        dy,
                        dz,
                        0.0,
                        1e9,
                        q[Q_STEP],
                        rp_t,
                        rp_f,
                        npr,
                        X0,
                        Y0,
                        Z0,
                        cdx,
                        cdy,
                        cdz,
                        1e-6,
                        False,
                    )
                    if t >= 0.0:
                        r, _, _, _, _, _, _, _, _ = _radiance(
                            shape,
                            bumps,
                            rest_bumps,
                            proj,
                            slide,
                            waves,
                            q,
                            X0 + t * dx,
                            Y0 + t * dy,
                            Z0 + t * dz,
                            rs_t,
                            rs_f,
                            nsr,
                            2,
                            ref,
                        )
                        acc += r
                    else:
                        acc += q[Q_BG]
            rad[i, j] = acc / (ns * ns)


# --- Python API --------------------------------------------------------------------------------


def _params(settings: RenderSettings, projector: Camera | None, head: H.DummyHead) -> np.ndarray:
    q = np.zeros(N_Q)
    has_p = projector is not None
    q[Q_AMB] = settings.ambient_with_projector if has_p else settings.ambient_without_projector
    q[Q_A0] = settings.ambient_diffuse_fraction
    ld = np.asarray(settings.room_light_direction, float)
    q[Q_LX : Q_LZ + 1] = ld / np.linalg.norm(ld)
    q[Q_ALB] = settings.skin_albedo
    q[Q_CON] = settings.skin_contrast
    q[Q_BG] = settings.background_radiance
    q[Q_PPOW] = settings.projector_power
    q[Q_D0] = float(np.linalg.norm(projector.projection_centre_mm - head.centre_object_mm)) if has_p else 1.0
    q[Q_STEP] = settings.min_step_mm
    q[Q_HASP] = 1.0 if has_p else 0.0
    return q


def render_views(
    cameras,
    head: H.DummyHead,
    settings: RenderSettings | None = None,
    projector: Camera | None = None,
    seed: int = 0,
    pattern: np.ndarray | None = None,
    frame: int = 0,
    rest: H.DummyHead | None = None,
):
    """Render one frame of the head in every camera.

    cameras: list of :class:`~dapuzzo_nb.camera.Camera`. projector: a Camera-like pose of the slide
    projector (e.g. :func:`dapuzzo_nb.synth.rigs.projector`), None renders "without projection" (room
    light and the weak skin texture only). pattern: the slide (h, w) in [0, 1] matching
    ``projector.size``; default :func:`slide_pattern` with ``seed``. seed: slide, skin texture and noise.
    frame: frame number, for the noise only (the slide and the skin stay the same through a sequence).
    rest: the material reference, the undeformed head the skin texture is glued to (a material point is the rest
    head's surface point in the same head-frame direction from the centre); default ``head.rest()``, which
    undoes the pose and the mouth opening only. A sequence whose features move (cheeks, brows:
    :func:`~dapuzzo_nb.synth.head_motion.head_at`) must pass its rest head, or the texture slides where they move.

    Returns a list of ``(image uint8 (h, w), truth)`` (float32 image if ``settings.quantize`` is False) with truth
    keys: ``xyz_mm`` (h, w, 3) float64, the
    surface point seen at each pixel centre (NaN where ``hit`` is False); ``depth_mm`` (h, w) distance
    along the optical axis (NaN off the head); ``hit`` bool; ``visible`` bool (hit and lit: by the
    projector, or by room light without projection); ``normal`` (h, w, 3); ``material_mm`` (h, w, 3)
    the material point on the rest head (for tracking); ``clean_grey`` (h, w) float grey value before
    noise and quantization.
    """
    settings = settings or RenderSettings()
    if not isinstance(head, H.DummyHead):
        raise InputError(f"head must be a DummyHead, got {type(head).__name__}")
    cameras = list(cameras)
    if not cameras or not all(isinstance(c, Camera) for c in cameras):
        raise InputError("cameras: expected a non-empty list of Camera objects")
    if projector is not None:
        if not isinstance(projector, Camera):
            raise InputError(f"projector must be a Camera or None, got {type(projector).__name__}")
        if pattern is None:
            pattern = slide_pattern(projector.size, settings.pattern_sigma_px, settings.pattern_contrast, seed)
        pattern = np.array(pattern, dtype=np.float64, order="C")  # writable: one numba signature
        if pattern.shape != (projector.size[1], projector.size[0]):
            raise InputError(
                f"pattern shape {pattern.shape} differs from projector size (h, w) = "
                f"{(projector.size[1], projector.size[0])}"
            )
        if not np.isfinite(pattern).all():
            raise InputError("pattern contains non-finite values")
        proj = np.array(projector.packed())
    else:
        pattern = np.zeros((4, 4))
        proj = np.zeros(CK.N_PACKED)
    q = _params(settings, projector, head)
    waves = skin_waves(settings, seed)
    if rest is None:
        rest = head.rest()
    elif not isinstance(rest, H.DummyHead):
        raise InputError(f"rest must be a DummyHead, got {type(rest).__name__}")
    elif any(tuple(getattr(rest, k)) != tuple(getattr(head, k)) for k in ("centre_mm", "semi_axes_mm")):
        raise InputError("rest: the rest head must have the head's centre and semi-axes (only its features may differ)")
    rest_bumps = np.array(rest.rest().bump_table)
    shape = np.array(head.shape_vector)
    bumps = np.array(head.bump_table)
    rng = np.random.default_rng([int(seed), int(frame), 0xA015E])
    out = []
    for cam in cameras:
        w, h = cam.size
        rad = np.empty((h, w))
        xyz = np.empty((h, w, 3))
        hit = np.empty((h, w), dtype=np.bool_)
        lit = np.empty((h, w), dtype=np.bool_)
        nrm = np.empty((h, w, 3))
        mat = np.empty((h, w, 3))
        _render_kernel(
            np.array(cam.packed()),
            shape,
            bumps,
            rest_bumps,
            proj,
            pattern,
            waves,
            q,
            int(settings.supersampling),
            rad,
            xyz,
            hit,
            lit,
            nrm,
            mat,
        )
        img, grey = sensor_response(
            rad,
            rng,
            gain_grey=settings.gain_grey,
            offset_grey=settings.offset_grey,
            blur_sigma_px=settings.blur_sigma_px,
            noise_sigma_grey=settings.noise_sigma_grey,
            quantize=settings.quantize,
        )
        depth = np.where(hit, (xyz - cam.projection_centre_mm) @ cam.viewing_direction, np.nan)
        truth = {
            "xyz_mm": xyz,
            "depth_mm": depth,
            "hit": hit,
            "visible": hit & lit,
            "normal": nrm,
            "material_mm": mat,
            "clean_grey": grey,
        }
        out.append((img, truth))
    return out


def visible_from(head: H.DummyHead, points, centre_mm, eps_mm: float = 1e-3) -> np.ndarray:
    """True where the segment from each surface point (n, 3) to ``centre_mm`` is not blocked by the head."""
    pts = H._as_points(points, "points")
    c = np.asarray(centre_mm, float).reshape(3)
    d = c - pts
    dist = np.linalg.norm(d, axis=1)
    d = d / dist[:, None]
    n = head.normals(pts)
    front = np.einsum("ij,ij->i", n, d) > 0
    t, hit = head.intersect(pts + eps_mm * n, d)
    return front & ~(hit & (t < dist))


def view_summary(cameras, views, head: H.DummyHead):
    """pandas table, one row per camera: image size, pixels on the head / visible, depth range [mm],
    mean grey on the head, and the truth's self-check (max reprojection error [px], max |distance to
    the analytic surface| [mm])."""
    import pandas as pd

    rows = []
    for cam, (img, tr) in zip(cameras, views):
        hit = tr["hit"]
        vv, uu = np.nonzero(hit)
        X = tr["xyz_mm"][hit]
        row = {
            "camera": cam.name,
            "size": f"{cam.size[0]}x{cam.size[1]}",
            "head px": int(hit.sum()),
            "visible px": int(tr["visible"].sum()),
        }
        if len(X):
            row.update(
                {
                    "depth min [mm]": float(np.nanmin(tr["depth_mm"])),
                    "depth max [mm]": float(np.nanmax(tr["depth_mm"])),
                    "mean grey (head)": float(img[hit].mean()),
                    "max reproj. err [px]": float(np.abs(cam.project(X) - np.column_stack([uu, vv])).max()),
                    "max |d surface| [mm]": float(np.abs(head.signed_distance(X)).max()),
                }
            )
        rows.append(row)
    return pd.DataFrame(rows).set_index("camera")


def correspondences(truth_a: dict, camera_b: Camera, head: H.DummyHead, margin_px: float = 0.0):
    """Exact matches of camera A's pixel centres in camera B (the ground truth of dense matching).

    ``truth_a``: camera A's truth from :func:`render_views`. Returns ``(uv_b (h, w, 2) [px], valid (h, w))``:
    uv_b is the projection into B (distortion included) of the surface point seen at each A pixel, valid
    where that point is visible in A (hit and lit), faces B, is not hidden from B by the head and lands
    inside B's image with ``margin_px``; uv_b is NaN elsewhere.
    """
    if not isinstance(camera_b, Camera):
        raise InputError(f"camera_b must be a Camera, got {type(camera_b).__name__}")
    try:
        xyz, vis = truth_a["xyz_mm"], truth_a["visible"]
    except (KeyError, TypeError):
        raise InputError("truth_a must be a truth dict of render_views (keys xyz_mm, visible)") from None
    h, w = vis.shape
    uv = np.full((h, w, 2), np.nan)
    valid = np.zeros((h, w), dtype=bool)
    if vis.any():
        X = np.asarray(xyz[vis], dtype=np.float64)
        p = camera_b.project(X)
        ok = camera_b.in_image(p, margin_px) & visible_from(head, X, camera_b.projection_centre_mm)
        idx = np.nonzero(vis)
        sel = (idx[0][ok], idx[1][ok])
        uv[sel] = p[ok]
        valid[sel] = True
    return uv, valid
