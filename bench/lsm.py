"""Side-by-side benchmark of least squares matching against OpenCV peers (one process, one pair).

    python bench/lsm.py --json OUT.json [--texture speckle] [--size 512] [--points 20000] [--repeats 5]

Same pair (sub-pixel shift, optional strain and rotation, noise σ = 2 grey, 8-bit), same template points,
same approximations (truth + uniform ±0.7 px per axis, i.e. within 1 px) for every method. Textures
(``--texture``): ``speckle`` (analytic Gaussian blobs, σ 1.6 px, density 0.12 / px²: the pair the kernels were
developed on), ``speckle-fine`` (σ 1.1, 0.30), ``speckle-coarse`` (σ 3.0, 0.04), ``speckle-sparse`` (σ 1.6,
0.03), and natural images of scikit-image (``camera``, ``brick``, ``grass``, ``gravel``, ``moon``, ``astronaut``:
``immunohistochemistry``, ``cell``, ``retina``, ``hubble_deep_field``: band-limited by a σ = 0.7 px blur, the
search image resampled from it by a quintic spline). Methods:
- ours: dapuzzo_nb.matching.match_points, 8 parameters (affine + radiometric), 13×13, bilinear and
  B-spline (inverse compositional), and the forward Gruen formulation (bilinear); and, as a control,
  the same bilinear IC kernel with the shift only (LK's model);
- OpenCV calcOpticalFlowPyrLK, no pyramid, windows 13 and 21, OPTFLOW_USE_INITIAL_FLOW;
- OpenCV findTransformECC (MOTION_AFFINE) on 31 px subsets, one call per point (a subset of points).
Prints points/s (median of --repeats runs), RMS error against the truth over the points each method
accepted, the accepted fraction, and the ratios of ours to each peer. Ours and LK are timed in rounds (each
method once per round, in turn), and a speed ratio is the median over the rounds of the two times of one round:
a change of the machine's load then reaches both sides of a ratio. Also the first-call time of a fresh process
(warm numba cache).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import cv2
import numpy as np

from dapuzzo_nb.matching.lsm import LSMParams, match_points
from dapuzzo_nb.matching.testing import speckle_pattern, warp_from_search

SHIFT = np.array([3.37, -2.61])


SPECKLES = {
    "speckle": dict(sigma_px=1.6, density=0.12),
    "speckle-fine": dict(sigma_px=1.1, density=0.30),
    "speckle-coarse": dict(sigma_px=3.0, density=0.04),
    "speckle-sparse": dict(sigma_px=1.6, density=0.03),
}
NATURAL = (
    "camera",
    "brick",
    "grass",
    "gravel",
    "moon",
    "astronaut",
    "immunohistochemistry",
    "cell",
    "retina",
    "hubble_deep_field",
)
TEXTURES = (*SPECKLES, *NATURAL)


def _natural_pair(name, size, A, t):
    """A natural image of scikit-image (grey, band-limited by a 0.7 px blur, scaled to 40 grey of std around 128)
    and its warp by u_s = A u_t + t resampled with a quintic spline."""
    import skimage.data
    from scipy import ndimage
    from skimage.color import rgb2gray

    img = getattr(skimage.data, name)()
    img = rgb2gray(img) if img.ndim == 3 else img.astype(np.float64)
    img = ndimage.gaussian_filter(np.asarray(img, np.float64), 0.7)
    img = 128.0 + 40.0 * (img - img.mean()) / img.std()
    h, w = img.shape
    if min(h, w) < size:
        raise SystemExit(f"--texture {name}: image {w}x{h} smaller than --size {size}")
    img = img[:size, :size]
    coef = ndimage.spline_filter(img, order=5, mode="mirror")
    vv, uu = np.mgrid[0:size, 0:size].astype(np.float64)
    Ai = np.linalg.inv(A)
    pu = Ai[0, 0] * (uu - t[0]) + Ai[0, 1] * (vv - t[1])
    pv = Ai[1, 0] * (uu - t[0]) + Ai[1, 1] * (vv - t[1])
    S = ndimage.map_coordinates(coef, [pv, pu], order=5, mode="mirror", prefilter=False)
    return img, S


def make_pair(size: int, strain: float, noise: float, seed: int, rotation_deg: float = 0.0, texture="speckle"):
    ang = np.deg2rad(rotation_deg)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    A = R @ np.diag([1.0 + strain, 1.0])
    t = SHIFT + (np.eye(2) - A) @ np.array([size / 2, size / 2])
    if texture in SPECKLES:
        pat = speckle_pattern(size, seed=seed, **SPECKLES[texture])
        T = pat.render((size, size))
        S = pat.render((size, size), warp_from_search(A, t))
    else:
        T, S = _natural_pair(texture, size, A, t)
    rng = np.random.default_rng(seed + 1)
    T8 = np.clip(np.rint(T + rng.normal(0, noise, T.shape)), 0, 255).astype(np.uint8)
    S8 = np.clip(np.rint(S + rng.normal(0, noise, S.shape)), 0, 255).astype(np.uint8)
    return T8, S8, A, t


def timed(fn, repeats):
    fn()  # warm-up (compilation / cache load)
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, float(np.median(ts)), [float(x) for x in ts]


def timed_rounds(calls: dict, repeats: int) -> dict:
    """Time the zero-argument callables ``calls`` (name → fn) in rounds: every method once per round, in turn,
    after one warm-up call each. A change of the machine's load (another process on a core) then reaches every
    method alike instead of the one that happened to run then. Returns name → (last output, times [s])."""
    out = {name: fn() for name, fn in calls.items()}
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, fn in calls.items():
            t0 = time.perf_counter()
            out[name] = fn()
            times[name].append(time.perf_counter() - t0)
    return {name: (out[name], times[name]) for name in calls}


def rms(err, ok):
    e = err[ok]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)) / 2)) if len(e) else float("nan")


def _summary(n, ts, err, ok):
    return dict(
        points_per_s=n / float(np.median(ts)),
        rms_px=rms(err, ok),
        accepted=float(ok.mean()),
        times_s=[float(x) for x in ts],
        n=n,
        error=err,
        ok=ok,
    )


def ours_call(T8, S8, tp, approx, interpolation, formulation="inverse_compositional", **groups):
    """The call of one of our LSM variants and the function that scores its output against the truth."""
    T = T8.astype(np.float64)
    S = S8.astype(np.float64)
    params = LSMParams(formulation=formulation, interpolation=interpolation, **groups)

    def score(res, ts, truth):
        return _summary(len(tp), ts, res.points - truth, res.accepted)

    return (lambda: match_points(T, S, tp, approx, params=params)), score


def lk_call(T8, S8, tp, approx, win):
    """OpenCV's pyramidal LK without a pyramid (window ``win``), started at the approximations."""
    p0 = tp.astype(np.float32).reshape(-1, 1, 2)
    p1 = approx.astype(np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)

    def call():
        return cv2.calcOpticalFlowPyrLK(
            T8, S8, p0, p1.copy(), winSize=(win, win), maxLevel=0, criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
        )

    def score(res, ts, truth):
        nxt, st, _ = res
        return _summary(len(tp), ts, nxt.reshape(-1, 2).astype(np.float64) - truth, st.ravel() == 1)

    return call, score


