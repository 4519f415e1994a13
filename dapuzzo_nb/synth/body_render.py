"""Ray-cast rendering of the moving body in its room with exact ground truth (thesis 7.7, section 2.2.2).

Per pixel: one exact ray through the pixel centre for the truth and ``supersampling``² rays on a regular
grid over the pixel cell for the grey value (box filter; for a field camera the cell is two frame rows
tall, as in the field integration of interlaced CCDs). Rays come from the camera model (distortion
removed exactly), hit the body (:mod:`.body_kernels`) or the static wall / floor (:class:`.body_appearance.Room`).
Radiance is Lambertian and view independent:

    L = albedo(m) · (a0 + (1 − a0) · max(0, n · l)) · ao(X)

with m the material point (:mod:`.body_appearance`), l the direction toward the room light and ao an
ambient-occlusion factor from the implicit function along the normal (darker between the legs, in the
armpits; ``occlusion_strength`` = 0 turns it off). Then the camera (:func:`.texture.sensor_response`):
vignetting (cos⁴-like fall-off, ``vignetting`` of the brightness lost in the image corners), gain and
offset, Gaussian optical blur, read and photon noise, 8-bit quantization.

Interlaced cameras (``walking-pair``): :func:`frame_camera` is the 768×576 frame camera whose odd field is the
rig's camera; :func:`render_interlaced` renders the odd field (rows 1, 3, …) at one instant and the even field
(rows 0, 2, …) at another and interleaves them: a moving body shows the saw pattern of section 2.2.2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit, prange

from dapuzzo_nb.acquisition.fields import field_camera, merge_fields
from dapuzzo_nb.camera import Camera
from dapuzzo_nb.camera import kernels as CK
from dapuzzo_nb.errors import InputError

from . import body_kernels as K
from .body import SKIN, BodyPose
from .body_appearance import (
    C_AMP,
    C_ILAM,
    C_ISTR,
    C_KIND,
    C_MAT,
    C_NORM,
    C_OCT,
    C_OFF,
    C_PAR,
    C_ROT,
    CREASES,
    LINEAR,
    Room,
    body_texture_tables,
)
from .texture import bicubic, fbm, sensor_response

LABEL_NONE, LABEL_WALL, LABEL_FLOOR, LABEL_BODY = 0, 1, 2, 10  # body: LABEL_BODY + part index


@dataclass(frozen=True)
class BodyRenderSettings:
    """Every rendering parameter of the body scenes with its default (units in the names).

    supersampling: rays per pixel along each axis [1…8]. blur_sigma_px: optical blur σ [frame px] (a field
    image gets σ/2 vertically). noise_sigma_grey: read noise σ [grey]; shot_noise_grey: photon noise
    variance per grey level above the dark level [grey]. vignetting: share of the brightness lost in the
    image corners [0, 0.9). quantize: 8-bit output. gain_grey / offset_grey: grey of radiance 1 / dark level.
    light_direction: toward the room light (world). ambient_fraction: a0. occlusion_strength: weight of
    the ambient occlusion (0 = none). texture_contrast: scales every texture amplitude of the body (0 =
    untextured body).
    """

    supersampling: int = 2
    blur_sigma_px: float = 0.7
    noise_sigma_grey: float = 2.0
    shot_noise_grey: float = 0.03
    vignetting: float = 0.25
    quantize: bool = True
    gain_grey: float = 230.0
    offset_grey: float = 8.0
    light_direction: tuple[float, float, float] = (-0.35, -0.8, 0.7)
    ambient_fraction: float = 0.45
    occlusion_strength: float = 0.6
    texture_contrast: float = 1.0

    def __post_init__(self):
        def bad(name, why):
            raise InputError(f"BodyRenderSettings.{name}: {why} (got {getattr(self, name)!r})")

        if not (isinstance(self.supersampling, int) and 1 <= self.supersampling <= 8):
            bad("supersampling", "must be an integer in 1..8")
        for name in ("blur_sigma_px", "noise_sigma_grey", "shot_noise_grey", "occlusion_strength", "offset_grey"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                bad(name, "must be a finite number >= 0")
        if not (isinstance(self.gain_grey, (int, float)) and math.isfinite(self.gain_grey) and self.gain_grey > 0):
            bad("gain_grey", "must be a finite number > 0")
        if not (0 <= self.vignetting < 0.9):
            bad("vignetting", "must be in [0, 0.9)")
        if not (0 <= self.ambient_fraction <= 1):
            bad("ambient_fraction", "must be in [0, 1]")
        if not (0 <= self.texture_contrast <= 3):
            bad("texture_contrast", "must be in [0, 3]")
        ld = np.asarray(self.light_direction, float)
        if ld.shape != (3,) or not np.isfinite(ld).all() or np.linalg.norm(ld) == 0:
            bad("light_direction", "must be 3 finite numbers, not all 0")

    def to_dict(self) -> dict:
        return asdict(self)


Q_LX, Q_LY, Q_LZ, Q_A0, Q_AO, Q_AOS = range(6)
N_Q = 6
R_WALLY, R_FLOORZ, R_X0, R_TOPZ, R_FARY, R_TEXEL = range(6)


# --- kernels -----------------------------------------------------------------------------------


@njit(cache=True, nogil=True, fastmath=False)
def material_albedo(base, comps, perm, spots, mat, mx, my, mz):
    a = base[mat]
    for c in range(comps.shape[0]):
        if int(comps[c, C_MAT]) != mat:
            continue
        il = comps[c, C_ILAM]
        x = mx * il
        y = my * il
        z = mz * il * comps[c, C_ISTR]
        px = comps[c, C_ROT] * x + comps[c, C_ROT + 1] * y + comps[c, C_ROT + 2] * z + comps[c, C_OFF]
        py = comps[c, C_ROT + 3] * x + comps[c, C_ROT + 4] * y + comps[c, C_ROT + 5] * z + comps[c, C_OFF + 1]
        pz = comps[c, C_ROT + 6] * x + comps[c, C_ROT + 7] * y + comps[c, C_ROT + 8] * z + comps[c, C_OFF + 2]
        s = comps[c, C_NORM] * fbm(perm, px, py, pz, int(comps[c, C_OCT]))
        kind = int(comps[c, C_KIND])
        amp = comps[c, C_AMP]
        if kind == LINEAR:
            f = amp * s
        elif kind == CREASES:
            r = s / comps[c, C_PAR]
            f = -amp * np.exp(-r * r)
        else:
            f = amp * np.tanh(comps[c, C_PAR] * s)
        a *= 1.0 + f
    if mat == SKIN:
        for k in range(spots.shape[0]):
            ex = (mx - spots[k, 0]) * spots[k, 3]
            ey = (my - spots[k, 1]) * spots[k, 4]
            ez = (mz - spots[k, 2]) * spots[k, 5]
            e = 0.5 * (ex * ex + ey * ey + ez * ez)
            if e < 30.0:
                a *= 1.0 + spots[k, 6] * np.exp(-e)
    return a


@njit(cache=True, nogil=True, fastmath=False)
def part_albedo(prim, base, comps, perm, spots, i, mx, my, mz):
    """Albedo of part i at material point m: its two materials across the split plane, 2 mm soft edge."""
    lo = int(prim[i, K.P_MLO])
    hi = int(prim[i, K.P_MHI])
    if lo == hi:
        return material_albedo(base, comps, perm, spots, lo, mx, my, mz)
    s = (
        (mx - prim[i, K.P_SP]) * prim[i, K.P_SN]
        + (my - prim[i, K.P_SP + 1]) * prim[i, K.P_SN + 1]
        + (mz - prim[i, K.P_SP + 2]) * prim[i, K.P_SN + 2]
    )
    w = 0.5 + 0.25 * s  # 2 mm edge
    if w <= 0.0:
        return material_albedo(base, comps, perm, spots, lo, mx, my, mz)
    if w >= 1.0:
        return material_albedo(base, comps, perm, spots, hi, mx, my, mz)
    return (1.0 - w) * material_albedo(base, comps, perm, spots, lo, mx, my, mz) + w * material_albedo(
        base, comps, perm, spots, hi, mx, my, mz
    )


@njit(cache=True, nogil=True, fastmath=False)
def point_candidates(prim, geo, x, y, z, reach, cand, flag):
    """Parts that can matter within ``reach`` of X (the others are ≥ the margin away from every such point)."""
    ncand = 0
    for i in range(prim.shape[0]):
        dx = x - prim[i, K.P_BC]
        dy = y - prim[i, K.P_BC + 1]
        dz = z - prim[i, K.P_BC + 2]
        r = prim[i, K.P_BR] + geo[K.G_MARGIN] + reach
        flag[i] = 0
        if dx * dx + dy * dy + dz * dz < r * r:
            flag[i] = 1
            cand[ncand] = i
            ncand += 1
    return ncand


@njit(cache=True, nogil=True, fastmath=False)
def occlusion(prim, blend, geo, cand, flag, dv, x, y, z, nx, ny, nz, strength, scale):
    """1 − strength · Σ w_k max(0, δ_k − F(X + δ_k n)) / δ_k for δ = (10, 25, 50, 100) mm · scale."""
    if strength <= 0.0:
        return 1.0
    nc = point_candidates(prim, geo, x, y, z, 100.0 * scale, cand, flag)
    occ = 0.0
    for k in range(4):
        d = (10.0, 25.0, 50.0, 100.0)[k] * scale
        w = (0.4, 0.3, 0.2, 0.1)[k]
        f = K.field(prim, blend, cand, nc, flag, dv, x + d * nx, y + d * ny, z + d * nz)
        if f < d:
            occ += w * (d - f) / d
    a = 1.0 - strength * occ
    return a if a > 0.0 else 0.0


@njit(cache=True, nogil=True, fastmath=False)
def background_hit(room, ox, oy, oz, dx, dy, dz):
    """(t, label) of the first background plane along the ray (wall y = const, floor z = const)."""
    t = 1e30
    lab = LABEL_NONE
    if dy > 1e-12:
        tw = (room[R_WALLY] - oy) / dy
        if tw > 0.0:
            t = tw
            lab = LABEL_WALL
    if dz < -1e-12:
        tf = (room[R_FLOORZ] - oz) / dz
        if 0.0 < tf < t:
            t = tf
            lab = LABEL_FLOOR
    return t, lab


@njit(cache=True, nogil=True, fastmath=False)
def background_radiance(room, wall, floor, q, lab, x, y, z):
    if lab == LABEL_WALL:
        a = bicubic(wall, (x - room[R_X0]) / room[R_TEXEL], (room[R_TOPZ] - z) / room[R_TEXEL])
        cl = -q[Q_LY]
    elif lab == LABEL_FLOOR:
        a = bicubic(floor, (x - room[R_X0]) / room[R_TEXEL], (room[R_FARY] - y) / room[R_TEXEL])
        cl = q[Q_LZ]
    else:
        return 0.0
    if np.isnan(a):
        a = 0.4
    if cl < 0.0:
        cl = 0.0
    return a * (q[Q_A0] + (1.0 - q[Q_A0]) * cl)


@njit(cache=True, nogil=True, fastmath=False)
def body_radiance(prim, blend, geo, base, comps, perm, spots, q, cand, ncand, flag, dv, w, x, y, z):
    nx, ny, nz = K.gradient(prim, blend, cand, ncand, flag, dv, x, y, z)
    K.field_weights(prim, blend, cand, ncand, flag, dv, w, x, y, z)
    mx, my, mz, _, _ = K.material(prim, w, x, y, z)
    alb = 0.0
    for i in range(prim.shape[0]):
        if w[i] > 0.0:
            alb += w[i] * part_albedo(prim, base, comps, perm, spots, i, mx, my, mz)
    cl = nx * q[Q_LX] + ny * q[Q_LY] + nz * q[Q_LZ]
    if cl < 0.0:
        cl = 0.0
    # the occlusion has its own candidates (scratch beyond the ray's; it overwrites flag, used no more here)
    ao = occlusion(prim, blend, geo, cand[32:], flag, dv, x, y, z, nx, ny, nz, q[Q_AO], q[Q_AOS])
    return alb * (q[Q_A0] + (1.0 - q[Q_A0]) * cl) * ao


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _render_kernel(
    cam, prim, blend, geo, room, wall, floor, base, comps, perm, spots, q, ns, rad, xyz, mat, lab, bmask, nrm
):
    h, w = rad.shape
    X0 = cam[CK.P_X0]
    Y0 = cam[CK.P_X0 + 1]
    Z0 = cam[CK.P_X0 + 2]
    for i in prange(h):
        cand = np.empty(K.MAX_PRIMS, dtype=np.int64)
        flag = np.empty(K.MAX_PRIMS, dtype=np.int64)
        dv = np.empty(K.MAX_PRIMS)
        wt = np.empty(K.MAX_PRIMS)
        rec_t = np.empty(256)
        rec_r = np.empty(256)
        for j in range(w):
            dx, dy, dz = CK.pixel_to_ray_point(cam, float(j), float(i), 1e-9)
            tbg, lbg = background_hit(room, X0, Y0, Z0, dx, dy, dz)
            t, nc, nrec = K.cast_record(
                prim, blend, geo, cand, flag, dv, X0, Y0, Z0, dx, dy, dz, 0.0, tbg, 1e-7, rec_t, rec_r
            )
            for k in range(3):
                mat[i, j, k] = np.nan
                nrm[i, j, k] = np.nan
            bmask[i, j] = False
            if t >= 0.0:
                x = X0 + t * dx
                y = Y0 + t * dy
                z = Z0 + t * dz
                K.field_weights(prim, blend, cand, nc, flag, dv, wt, x, y, z)
                mx, my, mz, best, wb = K.material(prim, wt, x, y, z)
                nx, ny, nz = K.gradient(prim, blend, cand, nc, flag, dv, x, y, z)
                xyz[i, j, 0] = x
                xyz[i, j, 1] = y
                xyz[i, j, 2] = z
                mat[i, j, 0] = mx
                mat[i, j, 1] = my
                mat[i, j, 2] = mz
                nrm[i, j, 0] = nx
                nrm[i, j, 1] = ny
                nrm[i, j, 2] = nz
                lab[i, j] = LABEL_BODY + best
                bmask[i, j] = wb < 1.0
            elif lbg != LABEL_NONE:
                xyz[i, j, 0] = X0 + tbg * dx
                xyz[i, j, 1] = Y0 + tbg * dy
                xyz[i, j, 2] = Z0 + tbg * dz
                lab[i, j] = lbg
            else:
                for k in range(3):
                    xyz[i, j, k] = np.nan
                lab[i, j] = LABEL_NONE
            acc = 0.0
            for a in range(ns):
                for b in range(ns):
                    u = j - 0.5 + (b + 0.5) / ns
                    v = i - 0.5 + (a + 0.5) / ns
                    ex, ey, ez = CK.pixel_to_ray_point(cam, u, v, 1e-6)
                    tb, lb = background_hit(room, X0, Y0, Z0, ex, ey, ez)
                    eps = np.sqrt((ex - dx) ** 2 + (ey - dy) ** 2 + (ez - dz) ** 2)
                    ts, ncs = K.cast_guided(
                        prim, blend, geo, cand, flag, dv, X0, Y0, Z0, ex, ey, ez, 0.0, tb, 1e-4, rec_t, rec_r, nrec, eps
                    )
                    if ts >= 0.0:
                        acc += body_radiance(
                            prim,
                            blend,
                            geo,
                            base,
                            comps,
                            perm,
                            spots,
                            q,
                            cand,
                            ncs,
                            flag,
                            dv,
                            wt,
                            X0 + ts * ex,
                            Y0 + ts * ey,
                            Z0 + ts * ez,
                        )
                    else:
                        acc += background_radiance(room, wall, floor, q, lb, X0 + tb * ex, Y0 + tb * ey, Z0 + tb * ez)
            rad[i, j] = acc / (ns * ns)


# --- Python API --------------------------------------------------------------------------------


def _params(settings: BodyRenderSettings, pose: BodyPose) -> np.ndarray:
    q = np.zeros(N_Q)
    ld = np.asarray(settings.light_direction, float)
    q[Q_LX : Q_LZ + 1] = ld / np.linalg.norm(ld)
    q[Q_A0] = settings.ambient_fraction
    q[Q_AO] = settings.occlusion_strength
    q[Q_AOS] = pose.body.height_mm / 1750.0
    return q


def vignetting_map(camera: Camera, loss: float) -> np.ndarray:
    """(h, w) brightness factor (1 + a r²)⁻² with r the sensor distance from the centre over the half
    diagonal, a such that the corners keep 1 − loss (field cameras: metric rows, so both fields agree)."""
    w, h = camera.size
    if loss <= 0:
        return np.ones((h, w))
    px, py = camera.pixel_mm
    x = (np.arange(w) - (w - 1) / 2) * px
    y = (np.arange(h) - (h - 1) / 2) * py
    r2 = (x[None, :] ** 2 + y[:, None] ** 2) / ((w * px / 2) ** 2 + (h * py / 2) ** 2)
    a = (1.0 - loss) ** -0.5 - 1.0
    return (1.0 + a * r2) ** -2


def _check(cameras, pose):
    cameras = list(cameras)
    if not cameras or not all(isinstance(c, Camera) for c in cameras):
        raise InputError("cameras: expected a non-empty list of Camera objects")
    if not isinstance(pose, BodyPose):
        raise InputError(f"pose must be a BodyPose, got {type(pose).__name__}")
    return cameras


def _textures(settings, pose, seed):
    return body_texture_tables(seed, settings.texture_contrast, pose.body.height_mm / 1750.0)


def render_radiance(camera: Camera, pose: BodyPose, settings: BodyRenderSettings, room: Room, seed: int = 0) -> tuple:
    """(radiance (h, w), truth dict without the grey values) of one camera: the kernel's raw output."""
    w, h = camera.size
    wall, floor = room.textures()
    base, comps, perm, spots = _textures(settings, pose, seed)
    rad = np.empty((h, w))
    xyz = np.empty((h, w, 3))
    mat = np.empty((h, w, 3))
    nrm = np.empty((h, w, 3))
    lab = np.empty((h, w), dtype=np.uint8)
    bm = np.empty((h, w), dtype=np.bool_)
    _render_kernel(
        np.array(camera.packed()),
        pose.prim,
        pose.blend,
        pose.geo,
        room.packed(),
        wall,
        floor,
        base,
        comps,
        perm,
        spots,
        _params(settings, pose),
        int(settings.supersampling),
        rad,
        xyz,
        mat,
        lab,
        bm,
        nrm,
    )
    return rad, {"xyz_mm": xyz, "material_mm": mat, "label": lab, "blend": bm, "normal": nrm, "body": lab >= LABEL_BODY}


