"""Numba kernels of the tracker: calls of the LSM skeleton (:mod:`dapuzzo_nb.matching.lsm_kernels`) over all
points of a frame.

- :func:`extract_patches`: every point's template patch (with the frame the LSM template side needs) from one
  image, sampled at sub-pixel positions; these patches are the templates of the temporal LSM (thesis 7.1.1
  step 3): the patch of frame i in the frame-to-frame mode, the patch of the frame where the trajectory started
  in the reference mode (kept while the trajectory lasts).
- ``TEMPORAL[kind]``: temporal LSM of every point against the next frame, its template the point's own patch.
- :func:`epipolar_lines_at_depth`: the local epipolar line of each template point in a search camera at the
  depth of its current 3-D position (the spatial LSM's constraint).
"""

from __future__ import annotations

import numpy as np
from numba import literally, njit

from dapuzzo_nb import status as S
from dapuzzo_nb.camera.kernels import epipolar_line_at_depth, ray_depth
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.lsm_core import KIND_AFFINE_FORWARD, KIND_AFFINE_IC, KIND_QUADRATIC_FORWARD, KIND_QUADRATIC_IC
from dapuzzo_nb.matching.lsm_kernels import lsm_match, lsm_template_cached
from dapuzzo_nb.threads import run_chunks


def patch_half(hx: int, hy: int) -> tuple[int, int]:
    """Half sizes of a stored template patch for an LSM patch of half sizes (hx, hy): two pixels more (the
    template side reads a one-pixel frame and stays one sample inside the bilinear region)."""
    return hx + 2, hy + 2


@njit(cache=True, nogil=True, fastmath=False)
def _extract_range(img, uv, phx, phy, mode, out, ok, lo, hi):
    h, w = img.shape
    m_lo, m_hi = C.interp_margin(mode)
    for k in range(lo, hi):
        u = uv[k, 0]
        v = uv[k, 1]
        inside = (
            np.isfinite(u)
            and np.isfinite(v)
            and u - phx >= m_lo
            and v - phy >= m_lo
            and u + phx <= w - 1.0 - m_hi
            and v + phy <= h - 1.0 - m_hi
        )
        ok[k] = inside
        if not inside:
            continue
        integer = u == np.floor(u) and v == np.floor(v) and mode != C.INTERP_BSPLINE3
        for i in range(2 * phy + 1):
            for j in range(2 * phx + 1):
                if integer:
                    out[k, i, j] = img[np.uint64(int(v) - phy + i), np.uint64(int(u) - phx + j)]  # inside: unsigned
                elif mode == C.INTERP_BILINEAR:
                    out[k, i, j] = C.bilinear_fast(img, u + (j - phx), v + (i - phy))
                else:
                    out[k, i, j] = C.sample(img, u + (j - phx), v + (i - phy), mode)


def extract_patches(image, uv, half_xy, interpolation_code: int = C.INTERP_BILINEAR):
    """Patches (n, 2·phy+1, 2·phx+1) of ``image`` (kernel representation) centred on ``uv`` (n, 2) [px] with
    ``half_xy`` = :func:`patch_half` of the LSM patch, and a mask (n,) of the points whose patch lies inside."""
    phx, phy = half_xy
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    n = len(uv)
    out = np.zeros((n, 2 * phy + 1, 2 * phx + 1))
    ok = np.zeros(n, np.bool_)
    run_chunks(
        lambda lo, hi: _extract_range(image, uv, int(phx), int(phy), int(interpolation_code), out, ok, lo, hi),
        n,
        min_chunk=512,
    )
    return out, ok


@njit(nogil=True, inline="always", fastmath=False)
def _temporal_range(kind, patches, slots, search, init, cfg, out, lo, hi, ws, h0, h0_ok):
    epi = np.zeros(4)
    tc = float(cfg.half_x + 2)  # the patch centre in the stored patch (see patch_half)
    tr = float(cfg.half_y + 2)
    for k in range(lo, hi):
        s = slots[k]
        st = lsm_template_cached(kind, C.sub_view(patches, s), tc, tr, cfg, ws, C.sub_view(h0, s), h0_ok[s])
        ok = C.sub_view(out, k)  # rows without reference counting (lsm_core.sub_view)
        if st != S.OK:
            C.fail_out(ok, st)
            continue
        h0_ok[s] = h0.shape[1] > 0
        lsm_match(kind, search, C.sub_view(init, k), cfg, epi, ok, ws)


