"""Issue targets of dense matching on the full-size synthetic dummy head (validation triplet 640×480,
projected pattern, noise σ = 2 grey, blur σ = 0.5 px, 8-bit), against the analytic surface."""

from __future__ import annotations

import numpy as np
import pytest

from dapuzzo_nb.matching.dense import match_dense
from dapuzzo_nb.matching.presets import dense_preset
from dapuzzo_nb.surface import cloud_from_dense
from dapuzzo_nb.synth import DummyHead, RenderSettings, projector, render_views, rig
from dapuzzo_nb.synth.render import correspondences


@pytest.fixture(scope="module")
def scene():
    cams = rig("validation-triplet")
    head = DummyHead()
    views = render_views(cams, head, RenderSettings(), projector=projector("validation-triplet"), seed=1)
    return cams, head, [v[0] for v in views], [v[1] for v in views]


def _measure(scene, warp):
    cams, head, imgs, truth = scene
    r = match_dense(
        imgs[1],
        [imgs[0], imgs[2]],
        template_camera=cams[1],
        search_cameras=[cams[0], cams[2]],
        params=dense_preset("dummy", lsm=dict(warp=warp)),
    )
    cloud, _ = cloud_from_dense(r, cams[1], [cams[0], cams[2]])
    return r, cloud


def _accuracy(head, cloud):
    d = head.implicit_value(cloud.xyz)
    near = np.abs(d) < 3.0
    d[near] = head.signed_distance(cloud.xyz[near])
    ok = np.abs(d) < 1.0
    n = head.normals(head.closest_points(cloud.xyz[ok]))
    sigma_n = np.sqrt(np.einsum("ni,nij,nj->n", n, cloud.cov[ok], n))
    return float(np.abs(d).mean()), float((~ok).mean()), float(np.median(np.abs(d[ok]) / sigma_n))


def test_full_size_head_meets_the_targets(scene):
    cams, head, imgs, truth = scene
    r, cloud = _measure(scene, "quadratic")
    all_see = truth[1]["visible"].copy()
    for j in (0, 2):
        all_see &= correspondences(truth[1], cams[j], head, margin_px=8)[1]
    coverage = r.coverage(all_see & r.roi_mask)
    mean_d, blunders, honesty = _accuracy(head, cloud)
    print(
        f"points {len(cloud)} coverage {coverage:.3f} mean|d| {mean_d:.4f} mm blunders {100 * blunders:.3f} % "
        f"median|d|/sigma_n {honesty:.3f}"
    )
    assert coverage >= 0.95
    assert mean_d <= 0.05
    assert blunders <= 0.001
    assert 0.55 <= honesty <= 0.8
    assert np.isfinite(cloud.xyz).all() and np.isfinite(cloud.cov).all()


def test_affine_lsm_shows_the_curvature_bias(scene):
    """The thesis's affine shape function on the curved head: several times the error, and σ too small."""
    _, head, _, _ = scene
    _, cloud = _measure(scene, "affine")
    mean_d, _, honesty = _accuracy(head, cloud)
    print(f"affine: mean|d| {mean_d:.4f} mm median|d|/sigma_n {honesty:.3f}")
    assert mean_d > 0.08 and honesty > 2.0
