"""The LSM kernels (dapuzzo_nb.matching.lsm_kernels): the second-order shape function on exact data, the kernel
interface, the dispatch and what gets compiled.

Curved surface: a sphere (radius 60 mm, at the rig target) with a band-limited solid texture
f(X) = 128 + Σ A cos(k·X + φ) (wavelengths 5-12 mm), point-sampled at the pixel centres of the
validation-triplet centre (template) and left (search) cameras at scale 0.5 (320×240, ≈ 1 mm/px).
Truth: template pixel → ray–sphere hit → left camera projection; exact local affine and second
derivatives of that map by finite differences. Plane: a 2-D texture under an exact affine map.
"""

from __future__ import annotations

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams, match_points, prepare_image
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching import lsm_kernels as LK
from dapuzzo_nb.status import Status
from dapuzzo_nb.synth.rigs import rig

SPHERE_C = np.array([0.0, 0.0, 10.0])
SPHERE_R = 60.0


def _solid_texture(X, seed=3, n=24, lam=(5.0, 12.0)):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, X.shape[1]))
    d /= np.linalg.norm(d, axis=1)[:, None]
    k = d * (2 * np.pi / rng.uniform(*lam, n))[:, None]
    ph = rng.uniform(0, 2 * np.pi, n)
    return 128.0 + 60.0 / np.sqrt(n) * np.cos(X @ k.T + ph).sum(axis=1)


def _sphere_hit(cam, uv):
    d = cam.rays(uv)
    oc = cam.projection_centre_mm - SPHERE_C
    bb = d @ oc
    disc = bb * bb - (oc @ oc - SPHERE_R**2)
    t = -bb - np.sqrt(np.where(disc > 0, disc, np.nan))
    return cam.projection_centre_mm + t[:, None] * d


def _render_sphere(cam):
    w, h = cam.size
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    X = _sphere_hit(cam, uv)
    g = np.full(len(uv), 128.0)
    ok = np.isfinite(X).all(axis=1)
    g[ok] = _solid_texture(X[ok])
    return g.reshape(h, w)


@pytest.fixture(scope="module")
def sphere():
    left, centre = rig("validation-triplet", scale=0.5)[:2]
    T = _render_sphere(centre)
    S = _render_sphere(left)
    uc, vc = centre.project(SPHERE_C[None])[0]
    g = np.arange(-12, 13, 4.0)
    tp = np.array([[round(uc) + a, round(vc) + b] for a in g for b in g])

    def tmap(p):
        return left.project(_sphere_hit(centre, p))

    truth = tmap(tp)
    e = 0.5
    du = (tmap(tp + [e, 0]) - tmap(tp - [e, 0])) / (2 * e)
    dv = (tmap(tp + [0, e]) - tmap(tp - [0, e])) / (2 * e)
    ia = np.column_stack([du[:, 0], dv[:, 0], du[:, 1], dv[:, 1]])
    e = 1.0
    c0 = truth
    duu = (tmap(tp + [e, 0]) - 2 * c0 + tmap(tp - [e, 0])) / e**2
    dvv = (tmap(tp + [0, e]) - 2 * c0 + tmap(tp - [0, e])) / e**2
    duv = (tmap(tp + [e, e]) - tmap(tp + [e, -e]) - tmap(tp + [-e, e]) + tmap(tp + [-e, -e])) / (4 * e**2)
    # a3 a4 a5 b3 b4 b5 of the exact map: ½ ∂²u/∂x², ∂²u/∂x∂y, ½ ∂²u/∂y², same for v
    quad = np.column_stack([0.5 * duu[:, 0], duv[:, 0], 0.5 * dvv[:, 0], 0.5 * duu[:, 1], duv[:, 1], 0.5 * dvv[:, 1]])
    return dict(T=T, S=S, tp=tp, truth=truth, ia=ia, quad=quad)


def _texture_2d(u, v):
    X = np.stack([u.ravel(), v.ravel()], axis=1) * 1.0
    return _solid_texture(X, seed=5, n=20, lam=(4.0, 10.0)).reshape(u.shape)