@njit(nogil=True, inline="always", fastmath=False)
def _temporal(kind, patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok):
    ws = np.empty(C.workspace_size(max(1, cfg.half_x), max(1, cfg.half_y)))
    _temporal_range(kind, patches, slots, search, init, cfg, out, lo, hi, ws, h0, h0_ok)


@njit(cache=True, nogil=True, fastmath=False)
def _temporal_affine_ic(patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok):
    _temporal(literally(KIND_AFFINE_IC), patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok)


@njit(cache=True, nogil=True, fastmath=False)
def _temporal_affine_forward(patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok):
    _temporal(literally(KIND_AFFINE_FORWARD), patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok)


@njit(cache=True, nogil=True, fastmath=False)
def _temporal_quadratic_ic(patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok):
    _temporal(literally(KIND_QUADRATIC_IC), patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok)


@njit(cache=True, nogil=True, fastmath=False)
def _temporal_quadratic_forward(patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok):
    _temporal(literally(KIND_QUADRATIC_FORWARD), patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok)


#: kernel kind → temporal LSM entry (patches (m, ph, pw), slots (n,) the patch of each point, search image, init
#: (n, 14), cfg, out (n, N_OUT), lo, hi, h0 (m, c) the patches' Hessian cache (c = 0: none), h0_ok (m,) where it
#: holds one)
TEMPORAL = {
    KIND_AFFINE_IC: _temporal_affine_ic,
    KIND_AFFINE_FORWARD: _temporal_affine_forward,
    KIND_QUADRATIC_IC: _temporal_quadratic_ic,
    KIND_QUADRATIC_FORWARD: _temporal_quadratic_forward,
}


def temporal_lsm(kind: int, patches, search, init, cfg, slots=None, pool=None, camera: int = 0) -> np.ndarray:
    """Temporal LSM of every point against ``search``, its template its own patch ``patches[slots[k]]`` (default
    ``patches[k]``); kernel output rows (n, N_OUT). With ``pool`` (a :class:`PatchPool` whose camera ``camera``
    holds ``patches``), the constant Hessian of the IC kernels is computed once per reference patch and kept in the
    pool."""
    n = len(init)
    out = np.empty((n, C.N_OUT))
    if slots is None:
        slots = np.arange(n)
    else:
        slots = np.ascontiguousarray(slots, dtype=np.int64)
    if pool is not None:
        if pool.patches[camera] is not patches:
            raise ValueError("temporal_lsm: patches are not the pool's patches of that camera")
        h0, h0_ok = pool.h0[camera], pool.h0_ok[camera]
    else:
        h0, h0_ok = np.zeros((len(patches), 0)), np.zeros(len(patches), np.bool_)
    fn = TEMPORAL[kind]
    run_chunks(lambda lo, hi: fn(patches, slots, search, init, cfg, out, lo, hi, h0, h0_ok), n, min_chunk=128)
    return out


def hessian_params(kind: int) -> int:
    """Parameters of the constant Hessian a :class:`PatchPool` keeps for the temporal LSM of kernel ``kind``: the
    order's for the inverse compositional kernels, 0 (none) for the forward ones."""
    if kind == KIND_AFFINE_IC:
        return C.N_PARAMS_AFFINE
    if kind == KIND_QUADRATIC_IC:
        return C.N_PARAMS
    return 0


