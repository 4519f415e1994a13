"""Dense matching on scenes the synthetic head is not: farther and larger scenes, 16-bit images, a rectified
parallel pair, a camera that sees nothing, a depth discontinuity (issue 14). Each case failed before the rules
became scale-free and the growing restarted."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dapuzzo_nb import status as S
from dapuzzo_nb.acquisition.session import write_image
from dapuzzo_nb.camera import write_calibration
from dapuzzo_nb.camera.opencv import from_opencv
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.dense import match_dense
from dapuzzo_nb.matching.presets import dense_preset, sigma0_factor
from dapuzzo_nb.matching.seeds import depth_range_from_disparity_px, search_depth_range_mm
from dapuzzo_nb.matching.testing import render_plane_view, speckle_pattern
from dapuzzo_nb.pipeline import measure_session
from dapuzzo_nb.surface import cloud_from_dense, forward_intersection
from dapuzzo_nb.synth import rig
from tests.test_matching_dense import NORMAL, P0, _plane_images

STEP = dense_preset("dummy", pixel_shift=3)


@pytest.fixture(scope="module")
def plane():
    cams = rig("validation-triplet", scale=0.5)
    imgs = _plane_images(cams)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = match_dense(
            imgs[1], [imgs[0], imgs[2]], template_camera=cams[1], search_cameras=[cams[0], cams[2]], params=STEP
        )
    return cams, imgs, r


def _scaled(cam, f):
    return cam.replace(projection_centre_mm=cam.projection_centre_mm * f)


def test_a_scene_thirty_times_farther_keeps_its_points(plane):
    """The same images with every distance × 30 (a wall at 30 m, or a calibration in other units): the relative
    blunder rules keep the same points; the thesis's absolute 1.5 mm (kept as an option) drops nearly all."""
    cams, _, r = plane
    near, ni = cloud_from_dense(r, cams[1], [cams[0], cams[2]])
    far_cams = [_scaled(c, 30.0) for c in cams]
    far, fi = cloud_from_dense(r, far_cams[1], [far_cams[0], far_cams[2]])
    assert len(near) > 0.97 * r.n_points and len(far) == len(near)
    np.testing.assert_array_equal(ni.status, fi.status)
    np.testing.assert_allclose(far.xyz, 30.0 * near.xyz, rtol=1e-7, atol=1e-6)
    assert np.median(far.sigma) > 1.5  # σ beyond the thesis's absolute limit
    assert np.abs((far.xyz / 30.0 - P0) @ NORMAL).mean() < 0.05  # still on the plane
    thesis, ti = cloud_from_dense(r, far_cams[1], [far_cams[0], far_cams[2]], blunders="thesis")
    assert len(thesis) < 0.5 * len(near)
    assert any("blunders" in m or "blunder rule" in m for m in ti.messages)  # and it says so
    # the low-level intersection has no absolute rule by default either
    uv = np.stack([c.project(far.xyz[:50]) for c in far_cams], axis=1)
    assert (forward_intersection(far_cams, uv, 0.05).status == S.OK).all()


def test_16_bit_images_give_the_same_points_as_their_8_bit_version(plane, tmp_path):
    cams, imgs, r8 = plane
    imgs16 = [(img.astype(np.uint16) * 257) for img in imgs]
    assert sigma0_factor(imgs16[1], [imgs16[0], imgs16[2]]) == pytest.approx(257.0)
    assert sigma0_factor(imgs[1], [imgs[0], imgs[2]]) == pytest.approx(1.0)
    r16 = match_dense(
        imgs16[1], [imgs16[0], imgs16[2]], template_camera=cams[1], search_cameras=[cams[0], cams[2]], params=STEP
    )
    assert r16.params.lsm.max_sigma0 == pytest.approx(257.0 * STEP.lsm.max_sigma0)
    np.testing.assert_array_equal(r16.template_points, r8.template_points)
    np.testing.assert_allclose(r16.multi.points, r8.multi.points, atol=1e-6)
    # the same through a session folder (16-bit PNGs, read as stored)
    d8, d16 = tmp_path / "s8", tmp_path / "s16"
    for d, ims in ((d8, imgs), (d16, imgs16)):
        write_calibration(d / "calibration.toml", cams)
        for c, img in zip(cams, ims):
            write_image(d, c.name, 0, img)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m8 = measure_session(d8, template="centre", step=3, seeds="auto", roi="auto")
        m16 = measure_session(d16, template="centre", step=3, seeds="auto", roi="auto")
    assert len(m16.cloud) == len(m8.cloud) > 3000
    np.testing.assert_allclose(m16.cloud.xyz, m8.cloud.xyz, atol=1e-6)


