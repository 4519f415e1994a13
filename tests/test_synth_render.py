"""Rendering with exact ground truth: geometry, photometric consistency, occlusion, noise, errors."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import DummyHead, RenderSettings, projector, render_views, rig, visible_from


@pytest.fixture(scope="module")
def head():
    return DummyHead()


@pytest.fixture(scope="module")
def triplet(head):
    cams = rig("validation-triplet", scale=0.5)
    return cams, render_views(cams, head, RenderSettings(), projector=projector("validation-triplet"), seed=1)


def test_truth_reprojects_exactly_and_lies_on_the_surface(head, triplet):
    cams, res = triplet
    for cam, (img, truth) in zip(cams, res):
        h, w = img.shape
        assert img.dtype == np.uint8 and (w, h) == cam.size
        hit = truth["hit"]
        assert 0.25 < hit.mean() < 0.5
        vv, uu = np.nonzero(hit)
        X = truth["xyz_mm"][hit]
        err = cam.project(X) - np.column_stack([uu, vv])
        assert np.abs(err).max() < 0.01  # px
        assert np.abs(head.signed_distance(X)).max() < 1e-4  # mm
        np.testing.assert_allclose(truth["depth_mm"][hit], cam.depth(X), atol=1e-9)
        assert np.isnan(truth["xyz_mm"][~hit]).all() and np.isnan(truth["depth_mm"][~hit]).all()
        np.testing.assert_allclose(truth["normal"][hit], head.normals(X), atol=1e-9)
        assert (truth["visible"] <= hit).all()


def _patch_zncc(head, cams, res, a, b, n_patches, r=6, min_cos=0.5, seed=0):
    camA, camB = cams[a], cams[b]
    imgA, trA = res[a]
    imgB = res[b][0].astype(float)
    h, w = imgA.shape
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(20000):
        if len(out) >= n_patches:
            break
        u, v = rng.integers(r + 1, w - r - 1), rng.integers(r + 1, h - r - 1)
        if not trA["visible"][v - r - 1 : v + r + 2, u - r - 1 : u + r + 2].all():
            continue
        P = trA["xyz_mm"][v - r : v + r + 1, u - r : u + r + 1].reshape(-1, 3)
        N = trA["normal"][v - r : v + r + 1, u - r : u + r + 1].reshape(-1, 3)
        ok = True
        for cam in (camA, camB):
            d = cam.projection_centre_mm - P
            d /= np.linalg.norm(d, axis=1)[:, None]
            ok &= np.einsum("ij,ij->i", N, d).min() > min_cos
        if not ok or not visible_from(head, P, camB.projection_centre_mm).all():
            continue
        uvB = camB.project(P)
        if not camB.in_image(uvB, 1).all():
            continue
        g = map_coordinates(imgB, [uvB[:, 1], uvB[:, 0]], order=1)
        f = imgA[v - r : v + r + 1, u - r : u + r + 1].astype(float).ravel()
        f, g = f - f.mean(), g - g.mean()
        out.append(f @ g / np.sqrt((f @ f) * (g @ g)))
    return np.array(out)


def test_truth_correspondences_match_photometrically(head, triplet):
    """13×13 template patches vs the other images resampled at the truth points' projections."""
    cams, res = triplet
    for b in (0, 2):
        z = _patch_zncc(head, cams, res, 1, b, n_patches=60, seed=b)
        assert len(z) == 60
        assert z.min() > 0.9 and np.median(z) > 0.95
    # the same test with a wrong correspondence (1.5 px shift in the search image) fails
    cams_shift = list(cams)
    cams_shift[2] = cams[2].replace(xh_mm=cams[2].xh_mm + 1.5 * cams[2].pixel_mm[0])
    z = _patch_zncc(head, cams_shift, res, 1, 2, n_patches=60, seed=2)
    assert np.median(z) < 0.5


