"""Point-to-surface distances of reference points to a measured point cloud (thesis §6.3.2).

Three methods, all per reference point, all in millimetres:

- ``"3nn"`` — the thesis's method (§6.3.2, figs. 6.10–6.11), exactly: the signed distance to the
  plane through the three closest measured points (only a triple that defines no plane, collinear to
  machine precision as ties on a regular grid can be, takes the next closest point instead);
- ``"3nn-robust"`` — a variant, not the thesis's: triangles of the closest points whose smallest angle
  is too small or whose normal is tilted from the local 12-neighbour PCA normal are skipped for the
  next closest triple. The selection prefers triangles that lie along the surface and so changes the
  reported distances: 1.6× smaller mean |d| than the thesis's on the demo's 1-pixel cloud, up to 12× smaller
  on clouds sampled in rows, slightly larger where the noise is large against the spacing (docs/compare.md,
  ``bench/compare_3nn.py``): use it to look at a surface, never to report an accuracy as the thesis's;
- ``"mesh"`` — the closest point on a 2.5-D mesh (Delaunay triangulation of the cloud projected on
  its best-fit plane, long edges removed; or faces given by the caller);
- ``"plane"`` — the distance to a least-squares plane through the k nearest measured points;
- ``"quadric"`` — the distance to a least-squares quadric of the k nearest points (second order;
  used by the ICP, where plane facets would bias the alignment on curved surfaces).

Sign convention (as deviation reports, "measured minus reference"): d = (q − p)·n, where p is the
reference point, q its foot on the measured surface and n the measured surface's normal oriented
towards the viewer (the cameras). d > 0: the measured surface lies in front of the reference.

Every point carries a status code (:data:`STATUS_OK`, :data:`STATUS_DEGENERATE`,
:data:`STATUS_OUTSIDE`); distances of points that are not OK must not enter the statistics.
The facet-approximation error of fig. 6.12 is :func:`facet_error_mm`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import Delaunay, cKDTree

from dapuzzo_nb.errors import InputError

STATUS_OK = 0
STATUS_DEGENERATE = 1  # no well-shaped local support (e.g. all neighbours collinear)
STATUS_OUTSIDE = 2  # the reference point lies beyond the measured cloud's footprint
STATUS_NAMES = {STATUS_OK: "ok", STATUS_DEGENERATE: "degenerate", STATUS_OUTSIDE: "outside"}
METHODS = ("3nn", "3nn-robust", "mesh", "plane", "quadric")
#: smallest-angle sine below which three points define no plane (collinear to machine precision)
COLLINEAR_SINE = 1e-9


@dataclass(frozen=True)
class PointDistances:
    """Per reference point: signed distance d [mm], foot point on the measured surface [mm],
    oriented unit normal there, lateral offset from the local support [mm], status code."""

    method: str
    distance_mm: np.ndarray  # (n,) signed; NaN where degenerate, kept (for inspection) where outside
    foot_mm: np.ndarray  # (n, 3)
    normal: np.ndarray  # (n, 3)
    lateral_mm: np.ndarray  # (n,)
    status: np.ndarray  # (n,) int8

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the points whose distance is valid."""
        return self.status == STATUS_OK

    @property
    def n_ok(self) -> int:
        return int(np.count_nonzero(self.ok))


# ---------------------------------------------------------------- validation helpers


def as_points(xyz, name: str, min_points: int = 1) -> np.ndarray:
    """Return ``xyz`` as a C-contiguous (n, 3) float64 array or raise InputError naming ``name``."""
    try:
        a = np.ascontiguousarray(xyz, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot read as an (n, 3) array of coordinates in mm ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected an (n, 3) array of coordinates in mm, got shape {a.shape}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{name}: {int(bad.sum())} of {len(a)} points have NaN or infinite coordinates "
            f"(first at row {first}); remove them before comparing"
        )
    if len(a) < min_points:
        raise InputError(f"{name}: needs at least {min_points} points, got {len(a)}")
    return a