def test_noisier_images_get_a_proportionally_higher_sigma0_limit():
    from scipy import ndimage

    rng = np.random.default_rng(0)
    texture = 128 + 12 * ndimage.gaussian_filter(rng.standard_normal((120, 160)), 2.0)
    clean = texture + rng.normal(0, 1.0, texture.shape)
    noisy = texture + rng.normal(0, 12.0, texture.shape)
    assert sigma0_factor(clean, [clean]) == pytest.approx(1.0)  # cleaner than the thesis's images: its value
    assert sigma0_factor(noisy, [noisy]) == pytest.approx(12.0 / 2.5, rel=0.15)  # proportional to the noise
    assert sigma0_factor(clean / 255.0, [clean / 255.0]) == pytest.approx(1 / 255.0)  # float images in [0, 1]
    assert sigma0_factor(clean, [noisy]) == pytest.approx(sigma0_factor(noisy, [noisy]), rel=0.01)  # the noisiest


# ---- a rectified parallel pair (no convergence), a plate in front of a wall ------------------------------------
F_PX, BASE_MM, W, H = 400.0, 60.0, 320, 240
WALL_Z, PLATE_Z = 1500.0, 1000.0  # mm; 25 and 17 baselines: far beyond the convergence rule's 5-15


def _pair():
    K = np.array([[F_PX, 0, (W - 1) / 2], [0, F_PX, (H - 1) / 2], [0, 0, 1]])
    left = from_opencv("left", (W, H), K, np.zeros(5), R=np.eye(3), t=np.zeros(3), pixel_mm=0.01)
    right = from_opencv("right", (W, H), K, np.zeros(5), R=np.eye(3), t=np.array([-BASE_MM, 0, 0]), pixel_mm=0.01)
    return left, right


def _depth_along(cam, z):
    """Distance along each pixel's ray to the plane Z = z (OpenCV frame of the left camera)."""
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = cam.rays(np.c_[uu.ravel(), vv.ravel()])
    return ((z - cam.projection_centre_mm[2]) / rays[:, 2]).reshape(H, W)


def _scene(with_plate: bool, seed: int = 5):
    """Images of the wall (and the plate X in [0, 400] mm, Y in [-250, 250] mm) with noise σ = 2, 8-bit."""
    wall = speckle_pattern(700, seed=seed)
    plate = speckle_pattern(300, seed=seed + 1)
    rng = np.random.default_rng(seed)
    out = []
    for cam in _pair():
        img = render_plane_view(wall, cam, (-900.0, -700.0, WALL_Z), (1, 0, 0), (0, 1, 0), F_PX / WALL_Z)
        if with_plate:
            p = render_plane_view(plate, cam, (0.0, -250.0, PLATE_Z), (1, 0, 0), (0, 1, 0), F_PX / PLATE_Z)
            uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
            rays = cam.rays(np.c_[uu.ravel(), vv.ravel()])
            lam = (PLATE_Z - cam.projection_centre_mm[2]) / rays[:, 2]
            X = cam.projection_centre_mm + lam[:, None] * rays
            on = ((X[:, 0] >= 0) & (X[:, 0] <= 400) & (X[:, 1] >= -250) & (X[:, 1] <= 250)).reshape(H, W)
            img = np.where(on, p, img)
        img = img + rng.normal(0, 2.0, img.shape)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out


def _true_disparity(tp, with_plate):
    left, _ = _pair()
    rays = left.rays(tp)
    d = np.full(len(tp), F_PX * BASE_MM / WALL_Z)
    if with_plate:
        X = (PLATE_Z / rays[:, 2])[:, None] * rays
        on = (X[:, 0] >= 0) & (X[:, 0] <= 400) & (X[:, 1] >= -250) & (X[:, 1] <= 250)
        d[on] = F_PX * BASE_MM / PLATE_Z
    return d


