"""The tracker's kernels: the temporal LSM against the reference patches of a PatchPool, with and without the pool's
cache of the constant Hessian, on a speckle pair with a known sub-pixel shift."""

import numpy as np
import pytest

from dapuzzo_nb.matching import LSMParams
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.testing import speckle_pattern, warp_from_search
from dapuzzo_nb.tracking.kernels import PatchPool, extract_patches, hessian_params, patch_half, temporal_lsm

SIZE = 120
SHIFT = np.array([1.37, -0.62])


@pytest.fixture(scope="module")
def frames():
    pat = speckle_pattern(SIZE, seed=5)
    a = pat.render((SIZE, SIZE))
    b = pat.render((SIZE, SIZE), warp_from_search(np.eye(2), SHIFT))
    g = np.arange(25.3, SIZE - 25, 9.0)
    uu, vv = np.meshgrid(g, g + 0.4)
    return a, b, np.column_stack([uu.ravel(), vv.ravel()])


def _init(uv):
    init = np.zeros((len(uv), 14))
    init[:, 0] = np.round(uv[:, 0] + SHIFT[0])  # an integer start, as the grid search gives
    init[:, 3] = np.round(uv[:, 1] + SHIFT[1])
    init[:, [1, 5, 7]] = 1.0
    return init


def test_the_hessian_cache_gives_the_same_match_and_follows_a_new_patch(frames):
    a, b, uv = frames
    params = LSMParams(max_sigma0=25.0, max_sigma_xy=0.25, max_shift_xy=5.0, epi_weight=0.0)
    cfg = params.kernel_config(epipolar=False)
    kind = params.kind
    half = patch_half(cfg.half_x, cfg.half_y)
    patches, ok = extract_patches(a, uv, half)
    assert ok.all()
    n = len(uv)
    pool = PatchPool(1, patches.shape[1:], n_params=hessian_params(kind))
    slots = pool.alloc(n)[::-1].copy()  # any slot order
    pool.store(0, slots, patches)
    init = _init(uv)
    plain = temporal_lsm(kind, patches, b, init, cfg)
    assert (plain[:, C.OUT_STATUS] == 0).all()
    err = plain[:, [C.OUT_U, C.OUT_V]] - (uv + SHIFT)
    # (the templates are bilinear samples at sub-pixel positions: smoother than the search patches, a few 0.01 px)
    assert np.abs(err).max() < 0.1 and np.median(np.abs(err)) < 0.03, np.abs(err).max()
    first = temporal_lsm(kind, pool.patches[0], b, init, cfg, slots=slots, pool=pool, camera=0)
    assert pool.h0_ok[0][slots].all()
    again = temporal_lsm(kind, pool.patches[0], b, init, cfg, slots=slots, pool=pool, camera=0)
    assert np.array_equal(first, plain, equal_nan=True)
    assert np.array_equal(again, plain, equal_nan=True)
    # a new reference patch (the reference moved): its own Hessian, not the cached one
    moved, _ = extract_patches(a, uv + [0.5, 0.25], half)
    pool.store(0, slots[:5], moved[:5])
    assert not pool.h0_ok[0][slots[:5]].any()
    init2 = init.copy()
    init2[:5, 0] = np.round(uv[:5, 0] + 0.5 + SHIFT[0])
    init2[:5, 3] = np.round(uv[:5, 1] + 0.25 + SHIFT[1])
    fresh = temporal_lsm(kind, np.concatenate([moved[:5], patches[5:]]), b, init2, cfg)
    cached = temporal_lsm(kind, pool.patches[0], b, init2, cfg, slots=slots, pool=pool, camera=0)
    assert np.array_equal(cached, fresh, equal_nan=True)
    assert np.abs(cached[:5, [C.OUT_U, C.OUT_V]] - (uv[:5] + [0.5, 0.25] + SHIFT)).max() < 0.1
    # a pool grown after the first allocation keeps its patches, Hessians and flags
    more = pool.alloc(3 * n)
    assert pool.capacity >= 4 * n and not pool.h0_ok[0][more].any() and pool.h0_ok[0][slots[5:]].all()
    with pytest.raises(ValueError, match="pool"):
        temporal_lsm(kind, patches, b, init, cfg, slots=slots, pool=pool, camera=0)


def test_forward_kernels_keep_no_hessian():
    assert hessian_params(C.KIND_AFFINE_FORWARD) == 0 and hessian_params(C.KIND_QUADRATIC_FORWARD) == 0
    assert hessian_params(C.KIND_AFFINE_IC) == 8 and hessian_params(C.KIND_QUADRATIC_IC) == 14
    assert PatchPool(2, (17, 17), capacity=4, n_params=0).h0[0].shape == (4, 0)


def test_second_order_shape_removes_the_affine_bias_of_a_foreshortening_gradient():
    # a surface turning against the camera: the scale changes across the patch (search pixel u shows the pattern at
    # X = u + k (u - c)^2); the affine LSM, started from the carried local affine, is biased by k times the patch's
    # second moment, the second-order one is not. The tracker switches to it where the carried shape is strained.
    from dapuzzo_nb.tracking.tracker import _strained

    pat = speckle_pattern(SIZE, seed=7)
    a = pat.render((SIZE, SIZE))
    kk, c = 0.003, SIZE / 2
    uu, vv = np.meshgrid(np.arange(SIZE, dtype=float), np.arange(SIZE, dtype=float))
    b = pat.render_at(uu + kk * (uu - c) ** 2, vv)
    g = np.arange(30.0, SIZE - 30, 7.0)
    gu, gv = np.meshgrid(g, g)
    x0 = np.column_stack([gu.ravel(), gv.ravel()])
    # the true search position: u + k (u - c)^2 = x, and the local affine there (du/dx = 1 / (1 + 2 k (u - c)))
    u = c + (np.sqrt(1.0 + 4.0 * kk * (x0[:, 0] - c)) - 1.0) / (2.0 * kk)
    truth = np.column_stack([u, x0[:, 1]])
    errs = {}
    for warp in ("affine", "quadratic"):
        params = LSMParams(max_sigma0=25.0, max_sigma_xy=0.25, max_shift_xy=5.0, epi_weight=0.0, warp=warp)
        cfg = params.kernel_config(epipolar=False)
        patches, ok = extract_patches(a, x0, patch_half(cfg.half_x, cfg.half_y))
        init = np.zeros((len(x0), 14))
        init[:, 0], init[:, 3] = np.round(truth[:, 0]), np.round(truth[:, 1])
        init[:, 1] = 1.0 / (1.0 + 2.0 * kk * (truth[:, 0] - c))
        init[:, [5, 7]] = 1.0
        out = temporal_lsm(params.kind, patches, b, init, cfg)
        good = out[:, C.OUT_STATUS] == 0
        assert good.mean() > 0.9
        errs[warp] = np.median((out[good, C.OUT_U] - truth[good, 0]) * np.sign(truth[good, 0] - c + 1e-9))
    assert abs(errs["affine"]) > 0.03, errs  # k · mean x² over a 13 px patch ≈ 0.04 px, the sign of the gradient
    assert abs(errs["quadratic"]) < 0.01, errs
    carried = np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 1.0], [0.85, 0.02, 0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.12, 0, 1]])
    assert list(_strained(carried, 0.1)) == [False, True, True]
    assert not _strained(carried, None).any() and not _strained(carried, 0.2).any()