def test_nose_occludes_part_of_the_cheek_from_the_left_camera(head, triplet):
    cams, res = triplet
    left = cams[0]
    tr = res[1][1]
    X = tr["xyz_mm"][tr["hit"]]
    n = tr["normal"][tr["hit"]]
    d = left.projection_centre_mm - X
    dist = np.linalg.norm(d, axis=1)
    d /= dist[:, None]
    facing = np.einsum("ij,ij->i", n, d) > 0.1
    face = (np.abs(X[:, 0]) < 35) & (X[:, 1] < -60) & (np.abs(X[:, 2]) < 50)
    occluded = facing & face & ~visible_from(head, X, left.projection_centre_mm)
    assert occluded.sum() > 30
    P = X[occluded]
    assert (P[:, 0] > 3).all()  # on the right cheek beside the nose, hidden from the left camera
    t, hit = head.intersect(P + 1e-3 * n[occluded], d[occluded])
    assert hit.all()
    blocker = P + 1e-3 * n[occluded] + t[:, None] * d[occluded]
    assert (np.abs(blocker[:, 0]) < 20).all() and (blocker[:, 1] < -85).all()  # the nose
    # the left camera's ray toward each hidden point stops on the nose, nearer by several mm ...
    rays = left.rays(left.project(P))
    t, hit = head.intersect(left.projection_centre_mm[None], rays)
    assert hit.all() and (t < np.linalg.norm(P - left.projection_centre_mm, axis=1) - 3.0).all()
    # ... and so does the left camera's truth at the nearest pixels (but for edge pixels)
    uv = np.rint(left.project(P)).astype(int)
    seen = res[0][1]["xyz_mm"][uv[:, 1], uv[:, 0]]
    assert (left.depth(seen) < left.depth(P) - 3.0).mean() > 0.8


def test_lit_flag_matches_projector_visibility(head, triplet):
    cams, res = triplet
    proj = projector("validation-triplet")
    tr = res[1][1]
    X = tr["xyz_mm"][tr["hit"]]
    expect = visible_from(head, X, proj.projection_centre_mm) & proj.in_image(proj.project(X), 1.0)
    got = tr["visible"][tr["hit"]]
    assert (~got).sum() > 50  # there are projector shadows
    assert (expect == got).mean() > 0.999


def test_noise_level_and_black_background(triplet):
    cams, res = triplet
    s = RenderSettings()
    img, tr = res[1]
    far = ~tr["hit"]
    far[:, 40:-40] = False  # image borders, away from the head
    bg = img[far].astype(float)
    assert abs(bg.mean() - (s.offset_grey + s.gain_grey * s.background_radiance)) < 0.3
    assert 1.8 < bg.std() < 2.25
    resid = img.astype(float) - tr["clean_grey"]
    assert 1.9 < resid[tr["hit"]].std() < 2.15  # σ = 2 grey levels plus quantization


def test_determinism_and_seed(head):
    cams = rig("validation-triplet", scale=0.25)[:1]
    st = RenderSettings(supersampling=1)
    a = render_views(cams, head, st, projector=projector(), seed=5)[0][0]
    b = render_views(cams, head, st, projector=projector(), seed=5)[0][0]
    c = render_views(cams, head, st, projector=projector(), seed=6)[0][0]
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 5  # other slide and noise
    # without quantization: float grey = clean grey + noise, noise-free with σ = 0
    st = RenderSettings(supersampling=1, quantize=False, noise_sigma_grey=0.0)
    img, tr = render_views(cams, head, st, projector=projector(), seed=5)[0]
    assert img.dtype == np.float32 and np.allclose(img, tr["clean_grey"], atol=1e-3)
    assert np.abs(img - a).max() < 12  # same scene as the 8-bit image, up to noise and rounding


def test_without_projection_is_weakly_textured(head, triplet):
    cams = rig("validation-triplet", scale=0.5)[1:2]
    img, tr = render_views(cams, head, RenderSettings(), projector=None, seed=1)[0]
    assert np.array_equal(tr["visible"], tr["hit"])
    with_p = triplet[1][1]
    from scipy.ndimage import binary_erosion

    m = binary_erosion(tr["hit"] & with_p[1]["visible"], iterations=5)

    def local_contrast(g):
        from scipy.ndimage import uniform_filter

        hp = g - uniform_filter(g, 7)
        return np.sqrt(np.mean(hp[m] ** 2))

    weak, strong = local_contrast(tr["clean_grey"]), local_contrast(with_p[1]["clean_grey"])
    assert weak < 0.25 * strong
    assert weak > 1.0  # but not blank (σ of the noise is 2)