def test_a_rectified_parallel_pair_gets_its_seeds_matched():
    left, right = _pair()
    imgs = _scene(False)
    rng = search_depth_range_mm(left, [right])
    assert rng[0] < 0.2 * WALL_Z and rng[1] > 20 * WALL_Z  # the whole overlap, not a convergence guess
    r = match_dense(imgs[0], [imgs[1]], template_camera=left, search_cameras=[right], params=STEP)
    assert r.seeds.accepted.sum() >= 10
    d = r.template_points[:, 0] - r.multi.points[0][:, 0]
    truth = _true_disparity(r.template_points, False)
    assert r.coverage() > 0.85 and np.median(np.abs(d - truth)) < 0.05
    cloud, _ = cloud_from_dense(r, left, [right])
    assert len(cloud) > 0.95 * r.n_points and np.abs(np.median(cloud.xyz[:, 2]) - WALL_Z) < 1.0
    # a disparity range instead of a depth range (--disparity-range): 16 px is the wall at 1500 mm
    near, far = depth_range_from_disparity_px(left, right, (12.0, 20.0))
    assert near < WALL_Z < far and far < 3 * WALL_Z
    r2 = match_dense(
        imgs[0], [imgs[1]], template_camera=left, search_cameras=[right], params=STEP, disparity_range_px=(12.0, 20.0)
    )
    assert r2.depth_range_mm == pytest.approx((near, far)) and r2.coverage() > 0.85
    with pytest.raises(InputError, match="disparity range"):
        depth_range_from_disparity_px(left, right, (500.0, 600.0))  # no depth gives it inside the image
    with pytest.raises(InputError, match="not both"):
        match_dense(
            imgs[0],
            [imgs[1]],
            template_camera=left,
            search_cameras=[right],
            depth_range_mm=(1, 2),
            disparity_range_px=(1, 2),
        )


def test_a_region_cut_off_by_a_discontinuity_is_restarted():
    """One seed on the wall: the growing stops at the plate's edge (a 8 px jump in disparity); the restart finds
    the plate. Without restarts (the thesis's strategy alone) the plate stays unmatched."""
    left, right = _pair()
    imgs = _scene(True)
    seed = [[40.0, 120.0]]  # on the wall, left of the plate
    kw = dict(template_camera=left, search_cameras=[right], seeds=seed)
    once = match_dense(imgs[0], [imgs[1]], params=STEP.replace(restarts=0), **kw)
    again = match_dense(imgs[0], [imgs[1]], params=STEP, **kw)
    truth_once = _true_disparity(once.template_points, True)
    on_plate = np.isclose(truth_once, F_PX * BASE_MM / PLATE_Z)
    assert on_plate.sum() < 100  # the plate was not reached from the wall
    tp = again.template_points
    d = tp[:, 0] - again.multi.points[0][:, 0]
    truth = _true_disparity(tp, True)
    plate = np.isclose(truth, F_PX * BASE_MM / PLATE_Z)
    # plate pixels of the template: X in [0, 400] at Z = 1000 → u from 159.5 to 319.5, |v| ≤ 100 px
    assert plate.sum() > 0.8 * (150 / 3) * (190 / 3)
    assert np.median(np.abs(d[plate] - truth[plate])) < 0.05
    assert again.restarts and sum(x["accepted"] for x in again.restarts) >= 1


def test_a_camera_that_sees_nothing_is_reported(plane):
    cams, imgs, _ = plane
    rng = np.random.default_rng(1)
    black = np.clip(rng.normal(3.0, 1.0, imgs[2].shape), 0, 255).astype(np.uint8)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        r = match_dense(
            imgs[1], [imgs[0], black], template_camera=cams[1], search_cameras=[cams[0], cams[2]], params=STEP
        )
    assert r.n_points > 3000  # the two other cameras still measure
    msg = [m for m in r.messages if "contributes to no point" in m]
    assert len(msg) == 1 and "'right'" in msg[0] and any("contributes to no point" in str(x.message) for x in w)
    _, inter = cloud_from_dense(r, cams[1], [cams[0], cams[2]])
    assert any("'right' contributes to no point" in m for m in inter.messages)