def facet_error_mm(spacing_mm: float, radius_mm: float) -> float:
    """Error of approximating a curved surface of radius r by facets of side l (fig. 6.12, §6.3.2):
    e = r (1 − cos asin(l / 2r)) [mm]. Thesis: l = 0.5 mm, r = 5 mm → 0.006 mm ("0.01 mm")."""
    if not (spacing_mm >= 0 and math.isfinite(spacing_mm)):
        raise InputError(f"spacing_mm must be a finite value >= 0, got {spacing_mm}")
    if not (radius_mm > 0 and math.isfinite(radius_mm)):
        raise InputError(f"radius_mm must be a finite value > 0, got {radius_mm}")
    if spacing_mm > 2 * radius_mm:
        raise InputError(f"spacing_mm {spacing_mm} exceeds the diameter 2r = {2 * radius_mm} mm")
    return radius_mm * (1.0 - math.cos(math.asin(spacing_mm / (2.0 * radius_mm))))


def cloud_spacing_mm(xyz, *, tree: cKDTree | None = None) -> float:
    """Typical distance between adjacent measured points: the median nearest-neighbour distance [mm]."""
    pts = as_points(xyz, "cloud", min_points=2)
    tree = tree if tree is not None else cKDTree(pts)
    d, _ = tree.query(pts, k=2)
    return float(np.median(d[:, 1]))