@pytest.fixture(scope="module")
def plane():
    """Template T(u, v) = f(u, v); search S(q) = f(M⁻¹(q − t)): template p ↦ search M p + t exactly."""
    M = np.array([[1.02, 0.03], [-0.04, 0.97]])
    t = np.array([5.3, -2.7])
    size = 120
    uu, vv = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    T = _texture_2d(uu, vv)
    Mi = np.linalg.inv(M)
    pu = Mi[0, 0] * (uu - t[0]) + Mi[0, 1] * (vv - t[1])
    pv = Mi[1, 0] * (uu - t[0]) + Mi[1, 1] * (vv - t[1])
    S = _texture_2d(pu, pv)
    g = np.arange(24, 97, 8.0)
    tp = np.array([[a, b] for a in g for b in g])
    truth = tp @ M.T + t
    ia = np.tile([M[0, 0], M[0, 1], M[1, 0], M[1, 1]], (len(tp), 1))
    return dict(T=T, S=S, tp=tp, truth=truth, ia=ia)


P13 = LSMParams(patch=13, max_sigma_xy=1.0)
FORMS = ["inverse_compositional", "forward"]


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("interp", ["bspline3", "bilinear"])
def test_affine_curvature_bias_removed_by_quadratic(sphere, interp, form):
    s = sphere
    ra = match_points(
        s["T"], s["S"], s["tp"], s["truth"], params=P13.replace(interpolation=interp), init_affine=s["ia"]
    )
    rq = match_points(
        s["T"],
        s["S"],
        s["tp"],
        s["truth"],
        params=P13.replace(warp="quadratic", formulation=form, interpolation=interp),
        init_affine=s["ia"],
    )
    quad = rq.quadratic
    assert ra.accepted.all() and rq.accepted.all()
    ea = np.median(ra.points - s["truth"], axis=0)  # bias (signed median) [px]
    eq = np.median(rq.points - s["truth"], axis=0)
    aq = np.median(np.abs(rq.points - s["truth"]), axis=0)
    # the documented problem: affine LSM is biased on the curved surface (measured −0.095 px in u)
    assert ea[0] < -0.05
    assert np.abs(ea).max() > 0.03
    # second order removes the bias: >= 10x smaller
    assert np.abs(eq).max() < np.abs(ea).max() / 10
    if interp == "bspline3":
        assert aq.max() < 0.002  # exact up to the (tiny) B-spline interpolation error
        # the estimated second-order coefficients are those of the exact map
        dq = np.abs(quad - s["quad"])
        assert dq.max() < 3e-4 and np.median(dq) < 1e-4, (dq.max(), np.median(dq))
        assert np.abs(s["quad"]).max() > 2e-3  # ... which really is curved
    else:
        # bilinear: the per-point interpolation error (S-curve) is left, amplified ~2x by the 6 extra
        # parameters (measured median |e| 0.015 / 0.019 px vs affine 0.096 / 0.029 px)
        assert aq.max() < 0.025
        assert aq[0] < np.abs(ea[0]) / 4


@pytest.mark.parametrize("form", FORMS)
def test_patch_size_bias_grows_with_patch(sphere, form):
    s = sphere
    bias = []
    for patch in (7, 21):
        p = LSMParams(patch=patch, max_sigma_xy=1.0, formulation=form)
        p = p.replace(interpolation="bspline3")
        ra = match_points(s["T"], s["S"], s["tp"], s["truth"], params=p, init_affine=s["ia"])
        rq = match_points(s["T"], s["S"], s["tp"], s["truth"], params=p.replace(warp="quadratic"), init_affine=s["ia"])
        assert rq.accepted.all()
        bias.append(np.median(ra.points[:, 0] - s["truth"][:, 0]))
        assert np.median(np.abs(rq.points - s["truth"])) < 0.002
    # ∝ patch²: (21/7)² = 9 (measured −0.024 and −0.259 px)
    assert 6 < bias[1] / bias[0] < 13
    # small patch + bilinear (49 pixels for 14 parameters): the forward iteration falls into a 2-cycle
    # unless reversing steps are halved; with the damping every point converges in a few iterations
    p = LSMParams(patch=7, max_sigma_xy=1.0, formulation=form, warp="quadratic")
    rq = match_points(s["T"], s["S"], s["tp"], s["truth"], params=p, init_affine=s["ia"])
    assert rq.accepted.all() and rq.iterations.mean() < 8
    assert np.median(np.abs(rq.points - s["truth"])) < 0.04


