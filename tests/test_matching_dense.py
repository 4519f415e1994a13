"""Dense matching (seeds, ROI, region growing, filters) on an exact synthetic plane seen by the
validation triplet at half resolution (analytic speckle, noise σ = 2 grey levels, 8-bit)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.dense import MatchingWarning, match_dense, status_summary
from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
from dapuzzo_nb.matching.presets import dense_preset, dense_preset_names
from dapuzzo_nb.matching.roi import overlap_mask, polygon_mask, voronoi_labels
from dapuzzo_nb.matching.testing import render_plane_view, speckle_pattern
from dapuzzo_nb.status import FILTER_GRID as ST_FILTER_GRID
from dapuzzo_nb.status import FILTER_NEIGHBOURHOOD as ST_FILTER_NEIGHBOURHOOD
from dapuzzo_nb.surface import cloud_from_dense
from dapuzzo_nb.synth import rig

P0 = np.array([-230.0, 0.0, -180.0])  # plane corner [mm]; the plane is Y = 0, facing the cameras (-Y)
EU = np.array([1.0, 0.0, 0.0])
EV = np.array([0.0, 0.0, 1.0])
NORMAL = np.array([0.0, -1.0, 0.0])


def _plane_images(cams, noise=2.0, seed=3, textured=True):
    pat = speckle_pattern(480, sigma_px=1.6, contrast=40.0, seed=seed)
    rng = np.random.default_rng(seed)
    imgs = []
    for c in cams:
        img = render_plane_view(pat, c, P0, EU, EV, 1.0) if textured else np.full((c.size[1], c.size[0]), 128.0)
        img = np.nan_to_num(img, nan=20.0) + rng.normal(0, noise, (c.size[1], c.size[0]))
        imgs.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return imgs


@pytest.fixture(scope="module")
def plane():
    cams = rig("validation-triplet", scale=0.5)
    return cams, _plane_images(cams)


def _plane_distance(xyz):
    return (xyz - P0) @ NORMAL


def _truth_uv(tcam, scam, tp):
    rays = tcam.rays(tp)
    C = tcam.projection_centre_mm
    lam = ((P0 - C) @ NORMAL) / (rays @ NORMAL)
    return scam.project(C + lam[:, None] * rays)


def test_presets_are_table_c1():
    from dapuzzo_nb import thesis_tables

    t = thesis_tables.load("C.1").set_index("parameter")
    assert dense_preset_names() == tuple(c.lower() for c in t.columns)
    for col in t.columns:
        p = dense_preset(col)
        assert p is dense_preset(col.upper())  # built once from the table, case-insensitive
        frac = lambda s: float(eval(s)) if "/" in s else float(s)  # noqa: E731
        assert p.search_shift == pytest.approx(frac(t.loc["search shift", col]))
        assert p.no_search_shift == pytest.approx(frac(t.loc["no search shift", col]))
        assert p.lsm.max_sigma0 == float(t.loc["max sigma 0", col])
        assert p.lsm.max_sigma_xy == float(t.loc["max sigma x y", col])
        assert p.lsm.max_shift_xy == float(t.loc["max x y [pixels]", col])
        assert p.max_shift_small == float(t.loc["max x y small [pixels]", col])
        assert p.patch_size == int(t.loc["patch size x y [pixels]", col])
        assert p.bigger_patch_size == int(t.loc["bigger p. size x y [pixels]", col])
        assert p.pixel_shift == int(float(t.loc["pixel shift [pixels]", col]))
        assert p.voronoi == int(t.loc["voronoi x y [pixels]", col])
        assert p.grid_size == int(t.loc["grid size x y [pixels]", col])
        w = t.loc["epi weight in P", col]
        assert p.lsm.epi_weight == (1.0 if w == "n" else float(w[:-1]))
        assert p.epi_patch_size == p.patch_size // 2 | 1  # "lsm/2", odd
        assert p.bigger_patch and p.close_the_gaps and p.use_epipolar
    with pytest.raises(InputError, match="preset 'nobody'"):
        dense_preset("nobody")
    with pytest.raises(InputError, match="pixel_shift"):
        dense_preset("dummy", pixel_shift=0)


def test_roi_polygon_and_voronoi():
    m = polygon_mask([[1.5, 1.5], [7.5, 1.5], [7.5, 5.5], [1.5, 5.5]], (10, 8))
    assert m.sum() == 6 * 4 and m[2, 2] and m[5, 7] and not m[6, 7] and not m[2, 1]
    with pytest.raises(InputError, match="zero area"):
        polygon_mask([[0, 0], [1, 1], [2, 2]], (10, 10))
    lab = voronoi_labels([[2.0, 2.0], [40.0, 2.0]], (50, 10), raster_px=5)
    assert (lab[:, :20] == 0).all() and (lab[:, 25:] == 1).all()


def test_dense_plane_automatic(plane):
    """Fully automatic: coverage, accuracy against the exact plane, honest σ, statuses for every node."""
    cams, imgs = plane
    t, s = cams[1], [cams[0], cams[2]]
    parts = []
    r = match_dense(
        imgs[1],
        [imgs[0], imgs[2]],
        template_camera=t,
        search_cameras=s,
        params="dummy",
        callback=lambda f, g: parts.append((int(g.matched.sum()), f)),
    )
    assert r.constrained and r.seeds.mode == "automatic" and r.seeds.accepted.sum() >= 5
    # partial results grow monotonically, the last report is complete
    counts = [p[0] for p in parts]
    assert len(parts) >= 2 and counts == sorted(counts) and 0 < counts[0] < counts[-1]
    # coverage of the grid nodes whose 13 px patch lies on the plane in every camera
    sees = overlap_mask(t, s, (1090.0, 1110.0), margin_px=8.0)
    cov = r.coverage(sees & r.roi_mask)
    print("coverage", cov, status_summary(r))
    assert cov >= 0.95
    # search positions against the exact correspondences
    for j, sc in enumerate(s):
        ok = r.multi.status[j] == 0
        err = np.linalg.norm(r.multi.points[j][ok] - _truth_uv(t, sc, r.template_points[ok]), axis=1)
        print("image", sc.name, "median err px", np.median(err), "p99.9", np.percentile(err, 99.9))
        assert np.median(err) < 0.05 and np.percentile(err, 99.9) < 0.5
    cloud, inter = cloud_from_dense(r, t, s)
    d = _plane_distance(cloud.xyz)
    sn = np.sqrt(np.einsum("i,nij,j->n", NORMAL, cloud.cov, NORMAL))
    ratio = np.median(np.abs(d) / sn)
    print(
        "points",
        len(cloud),
        "mean|d|",
        np.abs(d).mean(),
        "blunders",
        (np.abs(d) > 1).mean(),
        "median |d|/sigma_n",
        ratio,
    )
    assert np.abs(d).mean() < 0.1 and (np.abs(d) > 1.0).mean() <= 1e-3
    assert 0.55 < ratio < 0.8  # a-posteriori covariance (the thesis); measured 0.78
    assert np.isfinite(cloud.xyz).all() and np.isfinite(cloud.sigma).all()
    # every ROI node has a status; none silently NaN
    assert (r.grid.status[r.grid.status != -2] >= -1).all()


def test_manual_and_semi_automatic_seeds(plane):
    cams, imgs = plane
    t, s = cams[1], [cams[0], cams[2]]
    tp = np.array([[120.0, 100.0], [200.0, 140.0]])
    given = np.stack([_truth_uv(t, sc, tp) + 0.4 for sc in s])
    small = dense_preset("dummy", pixel_shift=4)
    roi = [[90, 70], [230, 70], [230, 170], [90, 170]]
    manual = match_dense(
        imgs[1],
        [imgs[0], imgs[2]],
        template_camera=t,
        search_cameras=s,
        params=small,
        seeds=tp,
        seeds_given=given,
        roi_polygon=roi,
    )
    assert manual.seeds.mode == "manual" and manual.seeds.accepted.all()
    for j, sc in enumerate(s):  # seeds refined from 0.4 px off to the truth
        assert np.abs(manual.seeds.points[j] - _truth_uv(t, sc, tp)).max() < 0.1
    semi = match_dense(
        imgs[1], [imgs[0], imgs[2]], template_camera=t, search_cameras=s, params=small, seeds=tp, roi_polygon=roi
    )
    assert semi.seeds.mode == "semi-automatic" and semi.seeds.accepted.all()
    inside = polygon_mask(roi, t.size)
    assert not (semi.grid.matched & ~inside[semi.grid.grid_v.astype(int)][:, semi.grid.grid_u.astype(int)]).any()
    assert semi.coverage() > 0.95 and abs(semi.n_points - manual.n_points) <= 0.02 * manual.n_points
    # grid step = pixel shift
    assert np.all(np.diff(semi.grid.grid_u) == 4)


def test_unconstrained_without_cameras(plane):
    cams, imgs = plane
    t, s = cams[1], [cams[0], cams[2]]
    roi = [[80, 60], [240, 60], [240, 180], [80, 180]]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        # a plane: the affine shape function is the exact model (the quadratic one doubles the bilinear
        # interpolation error there, docs/lsm_quadratic.md)
        r = match_dense(
            imgs[1],
            [imgs[0], imgs[2]],
            params=dense_preset("dummy", pixel_shift=3, lsm=dict(warp="affine")),
            roi_polygon=roi,
        )
    msgs = [str(x.message) for x in w if issubclass(x.category, MatchingWarning)]
    assert len(msgs) == 1 and "unconstrained" in msgs[0]
    assert not r.constrained and r.coverage() > 0.9
    for j, sc in enumerate(s):
        ok = r.multi.status[j] == 0
        err = np.linalg.norm(r.multi.points[j][ok] - _truth_uv(t, sc, r.template_points[ok]), axis=1)
        assert np.median(err) < 0.05 and np.percentile(err, 99) < 0.5


def test_bad_input(plane):
    cams, imgs = plane
    t, s = cams[1], [cams[0], cams[2]]
    kw = dict(template_camera=t, search_cameras=s, params=dense_preset("dummy", pixel_shift=4))
    with pytest.raises(InputError, match="ROI is empty"):
        match_dense(imgs[1], [imgs[0], imgs[2]], roi_mask=np.zeros((240, 320), bool), **kw)
    with pytest.raises(InputError, match="seeds: point 0 .* outside the image"):
        match_dense(imgs[1], [imgs[0], imgs[2]], seeds=[[500.0, 10.0]], **kw)
    with pytest.raises(InputError, match="inside the ROI"):
        match_dense(
            imgs[1], [imgs[0], imgs[2]], seeds=[[10.0, 10.0]], roi_polygon=[[100, 100], [150, 100], [150, 150]], **kw
        )
    # a search camera turned away: no overlap
    away = s[0].replace(rotation=s[0].rotation @ np.diag([-1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="do not overlap"):
        match_dense(imgs[1], [imgs[0]], template_camera=t, search_cameras=[away], params="dummy")
    # untextured images: no interest points → a clear error; with seeds: few points, statuses and a warning
    flat = _plane_images(cams, textured=False)
    with pytest.raises(InputError, match="interest point|could be matched"):
        match_dense(flat[1], [flat[0], flat[2]], **kw)
    with pytest.raises(InputError, match="could be matched"):
        match_dense(flat[1], [flat[0], flat[2]], seeds=[[160.0, 120.0]], **kw)
    with pytest.raises(InputError, match="search cameras"):
        match_dense(imgs[1], [imgs[0], imgs[2]], template_camera=t, search_cameras=[s[0]])


def test_filters_remove_blunders_and_folds():
    ny, nx, k = 12, 12, 1
    out = np.zeros((ny, nx, k, K.N_OUT))
    vv, uu = np.mgrid[0:ny, 0:nx].astype(float)
    out[..., 0, K.OUT_U] = 2.0 * uu * 1.1 + 5.0  # search grid = 1.1 × template grid (pixel shift 2)
    out[..., 0, K.OUT_V] = 2.0 * vv + 3.0
    out[..., 0, K.OUT_A0 + 1] = 1.1
    out[..., 0, K.OUT_A0 + 5] = 1.0
    out[..., 0, K.OUT_A0] = out[..., 0, K.OUT_U]
    out[..., 0, K.OUT_A0 + 3] = out[..., 0, K.OUT_V]
    status = np.zeros((ny, nx), np.int64)
    assert (neighbourhood_filter(status, out, 2, 15) == 0).all()
    assert (grid_regularization(status, out, 2) == 0).all()
    bad = out.copy()
    bad[5, 6, 0, K.OUT_U] += 1.5  # a 1.5 px blunder
    bad[2, 8, 0, K.OUT_A0 + 1] = 1.6  # affine disagreeing with the neighbours
    nf = neighbourhood_filter(status, bad, 2, 15, tol_px=1.0, tol_affine=0.2)
    assert set(zip(*np.nonzero(nf))) == {(5, 6), (2, 8)} and nf[5, 6] == ST_FILTER_NEIGHBOURHOOD
    fold = out.copy()
    fold[8, 3, 0, K.OUT_U] += 3.0  # beyond its right neighbour: the search grid folds
    st = status.copy()
    st[0, 11] = 5  # its neighbours gone: (0, 10)... isolated corner node (1, 11) stays with 2 neighbours
    st[1, 10] = 5
    st[0, 10] = 5
    gr = grid_regularization(st, fold, 2)
    assert gr[8, 3] == ST_FILTER_GRID
    assert gr[1, 11] == 0  # (0, 11) failed, (1, 11) keeps (2, 10), (2, 11): two neighbours
    st2 = st.copy()
    st2[2, 10] = 5
    assert grid_regularization(st2, out, 2)[1, 11] == ST_FILTER_GRID  # one neighbour left: removed


def test_any_rig_sizes_and_names():
    """Five cameras (face rig) and a stereo pair of two different image sizes, other camera names."""
    five = rig("face-five", scale=0.4)  # 256 x 192
    imgs = _plane_images(five, seed=5)
    r = match_dense(
        imgs[2],
        [imgs[j] for j in (0, 1, 3, 4)],
        template_camera=five[2],
        search_cameras=[five[j] for j in (0, 1, 3, 4)],
        params=dense_preset("dummy", pixel_shift=3),
        min_images=None,
    )
    assert r.search_names == ("cam1", "cam2", "cam4", "cam5") and r.n_points > 300
    assert (r.multi.status == 0).all()  # min_images=None: every point matched in all four search images
    cloud, _ = cloud_from_dense(r, five[2], [five[j] for j in (0, 1, 3, 4)])
    assert np.abs(_plane_distance(cloud.xyz)).mean() < 0.1
    # a pair: template 320 x 240, search camera 384 x 288 (other sensor), renamed
    a = rig("validation-triplet", scale=0.5)[1].replace(name="A")
    b = rig("validation-triplet", scale=0.6)[2].replace(name="B")
    ia, ib = _plane_images([a, b], seed=6)
    assert ib.shape == (288, 384)
    r2 = match_dense(ia, [ib], template_camera=a, search_cameras=[b], params=dense_preset("dummy", pixel_shift=3))
    ok = r2.multi.status[0] == 0
    err = np.linalg.norm(r2.multi.points[0][ok] - _truth_uv(a, b, r2.template_points[ok]), axis=1)
    assert r2.n_points > 1000 and np.median(err) < 0.05