def test_bad_arguments(head):
    cams = rig("validation-triplet", scale=0.25)
    with pytest.raises(InputError, match="supersampling"):
        RenderSettings(supersampling=0)
    with pytest.raises(InputError, match="noise_sigma_grey"):
        RenderSettings(noise_sigma_grey=-1.0)
    with pytest.raises(InputError, match="cameras"):
        render_views([], head)
    with pytest.raises(InputError, match="head"):
        render_views(cams, "head")
    with pytest.raises(InputError, match="projector"):
        render_views(cams, head, projector="slide")
    with pytest.raises(InputError, match="pattern shape"):
        render_views(cams, head, projector=projector(), pattern=np.zeros((10, 10)))


def test_correspondences_are_the_truth_of_dense_matching(head, triplet):
    from dapuzzo_nb.synth import correspondences

    cams, res = triplet
    uv, valid = correspondences(res[1][1], cams[2], head, margin_px=1.0)
    tr_b = res[2][1]
    assert valid.sum() > 0.7 * res[1][1]["visible"].sum()
    assert np.isnan(uv[~valid]).all() and np.isfinite(uv[valid]).all()
    # B's own truth, bilinearly interpolated at uv, is the same surface point (smooth parts)
    X = res[1][1]["xyz_mm"][valid]
    p = uv[valid]
    XB = np.stack(
        [map_coordinates(np.nan_to_num(tr_b["xyz_mm"][..., k]), [p[:, 1], p[:, 0]], order=1) for k in range(3)], axis=1
    )
    near = map_coordinates(tr_b["hit"].astype(float), [p[:, 1], p[:, 0]], order=1) > 0.999
    err = np.linalg.norm(XB[near] - X[near], axis=1)
    assert np.median(err) < 0.02 and (err < 0.5).mean() > 0.95  # mm; misses: depth edges (pixel ≈ 1 mm)
    # points hidden from B (the nose's shadow side) are not valid
    hidden = res[1][1]["visible"] & ~valid
    assert hidden.sum() > 20
    with pytest.raises(InputError, match="truth_a"):
        correspondences({}, cams[2], head)


def test_skin_stays_glued_where_the_expression_moves_the_features():
    # the cheeks puff and the brows rise by changing the head's features; the texture is a function of the material
    # point (the rest head's point in the same direction), so the rest head must be the sequence's, not the
    # frame's head without its mouth opening (that made the skin slide: 31 % of the points > 0.5 mm off)
    from dapuzzo_nb.synth.head_motion import frame_motion, head_at, material_positions

    cams = rig("validation-triplet", scale=0.5)
    rest = DummyHead()
    s0, s8 = frame_motion(0, 16, "expression"), frame_motion(8, 16, "expression")
    st = RenderSettings(supersampling=1)
    m0 = render_views(cams[1:2], head_at(rest, s0), st, projector=None)[0][1]["material_mm"]
    mat = m0[4:-4:3, 4:-4:3].reshape(-1, 3)
    mat = mat[np.isfinite(mat).all(axis=1)]
    uv = cams[1].project(material_positions(rest, s8, mat))
    for kw, ok in (({"rest": rest}, True), ({}, False)):
        m8 = render_views(cams[1:2], head_at(rest, s8), st, projector=None, **kw)[0][1]["material_mm"]
        back = np.stack([map_coordinates(m8[..., i], [uv[:, 1], uv[:, 0]], order=1) for i in range(3)], 1)
        d = np.linalg.norm(back - mat, axis=1)
        d = d[np.isfinite(d)]
        assert len(d) > 1000
        if ok:  # bilinear interpolation of the material map only
            assert np.median(d) < 0.02 and np.quantile(d, 0.9) < 0.1 and np.mean(d > 0.5) < 0.01
        else:
            assert np.quantile(d, 0.9) > 1.0
    with pytest.raises(InputError, match="semi-axes"):
        render_views(cams[1:2], rest, rest=rest.replace(centre_mm=(1.0, 0.0, 0.0)))