@pytest.mark.parametrize("form", FORMS)
def test_sigma_honest_under_noise(sphere, form):
    s = sphere
    P = P13.replace(formulation=form, warp="quadratic")
    r0 = match_points(s["T"], s["S"], s["tp"], s["truth"], params=P, init_affine=s["ia"])
    rng = np.random.default_rng(11)
    err, sig = [], []
    for _ in range(4):
        Tn = s["T"] + rng.normal(0, 2.0, s["T"].shape)
        Sn = s["S"] + rng.normal(0, 2.0, s["S"].shape)
        r = match_points(Tn, Sn, s["tp"], s["truth"], params=P, init_affine=s["ia"])
        ok = r.accepted & r0.accepted
        err.append((r.points - r0.points)[ok])
        sig.append(r.sigma_xy[ok])
    err = np.concatenate(err)
    sig = np.concatenate(sig)
    assert len(err) > 150
    ratio = err.std(axis=0) / np.sqrt((sig**2).mean(axis=0))
    assert np.all((ratio > 0.75) & (ratio < 1.35)), ratio


@pytest.mark.parametrize("form", FORMS)
def test_plane_unbiased_and_precision_cost(plane, form):
    s = plane
    P = P13.replace(formulation=form, warp="quadratic", interpolation="bspline3")
    rq = match_points(s["T"], s["S"], s["tp"], s["truth"], params=P, init_affine=s["ia"])
    quad = rq.quadratic
    assert rq.accepted.all()
    err = np.abs(rq.points - s["truth"])
    # B-spline interpolation error of the 4-10 px texture (affine kernel: median 0.0007, max 0.0023 px)
    assert np.median(err) < 0.002 and err.max() < 0.01
    assert np.abs(quad).max() < 5e-4 and np.median(np.abs(quad)) < 1e-4  # sphere: up to > 2e-3
    assert np.allclose(rq.affine[:, [1, 2, 4, 5]], s["ia"], atol=2e-3)
    # precision under noise: the 6 extra parameters cost precision. With a uniform patch the variance
    # inflation of the centre by x², y² (mean h²/3) is 1 + 2·<x²>²/var(x²) = 3.55 for 13 px: σ ×1.88
    rng = np.random.default_rng(4)
    Tn = s["T"] + rng.normal(0, 2.0, s["T"].shape)
    Sn = s["S"] + rng.normal(0, 2.0, s["S"].shape)
    rq = match_points(Tn, Sn, s["tp"], s["truth"], params=P, init_affine=s["ia"])
    ra = match_points(Tn, Sn, s["tp"], s["truth"], params=P.replace(warp="affine"), init_affine=s["ia"])
    assert rq.accepted.all() and ra.accepted.all()
    ratio = np.median(rq.sigma_xy, axis=0) / np.median(ra.sigma_xy, axis=0)
    assert np.all((ratio > 1.4) & (ratio < 2.3)), ratio
    # still unbiased with noise: mean error within 3 standard errors
    e = rq.points - s["truth"]
    assert np.all(np.abs(e.mean(axis=0)) < 3 * e.std(axis=0) / np.sqrt(len(e)) + 1e-3)


def _cfg(patch=13):
    return LSMParams(patch=patch, max_sigma_xy=1.0, interpolation="bspline3").kernel_config(epipolar=False)


def _init(s, k, du=0.0, dv=0.0, quad=None):
    init = np.zeros(14)
    init[:8] = [
        s["truth"][k, 0] + du,
        s["ia"][k, 0],
        s["ia"][k, 1],
        s["truth"][k, 1] + dv,
        s["ia"][k, 2],
        s["ia"][k, 3],
        0.0,
        1.0,
    ]
    if quad is not None:
        init[8:] = quad
    return init


