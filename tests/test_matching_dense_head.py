"""Dense matching of the synthetic dummy head (validation triplet at half size, projected pattern,
noise σ = 2, blur 0.5, 8-bit) against the analytic surface. Full-size figures: bench/dense.py."""

from __future__ import annotations

import numpy as np
import pytest

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.pipeline import measure_session
from dapuzzo_nb.synth import DummyHead, RenderSettings
from dapuzzo_nb.synth.session import write_dummy_head_session


@pytest.fixture(scope="module")
def head_session(tmp_path_factory):
    d = tmp_path_factory.mktemp("head") / "session"
    write_dummy_head_session(d, "validation-triplet", seed=0, scale=0.5, settings=RenderSettings(supersampling=2))
    return d


def _distances(head, xyz):
    d = head.implicit_value(xyz)  # radial distance screens points far off the surface
    near = np.abs(d) < 3.0
    d[near] = head.signed_distance(xyz[near])
    return d


def _honesty(head, cloud):
    """median(|d| / σ_n), σ_n the point's σ along the true surface normal (0.674 for honest Gaussian σ)."""
    d = _distances(head, cloud.xyz)
    ok = np.abs(d) < 1.0
    n = head.normals(head.closest_points(cloud.xyz[ok]))
    sn = np.sqrt(np.einsum("ni,nij,nj->n", n, cloud.cov[ok], n))
    return float(np.median(np.abs(d[ok]) / sn))


def test_head_accuracy_half_size(head_session):
    s = Session.open(head_session)
    head = DummyHead.from_json((head_session / "truth" / "head.json").read_text())
    m = measure_session(s, template="centre", params="dummy", step=1, seeds="auto", roi="auto", min_images=None)
    cloud = m.cloud
    d = _distances(head, cloud.xyz)
    print(
        "points",
        len(cloud),
        "mean|d|",
        np.abs(d).mean(),
        "blunders",
        (np.abs(d) > 1).mean(),
        "ratio",
        _honesty(head, cloud),
    )
    # measured here (quadratic LSM, pooled variance): 10 129 points, mean |d| 0.048 mm (1 px ≈ 1 mm on the
    # head at this size), no blunders, median |d|/σ_n 0.77 (all search images required)
    assert len(cloud) > 8000
    assert np.abs(d).mean() < 0.08
    assert (np.abs(d) > 1.0).mean() < 0.002
    assert 0.5 < _honesty(head, cloud) < 0.9
    assert np.isfinite(cloud.xyz).all() and np.isfinite(cloud.cov).all()
    # every matched point was matched in both search images (default min_images = all)
    assert (m.dense.multi.status == 0).all()
    # the default min_images=1 grows farther (two rays suffice); full-size targets: test_matching_dense_fullsize.py
    m1 = measure_session(s, template="centre", params="dummy", step=1, seeds="auto", roi="auto")
    assert len(m1.cloud) > 1.5 * len(cloud)
    assert np.isfinite(m1.cloud.xyz).all()