def _rng(seed, frame, cam_index, field_code):
    return np.random.default_rng([int(seed), int(frame), int(cam_index), int(field_code), 0xB0D1])


def _sensor(rad, camera, settings, rng, blur_y_factor=1.0):
    return sensor_response(
        rad,
        rng,
        gain_grey=settings.gain_grey,
        offset_grey=settings.offset_grey,
        blur_sigma_px=(settings.blur_sigma_px, settings.blur_sigma_px * blur_y_factor),
        noise_sigma_grey=settings.noise_sigma_grey,
        shot_noise_grey=settings.shot_noise_grey,
        quantize=settings.quantize,
        vignetting=vignetting_map(camera, settings.vignetting),
    )


def render_body(
    cameras,
    pose: BodyPose,
    settings: BodyRenderSettings | None = None,
    room: Room | None = None,
    seed: int = 0,
    frame: int = 0,
):
    """Render one instant of the posed body in every (progressive-scan) camera.

    Returns a list of ``(image uint8 (h, w), truth)`` (float32 image if not ``settings.quantize``); truth keys:
    ``xyz_mm`` (h, w, 3) the point seen at each pixel centre (body, wall or floor); ``material_mm`` (h, w, 3)
    the body's material point (rest frame; NaN off the body); ``label`` uint8 (1 wall, 2 floor, 10 + part
    index on the body); ``body`` bool; ``blend`` bool (the point lies in a joint's blend zone, its material
    point follows two bones); ``normal`` (h, w, 3) (NaN off the body); ``clean_grey`` the grey value before
    noise and quantization. ``seed``: textures and noise; ``frame``: the noise only.
    """
    settings = settings or BodyRenderSettings()
    room = room or Room()
    out = []
    for k, cam in enumerate(_check(cameras, pose)):
        rad, truth = render_radiance(cam, pose, settings, room, seed)
        img, grey = _sensor(rad, cam, settings, _rng(seed, frame, k, 0))
        truth["clean_grey"] = grey
        out.append((img, truth))
    return out