def test_kernel_interface_and_workspace(sphere):
    """The template side once, then the match; the serial entry (the one dispatch) gives the same numbers; the
    affine order at the same point is biased, the second order is not; a small workspace is refused."""
    s = sphere
    T = prepare_image(s["T"], "bspline3")
    S = prepare_image(s["S"], "bspline3")
    cfg = _cfg()
    ws = np.empty(K.workspace_size(6, 6))
    k = 10
    tu, tv = map(float, s["tp"][k])
    init = _init(s, k)
    o_aff = np.empty(K.N_OUT)
    o_q = np.empty(K.N_OUT)
    assert LK.ic_template_affine(T, tu, tv, cfg, ws) == 0
    assert LK.ic_match_affine(S, init, cfg, np.zeros(4), o_aff, ws) == 0
    assert LK.ic_template_quadratic(T, tu, tv, cfg, ws) == 0
    assert LK.ic_match_quadratic(S, init, cfg, np.zeros(4), o_q, ws) == 0
    assert np.abs(o_q[[K.OUT_U, K.OUT_V]] - s["truth"][k]).max() < 0.003
    assert np.abs(o_q[K.OUT_Q0 : K.OUT_Q0 + 6] - s["quad"][k]).max() < 3e-4
    assert abs(o_aff[K.OUT_U] - s["truth"][k, 0]) > 0.03  # the affine order at the same point is biased
    for kind, ref in ((K.KIND_AFFINE_IC, o_aff), (K.KIND_QUADRATIC_IC, o_q)):
        out = np.empty((1, K.N_OUT))
        LK.MATCH_SERIAL[kind](T, S, s["tp"][k : k + 1], init[None], cfg, np.zeros((1, 4)), out)
        assert np.allclose(out[0], ref, rtol=1e-12, atol=1e-12, equal_nan=True)
    # too small a workspace is refused, not overrun
    assert LK.ic_template_quadratic(T, tu, tv, cfg, np.empty(100)) == Status.INVALID_INPUT
    assert LK.ic_match_quadratic(S, init, cfg, np.zeros(4), o_q, np.empty(100)) == Status.INVALID_INPUT
    assert np.isnan(o_q[K.OUT_U])


@pytest.mark.parametrize("form", FORMS)
def test_failure_statuses(plane, form):
    s = plane
    P = LSMParams(formulation=form, warp="quadratic")
    flat = np.full((60, 60), 100.0)
    r = match_points(flat, flat, [[30, 30]], [[30, 30]], params=P)
    assert r.status[0] == Status.SINGULAR and r.n_params[0] == 0
    r = match_points(s["T"], s["S"], [[3, 60], [60, 60], [60, 60]], [[10, 60], [115, 60], [np.nan, 60]], params=P)
    assert list(r.status) == [Status.TEMPLATE_BORDER, Status.LEFT_IMAGE, Status.INVALID_INPUT]
    # a texture varying along u only: v not determinable -> SINGULAR; with a 35° epipolar line accepted
    uu, vv = np.meshgrid(np.arange(80.0), np.arange(80.0))
    stripes = 128 + 40 * np.cos(2 * np.pi * uu / 7.0) + 20 * np.cos(2 * np.pi * uu / 4.3 + 1.0)
    shifted = 128 + 40 * np.cos(2 * np.pi * (uu - 0.4) / 7.0) + 20 * np.cos(2 * np.pi * (uu - 0.4) / 4.3 + 1.0)
    r = match_points(stripes, shifted, [[40, 40]], [[40.0, 40.0]], params=P)
    assert r.status[0] == Status.SINGULAR
    a = np.deg2rad(35.0)
    epi = np.array([[40.4, 40.0, np.cos(a), np.sin(a)]])
    r = match_points(
        stripes, shifted, [[40, 40]], [[40.0, 40.0]], epipolar=epi, params=P.replace(interpolation="bspline3")
    )
    assert r.status[0] == Status.OK
    assert np.abs(r.points[0] - [40.4, 40.0]).max() < 0.02
    assert r.n_params[0] < 14  # the v-terms are suppressed
    with pytest.raises(InputError, match="init_affine"):
        match_points(s["T"], s["S"], s["tp"], s["truth"], params=P, init_affine=np.ones((2, 4)))
    with pytest.raises(InputError, match="approx_points"):
        match_points(s["T"], s["S"], s["tp"], s["truth"][:3], params=P)


