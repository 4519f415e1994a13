"""On a cold numba cache, a measurement's kernels compiled by two processes instead of one.

On a fresh numba cache, the first :func:`~dapuzzo_nb.pipeline.measure_session` of a machine compiles about 35 s
of kernels one after the other in one process (2-core development machine): the camera kernels and the seeds'
epipolar search (5 s), the seeds' LSM kernel with the LSM helpers (18 s), the region growing's kernel (8 s more,
the helpers already compiled), then the filters and the forward intersection (4 s). The LSM chain (helpers →
seeds' kernel → growing's kernel) must stay in one process: the growing's kernel shares the helpers, and compiled
anew elsewhere it takes longer (28 s) than after the seeds' kernel. Everything else is independent of it.

So, where a second CPU is free and those kernels are not cached, :func:`start` launches a helper process. It
compiles the camera kernels, the forward intersection, the grid filters, the growing's heaps and (last) the
epipolar search on a tiny generated scene, through the same public functions a measurement calls (so with the same
argument types), and numba saves them in its cache. Meanwhile the measurement compiles the seeds' LSM kernel first
(:func:`compile_seed_lsm`, the progress stage "compiling"); when it reaches the others, numba loads them from the
cache. Results do not change (the kernels and their compilation flags are the same; the clouds of a cold run with
and without the helper are byte-identical).

At most one helper runs per cache (a lock file in numba's cache folder) and per process.
``DAPUZZO_BACKGROUND_COMPILE=0`` turns it off; it is off where numba's JIT is disabled, where only one CPU is
available, or where numba keeps no cache.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from dapuzzo_nb.fileio import try_lock_file

LOCK = "dapuzzo_nb_precompile.lock"
_settled = False  # this process launched a helper, or found the helper's kernels cached: nothing more to check


def _available_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def kernel_cached(dispatcher) -> bool | None:
    """Whether numba's on-disk cache holds an up-to-date compiled version of ``dispatcher`` (any signature);
    None when it cannot be told (no cache, another numba version)."""
    try:
        cache = dispatcher._cache
        index = cache._cache_file._load_index()  # {} when missing or stale (the source changed)
        return bool(index)
    except Exception:  # noqa: BLE001 - numba internals: unknown means "do not start a helper"
        return None


def _lock_path(dispatcher) -> Path | None:
    try:
        return Path(dispatcher._cache._cache_path) / LOCK
    except Exception:  # noqa: BLE001
        return None


def _take_lock(path: Path) -> bool:
    try:
        return try_lock_file(path) is None
    except OSError:
        return False


def _helper_kernels() -> list:
    from dapuzzo_nb.camera import intersection as CI
    from dapuzzo_nb.camera import kernels as CK
    from dapuzzo_nb.matching import filters as MF
    from dapuzzo_nb.matching import growing as MG
    from dapuzzo_nb.matching import region_heaps as RH
    from dapuzzo_nb.matching import search as MS

    return [
        CK._many_range,
        CK._many_parallel,
        MS._path_range,
        CI._intersect_kernel,
        MF._nb_filter,
        MF._grid_pass,
        MG._gap_heap,
        MG._nan_array,
        RH.heap_push,
    ]


def start() -> subprocess.Popen | None:
    """Launch the helper process when it would help (its kernels not cached, a second CPU); returns it, or
    None. The helper's kernels do not depend on the options. Once a process launched one, or found its kernels
    cached, later calls return at once (a sequence measures many frames in one process)."""
    global _settled
    if os.environ.get("DAPUZZO_BACKGROUND_COMPILE", "1") == "0" or os.environ.get("NUMBA_DISABLE_JIT", "0") == "1":
        return None
    if _settled or _available_cpus() < 2 or not sys.executable:
        return None
    kernels = _helper_kernels()
    cached = [kernel_cached(d) for d in kernels]
    if all(cached):
        _settled = True
        return None
    if None in cached:
        return None
    lock = _lock_path(kernels[0])
    if lock is None:
        return None
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not _take_lock(lock):
        return None
    _settled = True
    code = f"from dapuzzo_nb.pipeline.precompile import main; raise SystemExit(main(['--lock', {str(lock)!r}]))"
    env = dict(os.environ, DAPUZZO_BACKGROUND_COMPILE="0")
    try:
        proc = subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    except OSError:
        lock.unlink(missing_ok=True)
        return None
    lock.write_text(str(proc.pid))
    return proc


def compile_seed_lsm(params) -> None:
    """Compile (or load) the seeds' LSM kernel of ``params`` (validated DenseParams) now, on one point of two
    generated 40 × 40 images: the measurement does this first while the helper compiles the rest."""
    from dapuzzo_nb.matching.lsm import lsm_rows

    rng = np.random.default_rng(0)
    tex = _texture(rng, 40, 42)
    tp = np.array([[20.0, 20.0]])
    epi = np.array([[20.5, 20.0, 1.0, 0.0]])
    lsm_rows(tex[:, :40], tex[:, 1:41], tp, tp + 0.5, params=params.lsm_params(), epipolar=epi, serial=True)


# ---------------------------------------------------------------------------------------- what the helper runs
def _texture(rng, h: int, w: int) -> np.ndarray:
    import cv2

    img = cv2.GaussianBlur(rng.random((h, w)), (0, 0), 1.5)
    return 40.0 + 170.0 * (img - img.min()) / max(float(np.ptp(img)), 1e-12)


def compile_helper_kernels() -> None:
    """The kernels that do not depend on the LSM, called through the functions a measurement uses, on a textured
    plane seen by two 160 × 120 cameras: projections and rays of many points (the threaded driver too), the
    epipolar ZNCC search, the forward intersection, the grid regularization and the neighbourhood filter, the
    growing's heaps and results array."""
    import cv2

    from dapuzzo_nb.camera import Camera, look_at_rotation
    from dapuzzo_nb.camera.intersection import forward_intersection
    from dapuzzo_nb.matching import growing as MG
    from dapuzzo_nb.matching import lsm_core as K
    from dapuzzo_nb.matching import region_heaps as RH
    from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
    from dapuzzo_nb.matching.search import ncc_search_epipolar

    w, h = 160, 120
    cams = [
        Camera(n, (w, h), 16.0, (0.03, 0.03), np.array(c), look_at_rotation(c, (0.0, 0.0, 0.0)))
        for n, c in (("a", (0.0, -1000.0, 0.0)), ("b", (150.0, -990.0, 0.0)))
    ]
    corners = np.array([[-150.0, 0.0, -110.0], [150.0, 0.0, -110.0], [150.0, 0.0, 110.0], [-150.0, 0.0, 110.0]])
    tex = _texture(np.random.default_rng(1), 440, 600)
    src = np.array([[0.0, 439.0], [599.0, 439.0], [599.0, 0.0], [0.0, 0.0]], np.float32)
    images = []
    for c in cams:
        H = cv2.getPerspectiveTransform(src, c.project(corners).astype(np.float32))
        images.append(cv2.warpPerspective(tex, H, (w, h), flags=cv2.INTER_LINEAR))
    grid = np.stack(np.meshgrid(np.linspace(30.0, 130.0, 80), np.linspace(30.0, 90.0, 64)), -1).reshape(-1, 2)
    rays = cams[0].rays(grid)  # 5 120 points: the threaded driver
    xyz = cams[0].projection_centre_mm + rays * 1000.0
    uv = np.stack([grid, cams[1].project(xyz)], axis=1)
    forward_intersection(cams, uv, 1.0, variance="a-priori", blunder_mm=None)
    forward_intersection(cams, uv[:100], 1.0)
    status = np.zeros((8, 10), np.int64)
    out = np.zeros((8, 10, 1, K.N_OUT))
    out[..., K.OUT_U] = (np.arange(10.0) * 2)[None, :, None]
    out[..., K.OUT_V] = (np.arange(8.0) * 2)[:, None, None]
    out[..., K.OUT_A0 : K.OUT_A0 + 6] = (0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    st = grid_regularization(status, out, 2)
    neighbourhood_filter(st, out, 2, 13, tol_px=1.0)
    # the growing's small kernels, called as ``growing.grow`` calls them (not its LSM kernel: see the module's text)
    res = MG._nan_array(80, 1, K.N_OUT)
    res[:40] = out.reshape(80, 1, K.N_OUT)[:40]
    flat = np.where(np.arange(80) < 40, 0, -1).astype(np.int64)
    hc, hn, hp = np.empty(400), np.empty(400, np.int64), np.empty(400, np.int64)
    RH.heap_push(hc, hn, hp, 0, 0, 400, 1.0, 0, 40)
    MG._gap_heap(flat, np.zeros(80, np.int64), res, 10, 8, 3, hc, hn, hp, 400)
    # last: the search compiles ``lsm_core.sample`` for a literal mode, while the measurement compiles it for a
    # run-time mode early in its LSM chain. numba's cache index is read, changed and written without a lock, so
    # two processes that add different signatures of one function at the same moment can give both the same data
    # file; a few seconds apart they cannot.
    ncc_search_epipolar(images[0], images[1], grid[:20], cams[0], cams[1], (900.0, 1100.0), patch=13, min_zncc=0.5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dapuzzo_nb.pipeline.precompile", description=__doc__.split("\n")[0])
    ap.add_argument("--lock", default=None, help="lock file to remove at the end")
    a = ap.parse_args(argv)
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            compile_helper_kernels()
    finally:
        if a.lock:
            Path(a.lock).unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
