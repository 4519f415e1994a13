"""The surface chain on a synthetic head-sized sphere: intersection → cloud → table 6.1 → mesh → files."""

import numpy as np
import pytest

from dapuzzo_nb.surface import (
    IntersectionStatus,
    cloud_from_intersection,
    edge_lengths_mm,
    find_blunders,
    forward_intersection,
    mesh_from_cloud,
    precision_table,
    read_point_cloud,
    write_point_cloud,
)
from dapuzzo_nb.synth.rigs import rig

CENTRE = np.array([0.0, 60.0, 10.0])
RADIUS = 110.0


def _sphere_hits(cam, px):
    """First intersection of the template rays with the sphere; NaN rows where the ray misses."""
    d = cam.rays(px)
    o = cam.projection_centre_mm - CENTRE
    b = d @ o
    disc = b**2 - (o @ o - RADIUS**2)
    t = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
    return cam.projection_centre_mm + d * t[:, None]


@pytest.fixture(scope="module")
def scene():
    cams = rig("validation-triplet", scale=0.5)  # 320×240, distortion on
    tmpl = cams[1]
    us, vs = np.meshgrid(np.arange(4.0, 316.0, 4.0), np.arange(4.0, 236.0, 4.0))
    px = np.column_stack([us.ravel(), vs.ravel()])
    X = _sphere_hits(tmpl, px)
    hit = np.isfinite(X).all(axis=1)
    px, X = px[hit], X[hit]
    uv = np.stack([c.project(X) for c in cams], axis=1)
    uv[:, 1] = px
    for j, c in enumerate(cams):
        uv[~c.in_image(uv[:, j]), j] = np.nan
    return cams, px, X, uv


def test_chain(scene, tmp_path):
    cams, px, X, uv = scene
    rng = np.random.default_rng(11)
    sig = 0.1
    noisy = uv + rng.normal(0, sig, uv.shape)
    noisy[:, 1] = px  # the template positions are the fixed grid (LSM moves the search patches)
    sigma_px = np.full(uv.shape, sig)
    sigma_px[:, 1] = 1e-3
    blunders = rng.choice(len(X), 5, replace=False)
    noisy[blunders, 0, 0] += 30.0
    res = forward_intersection(cams, noisy, sigma_px, variance="a-posteriori")
    assert res.counts()["blunder"] == 0  # no absolute rule by default
    # the thesis's absolute rule (σ > 1.5 mm) and the scale-free rules of the point set find the same five
    thesis = forward_intersection(cams, noisy, sigma_px, variance="a-posteriori", blunder_mm=1.5)
    res, counts = find_blunders(cams, noisy, res)
    assert set(np.flatnonzero(thesis.status == IntersectionStatus.BLUNDER)) == set(blunders)
    assert any(c == 5 for c in counts.values()) and res.messages == ()  # 5 of 2500: below the reported share
    assert res.counts()["blunder"] == 5 and set(np.flatnonzero(res.status == IntersectionStatus.BLUNDER)) == set(
        blunders
    )
    ok = res.status == IntersectionStatus.OK
    assert ok.sum() == len(X) - 5
    err = res.xyz[ok] - X[ok]
    assert np.sqrt((err**2).sum(axis=1).mean()) / np.sqrt(np.mean(res.sigma[ok] ** 2)) == pytest.approx(1.0, abs=0.15)
    grey = rng.integers(0, 256, len(X))
    cloud_all = cloud_from_intersection(res, noisy, colour=grey, keep="ok+blunder")
    cloud_ok = cloud_from_intersection(res, noisy, colour=grey)
    assert len(cloud_all) == len(X) and len(cloud_ok) == len(X) - 5
    on8 = (cloud_all.template_pixels("centre") % 8 == 4).all(axis=1)
    t = precision_table({"4 pixels": cloud_all, "8 pixels": cloud_all.subset(on8)})
    assert t.loc["4 pixels", "points"] == len(X) and t.loc["4 pixels", "- pt"] == 5
    assert t.loc["4 pixels", "σ̄<1.5"] == pytest.approx(res.sigma[ok].mean())
    assert t.loc["4 pixels", "max σ"] == pytest.approx(res.sigma.max())
    assert t.loc["8 pixels", "points"] == on8.sum()
    # files keep everything the table needs
    p = write_point_cloud(tmp_path / "head.ply", cloud_all)
    back = read_point_cloud(p)
    assert precision_table({"4 pixels": back}).equals(precision_table({"4 pixels": cloud_all}))
    np.testing.assert_array_equal(back.diagnostics["status"], res.status)
    # mesh of the accepted points, in the template image
    m = mesh_from_cloud(cloud_ok, "centre", image_size=cams[1].size)
    L = edge_lengths_mm(m.vertices, m.faces)
    assert np.median(L) == pytest.approx(5.5, abs=0.5)  # 4 px at ≈ 1 mm/px, diagonals included
    assert L.max() < 3.5 * np.median(L)  # default limit: 3 × the median edge of the full triangulation
    m10 = mesh_from_cloud(cloud_ok, "centre", max_edge_mm=10.0, image_size=cams[1].size)
    assert edge_lengths_mm(m10.vertices, m10.faces).max() <= 10.0 and m10.n_faces < m.n_faces
    np.testing.assert_allclose(m.pixels(cams[1].size), cloud_ok.template_pixels("centre")[m.point_index], atol=1e-9)
    # nearly every grid cell inside the silhouette gives two triangles
    assert m.n_faces > 1.6 * len(cloud_ok)