def frame_camera(field_cam: Camera) -> Camera:
    """The interlaced frame camera (twice the rows, half the pixel height) whose odd field is ``field_cam``."""
    if not isinstance(field_cam, Camera):
        raise InputError(f"frame_camera: expected a Camera, got {type(field_cam).__name__}")
    w, h = field_cam.size
    px, py = field_cam.pixel_mm
    extra = {k: v for k, v in field_cam.extra.items() if k != "field"}
    # field_camera(frame, "odd") moves the principal point by +py_frame/2: undo it
    return field_cam.replace(size=(w, 2 * h), pixel_mm=(px, py / 2), yh_mm=field_cam.yh_mm - py / 4, extra=extra)


def render_interlaced(
    frame_cam: Camera,
    pose_odd: BodyPose,
    pose_even: BodyPose,
    settings: BodyRenderSettings | None = None,
    room: Room | None = None,
    seed: int = 0,
    frame: int = 0,
    cam_index: int = 0,
):
    """An interlaced frame: the odd field (rows 1, 3, …) shows ``pose_odd``, the even field ``pose_even``.

    Returns (frame image (H, W), odd field image (H/2, W) = frame rows 1, 3, …, odd truth, even truth); the
    truths are those of :func:`render_body` for the field cameras (:func:`dapuzzo_nb.acquisition.field_camera`).
    Each field is blurred with σ/2 vertically (its rows are two frame rows apart); noise per field.
    """
    settings = settings or BodyRenderSettings()
    room = room or Room()
    _check([frame_cam], pose_odd)
    _check([frame_cam], pose_even)
    fields = {}
    for code, name, pose in ((1, "odd", pose_odd), (2, "even", pose_even)):
        cam = field_camera(frame_cam, name)
        rad, truth = render_radiance(cam, pose, settings, room, seed)
        img, grey = _sensor(rad, cam, settings, _rng(seed, frame, cam_index, code), 0.5)
        truth["clean_grey"] = grey
        fields[name] = (img, truth)
    full = merge_fields(fields["odd"][0], fields["even"][0])
    return full, fields["odd"][0], fields["odd"][1], fields["even"][1]
