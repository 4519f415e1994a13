"""Analytic dummy head of the synthetic lab (the reference object of thesis section 6.1, fig. 6.3).

The surface is star-shaped around a centre: in the *head frame* a point is ``c + r(u) u`` for a unit
direction ``u``, with ``r(u)`` an ellipsoid radius plus smooth anisotropic Gaussian bumps and dents on
the sphere of directions (forehead, brows, eye sockets, nose, cheeks, lips, chin, jaw, ears, neck).
Every bump is wide enough that the smallest curvature radius stays around 5 mm (the smoothness the
thesis's matching assumes). Object point = ``R p_head + t`` (a rigid pose, used for motion frames).

Implicit function (head frame): ``F(p) = |p − c| − r((p − c)/|p − c|)`` [mm], positive outside.
Ray casting marches with a Lipschitz-safe step and refines the root by bracketed regula falsi to
1e-8 mm. Closest points iterate tangent-plane projections with an exact radial return to the surface.

Units: millimetres, radians. Object frame of the rigs (:mod:`dapuzzo_nb.synth.rigs`): Z up, the
face looks toward −Y. Azimuth of a feature is measured from −Y toward +X, elevation from the XY plane.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from numba import njit, prange

from dapuzzo_nb.errors import InputError

# shape vector layout (float64)
S_C = 0  # centre cx, cy, cz (head frame)
S_IA = 3  # 1/a², 1/b², 1/c²
S_R = 6  # pose rotation, row-major (head → object)
S_T = 15  # pose translation [mm]
S_L = 18  # Lipschitz bound of F along a unit ray
S_RB = 19  # bounding-sphere radius around the centre [mm]
N_SHAPE = 20
# bump table columns
B_AMP, B_MU, B_E1, B_E2, B_IS, B_Q = 0, 1, 4, 7, 10, 13  # amplitude, centre dir, tangents h, v, 1/σ (3), q
N_BUMP = 14
E_CUT = 30.0  # a bump is ignored where its exponent exceeds this (exp(−30) · 30 mm ≈ 3e-12 mm)


@dataclass(frozen=True)
class Feature:
    """One anisotropic Gaussian bump (amplitude > 0) or dent (< 0) on the sphere of directions.

    amplitude_mm: radial height [mm]; azimuth_rad / elevation_rad: centre direction (azimuth from −Y
    toward +X, elevation from the horizontal plane); width_rad / height_rad: Gaussian σ along the
    horizontal / vertical tangent [rad] (1 rad ≈ 95 mm on the face). sharpness: exponent q of the
    horizontal profile exp(−½ |w|^(2q)) (1 = Gaussian; 1.5 gives the steep flanks of a nose).
    """

    name: str
    amplitude_mm: float
    azimuth_rad: float
    elevation_rad: float
    width_rad: float
    height_rad: float
    sharpness: float = 1.0


def _sym(name, amp, az, el, w, h, q=1.0):
    return (Feature(f"{name} right", amp, az, el, w, h, q), Feature(f"{name} left", amp, -az, el, w, h, q))


DEFAULT_FEATURES: tuple[Feature, ...] = (
    Feature("forehead", 5.0, 0.0, 0.48, 0.40, 0.22),
    *_sym("brow", 5.0, 0.30, 0.27, 0.20, 0.065),
    *_sym("eye socket", -8.0, 0.32, 0.12, 0.12, 0.095),
    Feature("nose bridge", 9.0, 0.0, 0.10, 0.085, 0.14, 1.5),
    Feature("nose", 20.0, 0.0, -0.10, 0.10, 0.11, 1.5),
    *_sym("nostril wing", 4.0, 0.11, -0.19, 0.06, 0.06),
    *_sym("cheekbone", 7.0, 0.50, -0.08, 0.17, 0.13),
    *_sym("cheek hollow", -4.0, 0.58, -0.40, 0.18, 0.12),
    Feature("upper lip", 6.0, 0.0, -0.35, 0.20, 0.06),
    Feature("lower lip", 5.5, 0.0, -0.46, 0.17, 0.06),
    Feature("chin", 10.0, 0.0, -0.64, 0.17, 0.11),
    *_sym("jaw narrowing", -12.0, 1.05, -0.55, 0.40, 0.30),
    *_sym("temple", -4.0, 0.95, 0.30, 0.22, 0.20),
    *_sym("ear", 9.0, 1.57, 0.02, 0.09, 0.20),
    Feature("neck", 30.0, math.pi, -1.25, 0.45, 0.30),
)


def _direction(az, el):
    return np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])


def _bump_table(features, mouth_open: float) -> np.ndarray:
    rows = []
    for f in features:
        amp, el = f.amplitude_mm, f.elevation_rad
        if f.name == "lower lip":
            el -= 0.05 * mouth_open
        elif f.name == "chin":
            el -= 0.07 * mouth_open
        rows.append((amp, f.azimuth_rad, el, f.width_rad, f.height_rad, f.sharpness))
    if mouth_open > 0:
        rows.append((-7.0 * mouth_open, 0.0, -0.41, 0.13, 0.035 + 0.02 * mouth_open, 1.0))
    tab = np.zeros((len(rows), N_BUMP))
    for k, (amp, az, el, w, h, q) in enumerate(rows):
        mu = _direction(az, el)
        e1 = np.array([math.cos(az), math.sin(az), 0.0])  # horizontal tangent
        e2 = np.cross(mu, e1)  # vertical tangent (points up)
        e2 /= np.linalg.norm(e2)
        tab[k, B_AMP] = amp
        tab[k, B_MU : B_MU + 3] = mu
        tab[k, B_E1 : B_E1 + 3] = e1
        tab[k, B_E2 : B_E2 + 3] = e2
        # the radial σ (0.3) fades a bump out toward the opposite side of the head
        tab[k, B_IS : B_IS + 3] = (1.0 / w, 1.0 / h, 1.0 / 0.3)
        tab[k, B_Q] = q
    return tab


# --------------------------------------------------------------------------------------------
# kernels (head frame unless stated)


@njit(cache=True, nogil=True, fastmath=False)
def radius_grad(shape, bumps, ux, uy, uz):
    """r(u) [mm] and its gradient wrt the (unnormalised) direction vector u at |u| = 1."""
    ia, ib, ic = shape[S_IA], shape[S_IA + 1], shape[S_IA + 2]
    q = ux * ux * ia + uy * uy * ib + uz * uz * ic
    r = 1.0 / np.sqrt(q)
    f = -r / q
    gx = f * ia * ux
    gy = f * ib * uy
    gz = f * ic * uz
    for k in range(bumps.shape[0]):
        dx = ux - bumps[k, B_MU]
        dy = uy - bumps[k, B_MU + 1]
        dz = uz - bumps[k, B_MU + 2]
        s1 = bumps[k, B_IS]
        w1 = (dx * bumps[k, B_E1] + dy * bumps[k, B_E1 + 1] + dz * bumps[k, B_E1 + 2]) * s1
        q = bumps[k, B_Q]
        if q == 1.0:
            p1 = w1 * w1
            dp1 = w1  # ½ d(p1)/dw1
        else:
            aw = abs(w1)
            p1 = aw ** (2.0 * q)
            dp1 = q * aw ** (2.0 * q - 2.0) * w1
        if p1 > 2.0 * E_CUT:
            continue
        s2 = bumps[k, B_IS + 1]
        w2 = (dx * bumps[k, B_E2] + dy * bumps[k, B_E2 + 1] + dz * bumps[k, B_E2 + 2]) * s2
        if p1 + w2 * w2 > 2.0 * E_CUT:
            continue
        s3 = bumps[k, B_IS + 2]
        w3 = (dx * bumps[k, B_MU] + dy * bumps[k, B_MU + 1] + dz * bumps[k, B_MU + 2]) * s3
        e = 0.5 * (p1 + w2 * w2 + w3 * w3)
        if e > E_CUT:
            continue
        G = bumps[k, B_AMP] * np.exp(-e)
        r += G
        a1 = G * dp1 * s1
        a2 = G * w2 * s2
        a3 = G * w3 * s3
        gx -= a1 * bumps[k, B_E1] + a2 * bumps[k, B_E2] + a3 * bumps[k, B_MU]
        gy -= a1 * bumps[k, B_E1 + 1] + a2 * bumps[k, B_E2 + 1] + a3 * bumps[k, B_MU + 1]
        gz -= a1 * bumps[k, B_E1 + 2] + a2 * bumps[k, B_E2 + 2] + a3 * bumps[k, B_MU + 2]
    return r, gx, gy, gz


@njit(cache=True, nogil=True, fastmath=False)
def radius(shape, bumps, ux, uy, uz):
    """r(u) [mm] for a unit direction u (head frame)."""
    ia, ib, ic = shape[S_IA], shape[S_IA + 1], shape[S_IA + 2]
    r = 1.0 / np.sqrt(ux * ux * ia + uy * uy * ib + uz * uz * ic)
    for k in range(bumps.shape[0]):
        dx = ux - bumps[k, B_MU]
        dy = uy - bumps[k, B_MU + 1]
        dz = uz - bumps[k, B_MU + 2]
        w1 = (dx * bumps[k, B_E1] + dy * bumps[k, B_E1 + 1] + dz * bumps[k, B_E1 + 2]) * bumps[k, B_IS]
        q = bumps[k, B_Q]
        p1 = w1 * w1 if q == 1.0 else abs(w1) ** (2.0 * q)
        if p1 > 2.0 * E_CUT:
            continue
        w2 = (dx * bumps[k, B_E2] + dy * bumps[k, B_E2 + 1] + dz * bumps[k, B_E2 + 2]) * bumps[k, B_IS + 1]
        p12 = p1 + w2 * w2
        if p12 > 2.0 * E_CUT:
            continue
        w3 = (dx * bumps[k, B_MU] + dy * bumps[k, B_MU + 1] + dz * bumps[k, B_MU + 2]) * bumps[k, B_IS + 2]
        e = 0.5 * (p12 + w3 * w3)
        if e < E_CUT:
            r += bumps[k, B_AMP] * np.exp(-e)
    return r


@njit(cache=True, nogil=True, fastmath=False)
def implicit(shape, bumps, x, y, z):
    """F(p) = |p − c| − r(u) [mm] (head frame), positive outside."""
    px = x - shape[S_C]
    py = y - shape[S_C + 1]
    pz = z - shape[S_C + 2]
    rho = np.sqrt(px * px + py * py + pz * pz)
    if rho < 1e-12:
        return -radius(shape, bumps, 0.0, -1.0, 0.0)
    return rho - radius(shape, bumps, px / rho, py / rho, pz / rho)


@njit(cache=True, nogil=True, fastmath=False)
def implicit_grad(shape, bumps, x, y, z):
    """F(p) and ∇F (head frame)."""
    px = x - shape[S_C]
    py = y - shape[S_C + 1]
    pz = z - shape[S_C + 2]
    rho = np.sqrt(px * px + py * py + pz * pz)
    ux = px / rho
    uy = py / rho
    uz = pz / rho
    r, gx, gy, gz = radius_grad(shape, bumps, ux, uy, uz)
    gu = gx * ux + gy * uy + gz * uz
    return (
        rho - r,
        ux - (gx - gu * ux) / rho,
        uy - (gy - gu * uy) / rho,
        uz - (gz - gu * uz) / rho,
    )


@njit(cache=True, nogil=True, fastmath=False)
def to_head(shape, x, y, z):
    """Object point → head frame: Rᵀ (p − t)."""
    return rot_to_head(shape, x - shape[S_T], y - shape[S_T + 1], z - shape[S_T + 2])


@njit(cache=True, nogil=True, fastmath=False)
def rot_to_head(shape, x, y, z):
    """Direction in the object frame → head frame: Rᵀ d."""
    R = S_R
    return (
        shape[R] * x + shape[R + 3] * y + shape[R + 6] * z,
        shape[R + 1] * x + shape[R + 4] * y + shape[R + 7] * z,
        shape[R + 2] * x + shape[R + 5] * y + shape[R + 8] * z,
    )


@njit(cache=True, nogil=True, fastmath=False)
def rot_to_object(shape, x, y, z):
    R = S_R
    return (
        shape[R] * x + shape[R + 1] * y + shape[R + 2] * z,
        shape[R + 3] * x + shape[R + 4] * y + shape[R + 5] * z,
        shape[R + 6] * x + shape[R + 7] * y + shape[R + 8] * z,
    )


@njit(cache=True, nogil=True, fastmath=False)
def _sphere_entry(shape, hx, hy, hz, ex, ey, ez):
    """Ray parameters (t0, t1) of the bounding sphere (head frame); t1 < t0 when missed."""
    cx = hx - shape[S_C]
    cy = hy - shape[S_C + 1]
    cz = hz - shape[S_C + 2]
    b = cx * ex + cy * ey + cz * ez
    cc = cx * cx + cy * cy + cz * cz - shape[S_RB] * shape[S_RB]
    disc = b * b - cc
    if disc <= 0.0:
        return 1.0, -1.0
    sq = np.sqrt(disc)
    return -b - sq, -b + sq


@njit(cache=True, nogil=True, fastmath=False)
def _march(shape, bumps, hx, hy, hz, ex, ey, ez, t, tend, min_step, rec_t, rec_f, nrec, tol=1e-8, any_hit=False):
    """Head frame: first crossing at t' ≥ t (up to tend); returns (t' or −1, records written).

    Over-relaxed sphere tracing (Keinert et al. 2014) with the Lipschitz bound L of F along a unit
    ray; every stretch of the ray is covered by a safe sphere unless it is shorter than min_step.
    The evaluated (t, F > 0) pairs are recorded (up to len(rec_t)) for rays that follow nearby.
    Root: bracketed regula falsi (Illinois) to ``tol`` [mm]; ``any_hit``: return as soon as a
    crossing is bracketed (shadow rays: blocked or not; t is then only within the bracket).
    """
    L = shape[S_L]
    nmax = rec_t.shape[0]
    fa = implicit(shape, bumps, hx + t * ex, hy + t * ey, hz + t * ez)
    if fa <= 0.0:
        return t, nrec  # starts inside or on the surface
    if nrec < nmax:
        rec_t[nrec] = t
        rec_f[nrec] = fa
        nrec += 1
    omega = 1.6
    ta = t
    while True:
        base = fa / L
        step = omega * base
        if step < min_step:
            step = min_step
        tb = ta + step
        if tb > tend:
            tb = tend
        fb = implicit(shape, bumps, hx + tb * ex, hy + tb * ey, hz + tb * ez)
        if fb <= 0.0:
            if omega > 1.0 and tb - ta > base:
                lo = ta + base
                hi = tb + fb / L
                if hi - lo > min_step:
                    omega = 1.0
                    flo = implicit(shape, bumps, hx + lo * ex, hy + lo * ey, hz + lo * ez)
                    if flo > 0.0:
                        ta = lo
                        fa = flo
                        if nrec < nmax:
                            rec_t[nrec] = ta
                            rec_f[nrec] = fa
                            nrec += 1
                        continue
                    tb = lo
                    fb = flo
            break
        if omega > 1.0 and tb - fb / L > ta + base + min_step:
            omega = 1.0  # safe spheres do not overlap: step again from ta without relaxation
            continue
        if nrec < nmax:
            rec_t[nrec] = tb
            rec_f[nrec] = fb
            nrec += 1
        if tb >= tend:
            return -1.0, nrec
        ta = tb
        fa = fb
    if any_hit:
        return tb, nrec
    side = 0
    tr = tb
    for _ in range(100):
        tr = (ta * fb - tb * fa) / (fb - fa)
        fr = implicit(shape, bumps, hx + tr * ex, hy + tr * ey, hz + tr * ez)
        if fr > 0.0:
            ta = tr
            fa = fr
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            tb = tr
            fb = fr
            if side == -1:
                fa *= 0.5
            side = -1
        if tb - ta < tol or fr == 0.0:
            break
    return tr, nrec


@njit(cache=True, nogil=True, fastmath=False)
def cast_ray_record(shape, bumps, ox, oy, oz, dx, dy, dz, tmin, tmax, min_step, rec_t, rec_f, any_hit=False):
    """:func:`cast_ray` that records its safe spheres (t, F) for :func:`cast_ray_guided`; returns (t, n).

    ``any_hit``: stop at the first bracketed crossing (t not refined; for shadow rays)."""
    hx, hy, hz = to_head(shape, ox, oy, oz)
    ex, ey, ez = rot_to_head(shape, dx, dy, dz)
    t0, t1 = _sphere_entry(shape, hx, hy, hz, ex, ey, ez)
    if t1 < tmin or t0 > tmax or t1 < t0:
        return -1.0, 0
    return _march(
        shape, bumps, hx, hy, hz, ex, ey, ez, max(t0, tmin), min(t1, tmax), min_step, rec_t, rec_f, 0, 1e-8, any_hit
    )


@njit(cache=True, nogil=True, fastmath=False)
def cast_ray(shape, bumps, ox, oy, oz, dx, dy, dz, tmin, tmax, min_step):
    """First crossing of the surface along o + t d (object frame, |d| = 1) with tmin ≤ t ≤ tmax.

    Returns t [mm] (root to 1e-8 mm) or −1 for a miss. ``min_step`` [mm]: smallest marching step
    (a sliver thinner than this along the ray at grazing incidence may be skipped).
    """
    dummy = np.empty(0)
    t, _ = cast_ray_record(shape, bumps, ox, oy, oz, dx, dy, dz, tmin, tmax, min_step, dummy, dummy)
    return t


@njit(cache=True, nogil=True, fastmath=False)
def cast_ray_guided(
    shape,
    bumps,
    ox,
    oy,
    oz,
    dx,
    dy,
    dz,
    tmin,
    tmax,
    min_step,
    rec_t,
    rec_f,
    nrec,
    rox,
    roy,
    roz,
    rdx,
    rdy,
    rdz,
    tol=1e-8,
    any_hit=False,
):
    """:func:`cast_ray` for a ray near a recorded reference ray (origin ro, direction rd).

    The reference's safe spheres, shrunk by the distance between the rays, prove the new ray free of
    the surface up to some t; marching starts there. Same result as :func:`cast_ray` (root to ``tol``
    [mm]; ``any_hit``: hit or miss only), fewer steps.
    """
    hx, hy, hz = to_head(shape, ox, oy, oz)
    ex, ey, ez = rot_to_head(shape, dx, dy, dz)
    t0, t1 = _sphere_entry(shape, hx, hy, hz, ex, ey, ez)
    if t1 < tmin or t0 > tmax or t1 < t0:
        return -1.0
    tstart = max(t0, tmin)
    tend = min(t1, tmax)
    L = shape[S_L]
    do = np.sqrt((ox - rox) ** 2 + (oy - roy) ** 2 + (oz - roz) ** 2)
    dd = np.sqrt((dx - rdx) ** 2 + (dy - rdy) ** 2 + (dz - rdz) ** 2)
    tsafe = tstart
    for k in range(nrec):
        rad = rec_f[k] / L
        sep = do + (rec_t[k] + rad) * dd  # bound on |p(t) − p_ref(t)| over the sphere's interval
        half = rad - sep
        if half <= 0.0 or rec_t[k] - half > tsafe:
            break
        if rec_t[k] + half > tsafe:
            tsafe = rec_t[k] + half
    if tsafe > tstart:
        tsafe -= 1e-6
        if tsafe >= tend:
            return -1.0
        dummy = np.empty(0)
        t, _ = _march(shape, bumps, hx, hy, hz, ex, ey, ez, tsafe, tend, min_step, dummy, dummy, 0, tol, any_hit)
        if t < 0.0 or t > tsafe:
            return t
    dummy = np.empty(0)
    t, _ = _march(shape, bumps, hx, hy, hz, ex, ey, ez, tstart, tend, min_step, dummy, dummy, 0, tol, any_hit)
    return t


@njit(cache=True, nogil=True, fastmath=False)
def normal_at(shape, bumps, x, y, z):
    """Unit outward normal at an object point (object frame)."""
    hx, hy, hz = to_head(shape, x, y, z)
    _, gx, gy, gz = implicit_grad(shape, bumps, hx, hy, hz)
    n = np.sqrt(gx * gx + gy * gy + gz * gz)
    return rot_to_object(shape, gx / n, gy / n, gz / n)


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _intersect_many(shape, bumps, orig, dirs, tmin, tmax, min_step):
    n = orig.shape[0]
    t = np.empty(n)
    for i in prange(n):
        t[i] = cast_ray(
            shape, bumps, orig[i, 0], orig[i, 1], orig[i, 2], dirs[i, 0], dirs[i, 1], dirs[i, 2], tmin, tmax, min_step
        )
    return t


@njit(cache=True, nogil=True, fastmath=False)
def _normals_many(shape, bumps, pts):
    n = pts.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        a, b, c = normal_at(shape, bumps, pts[i, 0], pts[i, 1], pts[i, 2])
        out[i, 0] = a
        out[i, 1] = b
        out[i, 2] = c
    return out


@njit(cache=True, nogil=True, fastmath=False)
def _radial_point(shape, bumps, x, y, z):
    """Head frame: the surface point on the ray from the centre through (x, y, z)."""
    px = x - shape[S_C]
    py = y - shape[S_C + 1]
    pz = z - shape[S_C + 2]
    rho = np.sqrt(px * px + py * py + pz * pz)
    ux = px / rho
    uy = py / rho
    uz = pz / rho
    r = radius(shape, bumps, ux, uy, uz)
    return shape[S_C] + r * ux, shape[S_C + 1] + r * uy, shape[S_C + 2] + r * uz


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _closest_many(shape, bumps, pts, tol_mm, max_iter):
    """Closest surface points (object frame) and signed distances; status 0 = converged."""
    n = pts.shape[0]
    out = np.empty((n, 3))
    dist = np.empty(n)
    status = np.zeros(n, dtype=np.int8)
    for i in prange(n):
        px, py, pz = to_head(shape, pts[i, 0], pts[i, 1], pts[i, 2])
        qx, qy, qz = _radial_point(shape, bumps, px, py, pz)
        ok = False
        for _ in range(max_iter):
            _, gx, gy, gz = implicit_grad(shape, bumps, qx, qy, qz)
            g = np.sqrt(gx * gx + gy * gy + gz * gz)
            nx = gx / g
            ny = gy / g
            nz = gz / g
            dx = px - qx
            dy = py - qy
            dz = pz - qz
            dn = dx * nx + dy * ny + dz * nz
            # tangential residual of p − q
            tx = dx - dn * nx
            ty = dy - dn * ny
            tz = dz - dn * nz
            tres = np.sqrt(tx * tx + ty * ty + tz * tz)
            if tres < tol_mm:
                ok = True
                break
            # move to the tangent-plane foot of p, then back onto the surface radially
            qx, qy, qz = _radial_point(shape, bumps, qx + tx, qy + ty, qz + tz)
        _, gx, gy, gz = implicit_grad(shape, bumps, qx, qy, qz)
        d = np.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
        s = (px - qx) * gx + (py - qy) * gy + (pz - qz) * gz
        dist[i] = d if s >= 0.0 else -d
        ox, oy, oz = rot_to_object(shape, qx, qy, qz)
        out[i, 0] = ox + shape[S_T]
        out[i, 1] = oy + shape[S_T + 1]
        out[i, 2] = oz + shape[S_T + 2]
        if not ok:
            status[i] = 1
    return out, dist, status


@njit(cache=True, nogil=True, fastmath=False)
def _radius_many(shape, bumps, dirs):
    n = dirs.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = radius(shape, bumps, dirs[i, 0], dirs[i, 1], dirs[i, 2])
    return out


@njit(cache=True, nogil=True, fastmath=False)
def _slope_many(shape, bumps, dirs):
    """|tangential gradient of r| / r for unit directions (bounds |dF/dt| − 1 outside the surface)."""
    n = dirs.shape[0]
    out = np.empty(n)
    for i in range(n):
        ux, uy, uz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        r, gx, gy, gz = radius_grad(shape, bumps, ux, uy, uz)
        gu = gx * ux + gy * uy + gz * uz
        tx = gx - gu * ux
        ty = gy - gu * uy
        tz = gz - gu * uz
        out[i] = np.sqrt(tx * tx + ty * ty + tz * tz) / r
    return out


def fibonacci_directions(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (Fibonacci sphere), (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


# --------------------------------------------------------------------------------------------


def _as_points(a, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name}: expected an array of shape (n, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name}: contains non-finite values")
    return arr


@dataclass(frozen=True, eq=False)
class DummyHead:
    """Analytic dummy head (all lengths in mm, angles in rad); see the module docstring.

    centre_mm: ellipsoid centre in the head frame. semi_axes_mm: ellipsoid semi-axes (x: half width,
    y: half depth, z: half height) before the features are added (≈ 160 × 190 × 220 mm overall).
    features: the bumps and dents. mouth_open: 0 (closed) … 1 (open), a smooth non-rigid deformation
    (lower lip and chin move down, a dent opens between the lips). rotation, translation_mm: rigid
    pose, object point = R · p_head + t.
    """

    centre_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    semi_axes_mm: tuple[float, float, float] = (76.0, 86.0, 105.0)
    features: tuple[Feature, ...] = DEFAULT_FEATURES
    mouth_open: float = 0.0
    rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        for name in ("centre_mm", "semi_axes_mm", "translation_mm"):
            v = tuple(float(x) for x in np.asarray(getattr(self, name), float).ravel())
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise InputError(f"DummyHead.{name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if min(self.semi_axes_mm) <= 10.0:
            raise InputError(f"DummyHead.semi_axes_mm must be > 10 mm, got {self.semi_axes_mm}")
        R = np.asarray(self.rotation, float).reshape(-1)
        if R.size != 9:
            raise InputError("DummyHead.rotation: expected 9 numbers (3×3 row-major)")
        R = R.reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InputError("DummyHead.rotation is not a proper rotation matrix")
        object.__setattr__(self, "rotation", tuple(float(x) for x in R.ravel()))
        m = float(self.mouth_open)
        if not (0.0 <= m <= 1.0):
            raise InputError(f"DummyHead.mouth_open must be in [0, 1], got {self.mouth_open}")
        object.__setattr__(self, "mouth_open", m)
        feats = tuple(f if isinstance(f, Feature) else Feature(**f) for f in self.features)
        object.__setattr__(self, "features", feats)
        object.__setattr__(self, "_cache", {})
        bumps = _bump_table(feats, m)
        shape = np.zeros(N_SHAPE)
        shape[S_C : S_C + 3] = self.centre_mm
        shape[S_IA : S_IA + 3] = 1.0 / np.asarray(self.semi_axes_mm) ** 2
        shape[S_R : S_R + 9] = R.ravel()
        shape[S_T : S_T + 3] = self.translation_mm
        dirs = fibonacci_directions(100_000)
        r = _radius_many(shape, bumps, dirs)
        if r.min() <= 5.0:
            raise InputError("DummyHead: features make the radius non-positive somewhere")
        slope = _slope_many(shape, bumps, dirs)
        shape[S_L] = math.sqrt(1.0 + (1.15 * float(slope.max())) ** 2)  # |∇F| = √(1 + (|∇ₜr|/ρ)²)
        shape[S_RB] = float(r.max()) * 1.02 + 1.0
        shape.setflags(write=False)
        bumps.setflags(write=False)
        self._cache["shape"] = shape
        self._cache["bumps"] = bumps

    # --- kernels' data ------------------------------------------------------------------------
    @property
    def shape_vector(self) -> np.ndarray:
        """Packed float64 vector for the numba kernels of this module (read-only)."""
        return self._cache["shape"]

    @property
    def bump_table(self) -> np.ndarray:
        """(n_bumps, 14) float64 table for the numba kernels (read-only)."""
        return self._cache["bumps"]

    @property
    def bounding_radius_mm(self) -> float:
        return float(self.shape_vector[S_RB])

    @property
    def rotation_matrix(self) -> np.ndarray:
        return np.asarray(self.rotation).reshape(3, 3)

    @property
    def centre_object_mm(self) -> np.ndarray:
        """The star centre in the object frame [mm]."""
        return self.rotation_matrix @ np.asarray(self.centre_mm) + np.asarray(self.translation_mm)

    def replace(self, **changes) -> DummyHead:
        return replace(self, **changes)

    def with_pose(self, rotation, translation_mm) -> DummyHead:
        """A copy with pose (3×3 rotation head → object, translation [mm])."""
        return self.replace(rotation=tuple(np.asarray(rotation, float).ravel()), translation_mm=tuple(translation_mm))

    def rest(self) -> DummyHead:
        """The undeformed head at the identity pose (material reference of the motion frames)."""
        return self.replace(mouth_open=0.0, rotation=DummyHead.rotation, translation_mm=(0.0, 0.0, 0.0))

    # --- geometry ------------------------------------------------------------------------------
    def intersect(self, origins, directions, tmin: float = 0.0, tmax: float = 1e9, min_step_mm: float = 0.05):
        """Ray casting: first surface crossing of o + t d; returns (t (n,) [mm], hit bool (n,)).

        ``directions`` are normalised here. t is exact to 1e-8 mm where hit; 0 where not. A ray that
        starts inside the head (or on it) hits at t = tmin.
        """
        o = _as_points(origins, "origins")
        d = _as_points(directions, "directions")
        if o.shape[0] != d.shape[0]:
            if o.shape[0] == 1:
                o = np.repeat(o, d.shape[0], axis=0)
            else:
                raise InputError(f"origins ({o.shape[0]}) and directions ({d.shape[0]}) differ in length")
        nrm = np.linalg.norm(d, axis=1)
        if (nrm < 1e-12).any():
            raise InputError("directions: zero-length direction")
        d = np.ascontiguousarray(d / nrm[:, None])
        if not (min_step_mm > 0):
            raise InputError("min_step_mm must be > 0")
        t = _intersect_many(self.shape_vector, self.bump_table, o, d, float(tmin), float(tmax), float(min_step_mm))
        hit = t >= 0.0
        return np.where(hit, t, 0.0), hit

    def normals(self, points) -> np.ndarray:
        """Unit outward normals (n, 3) of the implicit function at (near-surface) object points."""
        return _normals_many(self.shape_vector, self.bump_table, _as_points(points, "points"))

    def _closest(self, points, tol_mm=1e-9, max_iter=200):
        pts = _as_points(points, "points")
        q, d, status = _closest_many(self.shape_vector, self.bump_table, pts, float(tol_mm), int(max_iter))
        return q, d, status

    def closest_points(self, points) -> np.ndarray:
        """Closest surface points (n, 3) [mm] (converged to 1e-9 mm in the tangent direction)."""
        q, _, status = self._closest(points)
        if status.any():
            raise InputError(f"closest_points: {int(status.sum())} points too far from the surface to converge")
        return q

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance (n,) [mm] to the surface, positive outside; accurate to 1e-6 mm near it."""
        _, d, status = self._closest(points)
        if status.any():
            raise InputError(f"signed_distance: {int(status.sum())} points too far from the surface to converge")
        return d

    def implicit_value(self, points) -> np.ndarray:
        """F(p) = |p − c| − r(u) [mm] (radial, not Euclidean, distance), positive outside."""
        pts = _as_points(points, "points")
        R = self.rotation_matrix
        ph = (pts - np.asarray(self.translation_mm)) @ R - np.asarray(self.centre_mm)
        rho = np.linalg.norm(ph, axis=1)
        r = _radius_many(self.shape_vector, self.bump_table, np.ascontiguousarray(ph / rho[:, None]))
        return rho - r

    def surface_points(self, directions) -> np.ndarray:
        """Surface points (n, 3) [mm, object frame] along unit head-frame directions from the centre."""
        d = _as_points(directions, "directions")
        d = np.ascontiguousarray(d / np.linalg.norm(d, axis=1)[:, None])
        r = _radius_many(self.shape_vector, self.bump_table, d)
        ph = np.asarray(self.centre_mm) + r[:, None] * d
        return ph @ self.rotation_matrix.T + np.asarray(self.translation_mm)

    def head_directions(self, points) -> np.ndarray:
        """Unit head-frame directions (n, 3) from the centre to object points (material coordinates)."""
        pts = _as_points(points, "points")
        ph = (pts - np.asarray(self.translation_mm)) @ self.rotation_matrix - np.asarray(self.centre_mm)
        return ph / np.linalg.norm(ph, axis=1)[:, None]

    def sample_surface(self, n: int, seed: int = 0) -> np.ndarray:
        """n random surface points (n, 3) [mm], uniform in area (rejection on dA/dΩ = r² / (n·u))."""
        n = int(n)
        if n < 0:
            raise InputError(f"sample_surface: n must be >= 0, got {n}")
        rng = np.random.default_rng(seed)
        out = []
        got = 0
        wmax = None
        while got < n:
            m = max(1024, 2 * (n - got))
            d = rng.standard_normal((m, 3))
            d /= np.linalg.norm(d, axis=1)[:, None]
            p = self.surface_points(d)
            nn = self.normals(p)
            u = d @ self.rotation_matrix.T
            r = _radius_many(self.shape_vector, self.bump_table, np.ascontiguousarray(d))
            w = r**2 / np.clip(np.einsum("ij,ij->i", nn, u), 1e-3, None)
            if wmax is None:
                wmax = 1.2 * w.max()
            keep = rng.random(m) * wmax < w
            out.append(p[keep])
            got += int(keep.sum())
        return np.concatenate(out)[:n]

    def principal_curvatures(self, points, h_mm: float = 1e-3) -> np.ndarray:
        """Principal curvatures (n, 2) [1/mm] of the implicit surface (finite differences of the normal)."""
        pts = _as_points(points, "points")
        nrm = self.normals(pts)
        out = np.empty((len(pts), 2))
        for i, (p, nv) in enumerate(zip(pts, nrm)):
            a = np.cross(nv, [1.0, 0.0, 0.0] if abs(nv[0]) < 0.9 else [0.0, 1.0, 0.0])
            a /= np.linalg.norm(a)
            b = np.cross(nv, a)
            J = np.empty((2, 2))
            for j, t in enumerate((a, b)):
                dn = (self.normals(p + h_mm * t)[0] - self.normals(p - h_mm * t)[0]) / (2 * h_mm)
                J[:, j] = (dn @ a, dn @ b)
            out[i] = np.sort(np.linalg.eigvals(0.5 * (J + J.T)).real)
        return out

    # --- I/O -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("_cache", None)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, d: dict) -> DummyHead:
        try:
            d = dict(d)
            d["features"] = tuple(Feature(**f) for f in d.get("features", []))
            return cls(**d)
        except TypeError as exc:
            raise InputError(f"DummyHead: bad parameters ({exc})") from None

    @classmethod
    def from_json(cls, text: str) -> DummyHead:
        return cls.from_dict(json.loads(text))