def run_ours(T8, S8, tp, approx, truth, repeats, interpolation, formulation="inverse_compositional", **groups):
    """One of our variants timed on its own (``repeats`` calls after a warm-up)."""
    call, score = ours_call(T8, S8, tp, approx, interpolation, formulation, **groups)
    res, _, ts = timed(call, repeats)
    return score(res, ts, truth)


def run_lk(T8, S8, tp, approx, truth, repeats, win):
    """OpenCV LK timed on its own."""
    call, score = lk_call(T8, S8, tp, approx, win)
    res, _, ts = timed(call, repeats)
    return score(res, ts, truth)


def run_ecc(T8, S8, tp, approx, truth, repeats, half=15, margin=6):
    Tf = T8.astype(np.float32)
    Sf = S8.astype(np.float32)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4)

    def call():
        out = np.full((len(tp), 2), np.nan)
        for k, ((u, v), (au, av)) in enumerate(zip(tp.astype(int), approx)):
            tmpl = Tf[v - half : v + half + 1, u - half : u + half + 1]
            cu, cv_ = int(round(au)), int(round(av))
            u0, v0 = cu - half - margin, cv_ - half - margin
            inp = Sf[v0 : cv_ + half + margin + 1, u0 : cu + half + margin + 1]
            W = np.array([[1, 0, au - half - u0], [0, 1, av - half - v0]], np.float32)
            try:
                _, W = cv2.findTransformECC(tmpl, inp, W, cv2.MOTION_AFFINE, crit, None, 1)
            except cv2.error:
                continue
            c = W @ np.array([half, half, 1.0], np.float32)
            out[k] = (c[0] + u0, c[1] + v0)
        return out

    out, t, ts = timed(call, max(1, repeats // 2))
    ok = np.isfinite(out).all(axis=1)
    return dict(points_per_s=len(tp) / t, rms_px=rms(out - truth, ok), accepted=float(ok.mean()), times_s=ts, n=len(tp))


def first_call_seconds() -> float:
    code = (
        "import time;t0=time.perf_counter();import numpy as np;"
        "from dapuzzo_nb.matching import match_points;"
        "rng=np.random.default_rng(0);T=rng.normal(128,30,(64,64));"
        "match_points(T,T,[[32.0,32.0]],[[32.3,31.8]]);print(time.perf_counter()-t0)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=os.environ.copy()
    )
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="output JSON file")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--ecc-points", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--strain", type=float, default=0.0, help="uniaxial strain of the search image (0.01 = 1 %%)")
    ap.add_argument("--rotation-deg", type=float, default=0.0, help="rotation of the search image [deg]")
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--texture", default="speckle", choices=TEXTURES)
    ap.add_argument("--no-ecc", action="store_true", help="skip the (slow) ECC peer")
    a = ap.parse_args(argv)

    T8, S8, A, t = make_pair(a.size, a.strain, a.noise, a.seed, a.rotation_deg, a.texture)
    rng = np.random.default_rng(a.seed + 2)
    margin = 24
    tp = rng.integers(margin, a.size - margin, size=(a.points, 2)).astype(np.float64)
    truth = tp @ A.T + t
    approx = truth + rng.uniform(-0.7, 0.7, tp.shape)

    res = {}
    res["first_call_fresh_process_s"] = first_call_seconds()
    shift_only = dict(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False)
    methods = {
        "lsm_bilinear_8p_13": ours_call(T8, S8, tp, approx, "bilinear"),
        "lsm_bilinear_8p_13_adaptive": ours_call(T8, S8, tp, approx, "bilinear", adaptive=True),
        "lsm_bspline3_8p_13": ours_call(T8, S8, tp, approx, "bspline3"),
        "lsm_forward_bilinear_8p_13": ours_call(T8, S8, tp, approx, "bilinear", "forward"),
        # the same IC kernel with LK's model (shift only): separates the model's cost from the resampling's
        "lsm_bilinear_2p_13": ours_call(T8, S8, tp, approx, "bilinear", **shift_only),
        "opencv_lk_13": lk_call(T8, S8, tp, approx, 13),
        "opencv_lk_21": lk_call(T8, S8, tp, approx, 21),
    }
    timed_all = timed_rounds({name: call for name, (call, _) in methods.items()}, a.repeats)
    for name, (_, score) in methods.items():
        out, ts = timed_all[name]
        res[name] = score(out, ts, truth)
    k = min(a.ecc_points, a.points)
    if not a.no_ecc:
        res["opencv_ecc_affine_31"] = run_ecc(T8, S8, tp[:k], approx[:k], truth[:k], a.repeats)
    ours = [m for m in res if m.startswith("lsm_")]
    peers = [m for m in res if m.startswith("opencv_")]
    ratios = {}
    for o in ours:
        for p in peers:
            n = len(res[p]["ok"])
            both = res[o]["ok"][:n] & res[p]["ok"]  # RMS ratio on the points both accepted
            if p in methods:
                # timed in the same rounds: the ratio of the two methods' times in each round, median over rounds
                speed = float(np.median(np.array(res[p]["times_s"]) / np.array(res[o]["times_s"])))
            else:
                speed = res[o]["points_per_s"] / res[p]["points_per_s"]
            ratios[f"{o}/{p}"] = dict(
                speed=speed,
                rms=rms(res[o]["error"][:n], both) / rms(res[p]["error"], both),
                common_points=int(both.sum()),
            )
    for r in res.values():
        if isinstance(r, dict):
            r.pop("error", None)
            r.pop("ok", None)
    meta = dict(
        size=a.size,
        points=a.points,
        ecc_points=k,
        repeats=a.repeats,
        strain=a.strain,
        rotation_deg=a.rotation_deg,
        noise_grey=a.noise,
        seed=a.seed,
        texture=a.texture,
        shift_px=SHIFT.tolist(),
        approx="truth + U(-0.7, 0.7) px per axis",
        cpu_count=os.cpu_count(),
        numba_threads=int(__import__("numba").get_num_threads()),
        opencv=cv2.__version__,
        load_average=os.getloadavg(),
    )
    out = dict(meta=meta, results=res, ratios=ratios)
    with open(a.json, "w") as f:
        json.dump(out, f, indent=2)
    print(f"first call in a fresh process (warm cache): {res['first_call_fresh_process_s']:.2f} s")
    print(f"{'method':32s} {'points/s':>12s} {'RMS px':>8s} {'accepted':>9s}")
    print(f"texture {a.texture}, strain {a.strain}, rotation {a.rotation_deg} deg")
    for m in ours + peers:
        r = res[m]
        print(f"{m:32s} {r['points_per_s']:12.0f} {r['rms_px']:8.4f} {r['accepted']:9.3f}")
    for key, r in ratios.items():
        print(f"{key:55s} speed x{r['speed']:.3f}  rms x{r['rms']:.3f} ({r['common_points']} common points)")
    print(f"load average: {meta['load_average']}")


if __name__ == "__main__":
    main()
