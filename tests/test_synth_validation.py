"""Chapter 6 on the synthetic dummy head: CMM profiles aligned to a truth(+noise) cloud, distances vs truth."""

import numpy as np
import pytest

from dapuzzo_nb.compare import apply_transform, compare_cloud_to_reference, facet_error_mm, rotation_angle_deg
from dapuzzo_nb.synth.head import DummyHead
from dapuzzo_nb.synth.validation import cmm_reference, truth_cloud, truth_clouds


@pytest.fixture(scope="module")
def scene():
    head = DummyHead()
    xyz, sigma, truth = truth_cloud(head, 1.5, noise_mm=0.2, seed=4)
    ref, ids, T = cmm_reference(head, seed=1)
    return head, xyz, sigma, truth, ref, ids, T


def test_truth_cloud_lies_on_the_head_with_the_noise_asked_for(scene):
    head, xyz, sigma, truth, *_ = scene
    assert np.abs(head.signed_distance(truth)).max() < 1e-6
    # isotropic noise of Helmert sigma 0.2 mm: per axis 0.2/sqrt(3)
    assert np.std(xyz - truth) == pytest.approx(0.2 / np.sqrt(3), rel=0.03)
    assert (sigma == 0.2).all()
    # seen from the cameras' side (-Y): every normal faces them
    assert (head.normals(truth) @ np.array([0.0, -1.0, 0.0]) > np.cos(np.radians(70.0)) - 1e-9).all()
    sizes = {k: len(v[0]) for k, v in truth_clouds(head, (2, 4), pixel_spacing_mm=1.5).items()}
    assert sizes["2 pixels"] == pytest.approx(4 * sizes["4 pixels"], rel=0.1)


def test_cmm_transform_recovered_and_distances_match_truth(scene):
    head, xyz, _, truth, ref, ids, T = scene
    assert len(ref) == 2448 and len(np.unique(ids)) == 37
    exact = compare_cloud_to_reference(truth, ref)
    dT = exact.transform @ np.linalg.inv(T)
    assert rotation_angle_deg(dT[:3, :3]) < 0.01 and np.linalg.norm(dT[:3, 3]) < 0.01
    assert exact.n_used > 0.9 * len(ref)
    # reference points (5 um CMM noise) on the exact cloud: distances are facet errors of the 1.5 mm
    # grid (thesis fig. 6.12) on the head's curvature (about 5 mm at the smallest) plus CMM noise
    d_true = -head.signed_distance(apply_transform(T, ref))  # measured (exact head) minus reference
    err = (exact.distances_mm - d_true)[exact.valid]
    e = facet_error_mm(2 * exact.cloud_spacing_mm, 5.0)
    # the thesis's three closest points on this coarse regular grid: many triples are nearly collinear rows, whose
    # planes tilt (the thesis compares with its densest cloud for this reason); 95 % stay within the facet error
    assert np.percentile(np.abs(err), 95) < e and np.median(np.abs(err)) < 0.1 * e
    assert abs(exact.signed_mean_mm) < 0.01
    robust = compare_cloud_to_reference(truth, ref, method="3nn-robust", initial_transform=exact.transform)
    err = (robust.distances_mm - d_true)[robust.valid]
    assert np.abs(err).max() < e  # the variant's well-shaped triangles: every distance within the facet error
    noisy = compare_cloud_to_reference(xyz, ref, check_reflection=False)
    dT = noisy.transform @ np.linalg.inv(T)
    assert rotation_angle_deg(dT[:3, :3]) < 0.05 and np.linalg.norm(dT[:3, 3]) < 0.05
    # 3nn planes through noisy points: |d| about the noise's normal component (0.2/sqrt(3) mm)
    assert 0.04 < noisy.abs_mean_mm < 0.12
    assert abs(noisy.signed_mean_mm) < 0.02