def cloud_roughness_mm(xyz, *, k: int = 20, n_sample: int = 2000, seed: int = 0) -> float:
    """The cloud's own scatter about its local surface [mm]: the mean distance of a sample of its points to
    the least-squares quadric of their ``k`` closest *other* points (the sample is left out of the fit).
    A reference that fits the cloud leaves alignment residuals of about this size or less."""
    pts = as_points(xyz, "cloud", min_points=4 * k)
    rng = np.random.default_rng(seed)
    m = max(1, min(int(n_sample), len(pts) // 10))
    idx = rng.choice(len(pts), m, replace=False)
    rest = np.ones(len(pts), bool)
    rest[idx] = False
    pd_ = point_distances(pts[idx], pts[rest], method="quadric", k=k)
    d = np.abs(pd_.distance_mm[pd_.ok])
    return float(d.mean()) if len(d) else float("nan")


def best_fit_plane(xyz) -> tuple[np.ndarray, np.ndarray]:
    """Centroid [mm] and unit normal (least-variance axis) of the least-squares plane of ``xyz``."""
    pts = as_points(xyz, "points", min_points=3)
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[2].copy()


def viewing_side(xyz) -> np.ndarray:
    """Unit vector along the cloud's best-fit-plane normal pointing to its convex side.

    For a face or head measured by cameras in front of it, that is the side of the cameras: the
    height h above the plane decreases with the squared in-plane radius (fit h = a + b ρ², b < 0).
    """
    pts = as_points(xyz, "cloud", min_points=6)
    c, n = best_fit_plane(pts)
    rel = pts - c
    h = rel @ n
    rho2 = np.einsum("ij,ij->i", rel, rel) - h * h
    A = np.column_stack([np.ones_like(rho2), rho2])
    coef, *_ = np.linalg.lstsq(A, h, rcond=None)
    return -n if coef[1] > 0 else n


def _orientation(xyz, towards) -> np.ndarray:
    if towards is None:
        return viewing_side(xyz)
    t = np.asarray(towards, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.isfinite(t).all() or np.linalg.norm(t) == 0:
        raise InputError(f"towards: expected a non-zero 3-vector (viewing direction), got {towards!r}")
    return t / np.linalg.norm(t)


# ---------------------------------------------------------------- kernels


@njit(cache=True, nogil=True, fastmath=False)
def _neighbourhood_pca(xyz, idx, cov):
    """Centroid (cx, cy, cz), radius [mm] and eigen-decomposition (w ascending, v columns) of the points
    ``xyz[idx]``; ``cov`` (3, 3) is scratch."""
    k = idx.shape[0]
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for j in range(k):
        q = idx[j]
        cx += xyz[q, 0]
        cy += xyz[q, 1]
        cz += xyz[q, 2]
    cx /= k
    cy /= k
    cz /= k
    for a in range(3):
        for b in range(3):
            cov[a, b] = 0.0
    rad = 0.0
    for j in range(k):
        q = idx[j]
        dx = xyz[q, 0] - cx
        dy = xyz[q, 1] - cy
        dz = xyz[q, 2] - cz
        rad = max(rad, math.sqrt(dx * dx + dy * dy + dz * dz))
        cov[0, 0] += dx * dx
        cov[0, 1] += dx * dy
        cov[0, 2] += dx * dz
        cov[1, 1] += dy * dy
        cov[1, 2] += dy * dz
        cov[2, 2] += dz * dz
    cov[1, 0] = cov[0, 1]
    cov[2, 0] = cov[0, 2]
    cov[2, 1] = cov[1, 2]
    w, v = np.linalg.eigh(cov)
    return cx, cy, cz, rad, w, v


@njit(cache=True, nogil=True, fastmath=False)
def _normals_kernel(xyz, nbr, towards):
    """Unit normals from the PCA of k neighbours, oriented so that n·towards >= 0."""
    n = xyz.shape[0]
    out = np.empty((n, 3))
    cov = np.empty((3, 3))
    for i in range(n):
        _, _, _, _, _, v = _neighbourhood_pca(xyz, nbr[i], cov)
        nx = v[0, 0]
        ny = v[1, 0]
        nz = v[2, 0]
        if nx * towards[0] + ny * towards[1] + nz * towards[2] < 0.0:
            nx = -nx
            ny = -ny
            nz = -nz
        out[i, 0] = nx
        out[i, 1] = ny
        out[i, 2] = nz
    return out


@njit(cache=True, nogil=True, fastmath=False)
def _plane_result(i, ref, ax, ay, az, nx, ny, nz, n0, max_lateral, d, foot, nrm, lat, status):
    """Reference point i against the plane through (ax, ay, az) with unit normal n, turned to the side of the cloud
    normal n0 (3,): its signed distance d (minus its height above the plane along the turned normal), the foot of
    the perpendicular, the normal, the lateral offset from (ax, ay, az) within the plane, and status 2 where that
    exceeds max_lateral, else 0. Shared by the "3nn" and the plane-fit kernels."""
    if nx * n0[0] + ny * n0[1] + nz * n0[2] < 0.0:
        nx = -nx
        ny = -ny
        nz = -nz
    px = ref[i, 0] - ax
    py = ref[i, 1] - ay
    pz = ref[i, 2] - az
    s = px * nx + py * ny + pz * nz  # p above the plane by s
    lx = px - s * nx
    ly = py - s * ny
    lz = pz - s * nz
    _write_result(i, ref, s, nx, ny, nz, math.sqrt(lx * lx + ly * ly + lz * lz), max_lateral, d, foot, nrm, lat, status)


@njit(cache=True, nogil=True, fastmath=False)
def _write_result(i, ref, above, ex, ey, ez, lateral, max_lateral, d, foot, nrm, lat, status):
    """The results of reference point i, which lies ``above`` the surface along its unit normal (ex, ey, ez) and
    ``lateral`` from the local fit's centre: d = −above, the foot of the perpendicular, the normal, the lateral
    offset and status 2 where it exceeds max_lateral, else 0 (the plane and the quadric kernels)."""
    d[i] = -above
    foot[i, 0] = ref[i, 0] - above * ex
    foot[i, 1] = ref[i, 1] - above * ey
    foot[i, 2] = ref[i, 2] - above * ez
    nrm[i, 0] = ex
    nrm[i, 1] = ey
    nrm[i, 2] = ez
    lat[i] = lateral
    status[i] = 2 if lateral > max_lateral else 0


@njit(cache=True, nogil=True, fastmath=False)
def _three_nn_kernel(ref, xyz, nbr, normals, min_sine, min_cos, max_lateral):
    """Distance to the plane through the nearest measured point and the next two neighbours that form a
    triangle whose smallest angle has a sine >= min_sine and whose normal is within acos(min_cos) of the
    local cloud normal. "3nn" (the thesis) calls it with min_sine = COLLINEAR_SINE and min_cos = 0 (the
    three closest points unless they define no plane); "3nn-robust" with its selection thresholds."""
    m = ref.shape[0]
    k = nbr.shape[1]
    d = np.full(m, np.nan)
    foot = np.full((m, 3), np.nan)
    nrm = np.full((m, 3), np.nan)
    lat = np.full(m, np.nan)
    status = np.full(m, 1, dtype=np.int8)
    for i in range(m):
        i0 = nbr[i, 0]
        ax = xyz[i0, 0]
        ay = xyz[i0, 1]
        az = xyz[i0, 2]
        found = False
        nx = 0.0
        ny = 0.0
        nz = 0.0
        for j1 in range(1, k - 1):
            i1 = nbr[i, j1]
            ux = xyz[i1, 0] - ax
            uy = xyz[i1, 1] - ay
            uz = xyz[i1, 2] - az
            lu = math.sqrt(ux * ux + uy * uy + uz * uz)
            if lu == 0.0:
                continue
            for j2 in range(j1 + 1, k):
                i2 = nbr[i, j2]
                vx = xyz[i2, 0] - ax
                vy = xyz[i2, 1] - ay
                vz = xyz[i2, 2] - az
                lv = math.sqrt(vx * vx + vy * vy + vz * vz)
                wx = vx - ux
                wy = vy - uy
                wz = vz - uz
                lw = math.sqrt(wx * wx + wy * wy + wz * wz)
                if lv == 0.0 or lw == 0.0:
                    continue
                cx = uy * vz - uz * vy
                cy = uz * vx - ux * vz
                cz = ux * vy - uy * vx
                twice_area = math.sqrt(cx * cx + cy * cy + cz * cz)
                # smallest angle is opposite the shortest side: sin = 2A / (product of other two)
                lmin = min(lu, min(lv, lw))
                lmax = max(lu, max(lv, lw))
                lmid = lu + lv + lw - lmin - lmax
                if twice_area / (lmid * lmax) >= min_sine:
                    nx = cx / twice_area
                    ny = cy / twice_area
                    nz = cz / twice_area
                    # a noisy triple can span a plane across the surface: require agreement with
                    # the cloud's local (k-neighbour PCA) normal at the nearest point
                    if abs(nx * normals[i0, 0] + ny * normals[i0, 1] + nz * normals[i0, 2]) >= min_cos:
                        found = True
                        break
            if found:
                break
        if not found:
            continue
        _plane_result(i, ref, ax, ay, az, nx, ny, nz, normals[i0], max_lateral, d, foot, nrm, lat, status)
    return d, foot, nrm, lat, status


@njit(cache=True, nogil=True, fastmath=False)
def _plane_fit_kernel(ref, xyz, nbr, normals, max_lateral):
    """Distance to the least-squares plane of the k nearest measured points."""
    m = ref.shape[0]
    d = np.full(m, np.nan)
    foot = np.full((m, 3), np.nan)
    nrm = np.full((m, 3), np.nan)
    lat = np.full(m, np.nan)
    status = np.full(m, 1, dtype=np.int8)
    cov = np.empty((3, 3))
    for i in range(m):
        cx, cy, cz, rad, w, v = _neighbourhood_pca(xyz, nbr[i], cov)
        if w[1] <= 1e-6 * w[2] or w[2] <= 0.0:  # neighbours (nearly) collinear
            continue
        nx = v[0, 0]
        ny = v[1, 0]
        nz = v[2, 0]
        i0 = nbr[i, 0]
        _plane_result(i, ref, cx, cy, cz, nx, ny, nz, normals[i0], max_lateral, d, foot, nrm, lat, status)
    return d, foot, nrm, lat, status


@njit(cache=True, nogil=True, fastmath=False)
def _quadric_kernel(ref, xyz, nbr, normals, max_lateral):
    """Distance to a local quadric h = a0 + a1 u + a2 v + a3 u² + a4 uv + a5 v² fitted to the k
    nearest points in the frame of their PCA plane (second-order accurate on smooth surfaces)."""
    m = ref.shape[0]
    k = nbr.shape[1]
    d = np.full(m, np.nan)
    foot = np.full((m, 3), np.nan)
    nrm = np.full((m, 3), np.nan)
    lat = np.full(m, np.nan)
    status = np.full(m, 1, dtype=np.int8)
    cov = np.empty((3, 3))
    N = np.empty((6, 6))
    rhs = np.empty(6)
    row = np.empty(6)
    for i in range(m):
        cx, cy, cz, rad, w, v = _neighbourhood_pca(xyz, nbr[i], cov)
        if w[1] <= 1e-6 * w[2] or w[2] <= 0.0 or rad <= 0.0:
            continue
        n0 = v[0, 0]
        n1 = v[1, 0]
        n2 = v[2, 0]
        i0 = nbr[i, 0]
        if n0 * normals[i0, 0] + n1 * normals[i0, 1] + n2 * normals[i0, 2] < 0.0:
            n0 = -n0
            n1 = -n1
            n2 = -n2
        t0 = v[0, 2]
        t1 = v[1, 2]
        t2 = v[2, 2]
        s0 = n1 * t2 - n2 * t1
        s1 = n2 * t0 - n0 * t2
        s2 = n0 * t1 - n1 * t0
        for a in range(6):
            rhs[a] = 0.0
            for b in range(6):
                N[a, b] = 0.0
        for j in range(k):
            q = nbr[i, j]
            dx = (xyz[q, 0] - cx) / rad
            dy = (xyz[q, 1] - cy) / rad
            dz = (xyz[q, 2] - cz) / rad
            uu = dx * t0 + dy * t1 + dz * t2
            vv = dx * s0 + dy * s1 + dz * s2
            hh = dx * n0 + dy * n1 + dz * n2
            row[0] = 1.0
            row[1] = uu
            row[2] = vv
            row[3] = uu * uu
            row[4] = uu * vv
            row[5] = vv * vv
            for a in range(6):
                rhs[a] += row[a] * hh
                for b in range(6):
                    N[a, b] += row[a] * row[b]
        tr = 0.0
        for a in range(6):
            tr += N[a, a]
        for a in range(6):
            N[a, a] += 1e-10 * tr
        coef = np.linalg.solve(N, rhs)
        px = (ref[i, 0] - cx) / rad
        py = (ref[i, 1] - cy) / rad
        pz = (ref[i, 2] - cz) / rad
        up = px * t0 + py * t1 + pz * t2
        vp = px * s0 + py * s1 + pz * s2
        hp = px * n0 + py * n1 + pz * n2
        hs = coef[0] + coef[1] * up + coef[2] * vp + coef[3] * up * up + coef[4] * up * vp + coef[5] * vp * vp
        gu = coef[1] + 2.0 * coef[3] * up + coef[4] * vp
        gv = coef[2] + coef[4] * up + 2.0 * coef[5] * vp
        g = math.sqrt(1.0 + gu * gu + gv * gv)
        # unit normal of the quadric at (up, vp) in object axes
        ex = (-gu * t0 - gv * s0 + n0) / g
        ey = (-gu * t1 - gv * s1 + n1) / g
        ez = (-gu * t2 - gv * s2 + n2) / g
        dist = (hp - hs) / g * rad  # p above the surface by dist
        lateral = math.sqrt(up * up + vp * vp) * rad
        _write_result(i, ref, dist, ex, ey, ez, lateral, max_lateral, d, foot, nrm, lat, status)
    return d, foot, nrm, lat, status


@njit(cache=True, nogil=True, fastmath=False)
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point of triangle abc to p (Ericson, Real-Time Collision Detection §5.1.5)."""
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    apx = px - ax
    apy = py - ay
    apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx = px - bx
    bpy = py - by
    bpz = pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx = px - cx
    cpy = py - cy
    cpz = pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(cache=True, nogil=True, fastmath=False)
def _mesh_kernel(ref, verts, faces, fnormals, ptr, vf, nbr, max_lateral):
    """Closest point on the triangles incident to the k nearest vertices; signed along the face normal."""
    m = ref.shape[0]
    k = nbr.shape[1]
    d = np.full(m, np.nan)
    foot = np.full((m, 3), np.nan)
    nrm = np.full((m, 3), np.nan)
    lat = np.full(m, np.nan)
    status = np.full(m, 1, dtype=np.int8)
    for i in range(m):
        px = ref[i, 0]
        py = ref[i, 1]
        pz = ref[i, 2]
        best = np.inf
        bf = -1
        bx = 0.0
        by = 0.0
        bz = 0.0
        for j in range(k):
            vtx = nbr[i, j]
            for s in range(ptr[vtx], ptr[vtx + 1]):
                f = vf[s]
                a = faces[f, 0]
                b = faces[f, 1]
                c = faces[f, 2]
                qx, qy, qz = _closest_on_triangle(
                    px, py, pz,
                    verts[a, 0], verts[a, 1], verts[a, 2],
                    verts[b, 0], verts[b, 1], verts[b, 2],
                    verts[c, 0], verts[c, 1], verts[c, 2],
                )  # fmt: skip
                dd = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
                if dd < best:
                    best = dd
                    bf = f
                    bx = qx
                    by = qy
                    bz = qz
        if bf < 0:
            continue
        nx = fnormals[bf, 0]
        ny = fnormals[bf, 1]
        nz = fnormals[bf, 2]
        rx = px - bx
        ry = py - by
        rz = pz - bz
        s = rx * nx + ry * ny + rz * nz
        d[i] = -s
        if s * s < best:
            d[i] = -math.copysign(math.sqrt(best), s)
        foot[i, 0] = bx
        foot[i, 1] = by
        foot[i, 2] = bz
        nrm[i, 0] = nx
        nrm[i, 1] = ny
        nrm[i, 2] = nz
        lx = rx - s * nx
        ly = ry - s * ny
        lz = rz - s * nz
        lat[i] = math.sqrt(lx * lx + ly * ly + lz * lz)
        # a foot on a border edge (beyond the mesh, over a hole) is off the facet's normal line; on
        # an interior crease the sideways offset stays a fraction of the distance
        status[i] = 2 if lat[i] > max_lateral + 0.5 * abs(s) else 0
    return d, foot, nrm, lat, status


# ---------------------------------------------------------------- public functions


def estimate_normals(xyz, *, k: int = 12, towards=None, tree: cKDTree | None = None) -> np.ndarray:
    """Unit normals (n, 3) of a point cloud from the PCA of its k nearest neighbours, oriented
    towards ``towards`` (a direction; default :func:`viewing_side`)."""
    pts = as_points(xyz, "cloud", min_points=3)
    k = int(k)
    if k < 3:
        raise InputError(f"k: needs at least 3 neighbours for a normal, got {k}")
    k = min(k, len(pts))
    tree = tree if tree is not None else cKDTree(pts)
    _, nbr = tree.query(pts, k=k)
    return _normals_kernel(pts, np.ascontiguousarray(nbr, dtype=np.int64), _orientation(pts, towards))


@dataclass(frozen=True)
class Mesh25D:
    """A 2.5-D triangle mesh: vertices [mm] (n, 3), faces (f, 3) int64, unit face normals towards the viewer."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    face_normals: np.ndarray


def mesh_25d(xyz, *, faces=None, max_edge_factor: float = 4.0, towards=None) -> Mesh25D:
    """The 2.5-D mesh of a cloud: Delaunay triangulation of the points projected on their best-fit
    plane, dropping triangles with an edge longer than ``max_edge_factor`` × the median edge (holes,
    hull); or the given ``faces``. Face normals point towards ``towards`` (default the convex side)."""
    pts = as_points(xyz, "cloud", min_points=3)
    view = _orientation(pts, towards)
    if faces is None:
        c, n = best_fit_plane(pts)
        a = np.cross(n, [1.0, 0.0, 0.0])
        if np.linalg.norm(a) < 0.1:
            a = np.cross(n, [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        uv = np.column_stack([(pts - c) @ a, (pts - c) @ b])
        try:
            tri = Delaunay(uv).simplices.astype(np.int64)
        except Exception as exc:  # scipy.spatial.QhullError: flat or too few points
            raise InputError(f"cloud: cannot triangulate ({exc.__class__.__name__}: {exc})") from None
        e = np.stack(
            [
                np.linalg.norm(pts[tri[:, 1]] - pts[tri[:, 0]], axis=1),
                np.linalg.norm(pts[tri[:, 2]] - pts[tri[:, 1]], axis=1),
                np.linalg.norm(pts[tri[:, 0]] - pts[tri[:, 2]], axis=1),
            ],
            axis=1,
        )
        limit = max_edge_factor * np.median(e)
        tri = tri[e.max(axis=1) <= limit]
    else:
        tri = np.asarray(faces)
        if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
            raise InputError(f"faces: expected an (f, 3) integer array of vertex indices, got {tri.shape} {tri.dtype}")
        if len(tri) and (tri.min() < 0 or tri.max() >= len(pts)):
            raise InputError(f"faces: vertex index out of range 0..{len(pts) - 1}")
        tri = tri.astype(np.int64)
    fn = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    ln = np.linalg.norm(fn, axis=1)
    keep = ln > 0
    tri, fn, ln = tri[keep], fn[keep], ln[keep]
    if len(tri) == 0:
        raise InputError("cloud: the 2.5-D mesh has no (non-degenerate) triangles")
    fn /= ln[:, None]
    # orient each face like the vertex normals / viewer
    vn = estimate_normals(pts, k=min(12, len(pts)), towards=view)
    ref_dir = vn[tri].sum(axis=1)
    flip = np.einsum("ij,ij->i", fn, ref_dir) < 0
    fn[flip] *= -1.0
    return Mesh25D(pts, np.ascontiguousarray(tri), np.ascontiguousarray(fn))


def _vertex_faces(n_vertices: int, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=n_vertices)
    ptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, (order // 3).astype(np.int64)


def point_distances(
    reference_xyz,
    cloud_xyz,
    *,
    method: str = "3nn",
    k: int = 8,
    normals=None,
    towards=None,
    faces=None,
    mesh: Mesh25D | None = None,
    edge_factor: float = 2.0,
    min_sine: float = 0.2,
    max_tilt_deg: float = 45.0,
    spacing_mm: float | None = None,
    tree: cKDTree | None = None,
) -> PointDistances:
    """Signed distance of every reference point to the measured cloud [mm] (thesis §6.3.2).

    ``method``: ``"3nn"`` (plane through the three closest points, exactly the thesis), ``"3nn-robust"``
    (the closest well-shaped triple along the local normal: a variant with a downward bias on noisy clouds,
    see the module docstring), ``"mesh"``
    (closest point on the 2.5-D mesh, see :func:`mesh_25d`; ``faces`` optional) or ``"plane"``
    (least-squares plane of the ``k`` nearest points) or ``"quadric"`` (see the module docstring). ``k`` is also the
    candidate-neighbour count
    for 3nn and mesh. A point whose foot lies sideways more than ``edge_factor`` × the cloud spacing
    (median nearest-neighbour distance, or ``spacing_mm``; a quarter of it plus |d|/2 for the mesh) from the
    nearest point / the neighbours' centroid / the mesh is marked :data:`STATUS_OUTSIDE`: the cloud
    does not cover it (beyond the border, in a hole, or where grazing views left it sparse).
    For "3nn-robust", triangles with a smallest angle whose sine is below ``min_sine`` or tilted more than
    ``max_tilt_deg`` from the local 12-neighbour normal are skipped for the next closest triple ("3nn" uses
    the three closest points whatever their shape).
    """
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    ref = as_points(reference_xyz, "reference", min_points=1)
    pts = as_points(cloud_xyz, "cloud", min_points=3)
    k = int(k)
    if k < 3:
        raise InputError(f"k: needs at least 3 neighbours, got {k}")
    k = min(k, len(pts))
    if not edge_factor > 0:
        raise InputError(f"edge_factor must be > 0, got {edge_factor}")
    if method == "mesh":
        mesh = mesh if mesh is not None else mesh_25d(pts, faces=faces, towards=towards)
        mtree = cKDTree(mesh.vertices_mm)
        _, nbr = mtree.query(ref, k=min(k, len(mesh.vertices_mm)))
        nbr = np.ascontiguousarray(np.atleast_2d(nbr).reshape(len(ref), -1), dtype=np.int64)
        ptr, vf = _vertex_faces(len(mesh.vertices_mm), mesh.faces)
        spacing = cloud_spacing_mm(mesh.vertices_mm, tree=mtree) if spacing_mm is None else float(spacing_mm)
        # inside the mesh the closest point lies on a facet (lateral ≈ 0) or on a crease; beyond a
        # border or over a hole it lies on a border edge: allow a quarter of the 3nn/plane margin
        out = _mesh_kernel(
            ref, mesh.vertices_mm, mesh.faces, mesh.face_normals, ptr, vf, nbr, 0.25 * float(edge_factor) * spacing
        )
    else:
        tree = tree if tree is not None else cKDTree(pts)
        if normals is None:
            normals = estimate_normals(pts, k=12, towards=towards, tree=tree)
        else:
            normals = as_points(normals, "normals")
            if len(normals) != len(pts):
                raise InputError(f"normals: expected {len(pts)} rows (one per cloud point), got {len(normals)}")
        _, nbr = tree.query(ref, k=k)
        nbr = np.ascontiguousarray(np.atleast_2d(nbr).reshape(len(ref), -1), dtype=np.int64)
        if spacing_mm is None:
            spacing_mm = cloud_spacing_mm(pts, tree=tree)
        max_lat = float(edge_factor) * float(spacing_mm)
        if method == "3nn":
            # the three closest points whatever their shape; only a triple that defines no plane (collinear
            # to machine precision, e.g. ties on a regular grid) takes the next closest point instead
            out = _three_nn_kernel(ref, pts, nbr, normals, COLLINEAR_SINE, 0.0, max_lat)
        elif method == "3nn-robust":
            out = _three_nn_kernel(
                ref, pts, nbr, normals, float(min_sine), math.cos(math.radians(max_tilt_deg)), max_lat
            )
        elif method == "plane":
            out = _plane_fit_kernel(ref, pts, nbr, normals, max_lat)
        else:
            if k < 6:
                raise InputError(f"k: the quadric method needs at least 6 neighbours, got {k}")
            out = _quadric_kernel(ref, pts, nbr, normals, max_lat)
    d, foot, nrm, lat, status = out
    return PointDistances(method, d, foot, nrm, lat, status)