class PatchPool:
    """The reference patches of the tracked points, one array per camera with a slot per point; the slots of
    ended trajectories are reused by new ones, so the pool does not grow with the sequence (and no patch is copied
    when points end). Beside each patch, the constant Hessian of the IC temporal LSM (``n_params``² + 2 values,
    see :func:`dapuzzo_nb.matching.lsm_kernels.template_side`; ``n_params`` = 0: none), valid where ``h0_ok``:
    write patches with :meth:`store`, which marks their Hessians as not yet computed."""

    def __init__(self, k: int, shape, capacity: int = 0, n_params: int = C.N_PARAMS_AFFINE):
        self.shape = tuple(shape)
        self.h0_size = n_params * n_params + 2 if n_params > 0 else 0
        self.patches = [np.zeros((capacity, *self.shape)) for _ in range(k)]
        self.h0 = [np.zeros((capacity, self.h0_size)) for _ in range(k)]
        self.h0_ok = [np.zeros(capacity, np.bool_) for _ in range(k)]
        self._free = list(range(capacity - 1, -1, -1))

    @classmethod
    def for_lsm(cls, k: int, lsm) -> PatchPool:
        """An empty pool for ``k`` cameras of the patches (and Hessians) the temporal LSM ``lsm``
        (:class:`~dapuzzo_nb.matching.lsm.LSMParams`) needs."""
        px, py = lsm.patch_xy
        hx, hy = patch_half(px // 2, py // 2)
        return cls(k, (2 * hy + 1, 2 * hx + 1), n_params=hessian_params(lsm.kind))

    def alloc(self, n: int) -> np.ndarray:
        if len(self._free) < n:
            old = len(self.patches[0])
            new = max(old + n - len(self._free), int(1.5 * old) + 64)
            self.patches = [np.concatenate([p, np.zeros((new - old, *self.shape))]) for p in self.patches]
            self.h0 = [np.concatenate([h, np.zeros((new - old, self.h0_size))]) for h in self.h0]
            self.h0_ok = [np.concatenate([h, np.zeros(new - old, np.bool_)]) for h in self.h0_ok]
            self._free = list(range(new - 1, old - 1, -1)) + self._free
        out = np.array([self._free.pop() for _ in range(n)], dtype=np.int64)
        for ok in self.h0_ok:
            ok[out] = False
        return out

    def store(self, camera: int, slots, patches) -> None:
        """Write the patches of camera ``camera`` into ``slots`` (their Hessians to be computed again)."""
        self.patches[camera][slots] = patches
        self.h0_ok[camera][slots] = False

    def release(self, slots) -> None:
        self._free.extend(int(s) for s in slots)

    @property
    def capacity(self) -> int:
        return len(self.patches[0])


@njit(cache=True, nogil=True, fastmath=False)
def _epi_range(tcam, scam, tuv, suv, out, ok, lo, hi):
    e = np.zeros(4)
    for k in range(lo, hi):
        t = ray_depth(tcam, scam, tuv[k, 0], tuv[k, 1], suv[k, 0], suv[k, 1])
        ok[k] = epipolar_line_at_depth(tcam, scam, tuv[k, 0], tuv[k, 1], t, e)
        for q in range(4):
            out[k, q] = e[q] if ok[k] else 0.0


def epipolar_lines_at_depth(template_camera, search_camera, template_uv, search_uv):
    """Local epipolar lines (n, 4) (u_e, v_e, du, dv) in the search camera of the template pixels, at the depth
    where the template and search rays meet, and a mask (n,) where that is defined."""
    tcam = np.asarray(template_camera.packed(), dtype=np.float64)
    scam = np.asarray(search_camera.packed(), dtype=np.float64)
    tcam.setflags(write=False)  # the type of Camera.packed(): the camera kernels compiled for it are reused
    scam.setflags(write=False)
    tuv = np.ascontiguousarray(template_uv, dtype=np.float64)
    suv = np.ascontiguousarray(search_uv, dtype=np.float64)
    n = len(tuv)
    out = np.zeros((n, 4))
    ok = np.zeros(n, np.bool_)
    run_chunks(lambda lo, hi: _epi_range(tcam, scam, tuv, suv, out, ok, lo, hi), n, min_chunk=512)
    return out, ok


__all__ = [
    "patch_half",
    "extract_patches",
    "temporal_lsm",
    "epipolar_lines_at_depth",
    "TEMPORAL",
    "PatchPool",
    "hessian_params",
]