def test_ic_template_shared_and_quadratic_start(sphere):
    """One template side serves several searches; starting from the exact second-order terms needs fewer
    iterations and lands on the same point (within the convergence threshold)."""
    s = sphere
    T = prepare_image(s["T"], "bspline3")
    S = prepare_image(s["S"], "bspline3")
    cfg = _cfg()
    ws = np.empty(K.workspace_size(6, 6))
    its0, its1 = [], []
    for k in range(len(s["tp"])):
        tu, tv = map(float, s["tp"][k])
        assert LK.ic_template_quadratic(T, tu, tv, cfg, ws) == 0
        o0, o1, ref = np.empty(K.N_OUT), np.empty(K.N_OUT), np.empty(K.N_OUT)
        st0 = LK.ic_match_quadratic(S, _init(s, k, 0.4, -0.3), cfg, np.zeros(4), o0, ws)
        st1 = LK.ic_match_quadratic(S, _init(s, k, 0.4, -0.3, s["quad"][k]), cfg, np.zeros(4), o1, ws)  # same template
        ws2 = np.empty(len(ws))
        LK.ic_template_quadratic(T, tu, tv, cfg, ws2)
        LK.ic_match_quadratic(S, _init(s, k, 0.4, -0.3), cfg, np.zeros(4), ref, ws2)
        assert st0 == st1 == 0 and np.allclose(o0, ref, rtol=1e-12, atol=1e-12)
        assert np.abs(o1[[K.OUT_U, K.OUT_V]] - o0[[K.OUT_U, K.OUT_V]]).max() < 0.004
        its0.append(o0[K.OUT_ITER])
        its1.append(o1[K.OUT_ITER])
    assert np.mean(its1) < np.mean(its0)
    # a template point too close to the border is refused before any search
    assert LK.ic_template_quadratic(T, 2.0, 2.0, cfg, ws) == Status.TEMPLATE_BORDER
    o = np.empty(K.N_OUT)
    assert LK.ic_match_quadratic(S, _init(s, 0), cfg, np.zeros(4), o, ws) == Status.INVALID_INPUT  # not prepared


def test_grower_compiles_only_the_kernel_in_use(tmp_path):
    """Dense matching with the quadratic IC kernel compiles neither the affine nor the forward kernels
    (a fresh process with an empty numba cache: what compiles shows in the dispatchers' signatures)."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from dapuzzo_nb.matching import lsm_forward as LF, lsm_kernels as LK\n"
        "from dapuzzo_nb.matching.dense import match_dense\n"
        "from dapuzzo_nb.matching.testing import speckle_pattern\n"
        "pat = speckle_pattern(200, seed=4)\n"
        "T = pat.render((120, 100)); S = np.roll(T, 2, axis=1)\n"
        "r = match_dense(T, [S], seeds=[[60.0, 50.0]], seeds_given=[[[62.0, 50.0]]], roi_polygon=[[30, 30], "
        "[90, 30], [90, 70], [30, 70]])\n"
        "assert r.n_points > 500, r.n_points\n"
        "print(len(LF.forward_match.signatures), len(LK.ic_match_affine.signatures), len(LK._ic_match.signatures), "
        "[str(s[0]) for s in LK._ic_match.signatures])\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    # one IC kernel, specialised for the second order (the constant ``quad`` argument), no forward kernel
    assert out.stdout.split()[:3] == ["0", "0", "1"] and "True" in out.stdout, out.stdout + out.stderr
