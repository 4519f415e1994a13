"""Point-to-surface distances (thesis §6.3.2) against analytic surfaces with exact closest points."""

import math

import numpy as np
import pytest

from dapuzzo_nb.compare import (
    STATUS_OK,
    STATUS_OUTSIDE,
    cloud_spacing_mm,
    estimate_normals,
    facet_error_mm,
    mesh_25d,
    point_distances,
    viewing_side,
)
from dapuzzo_nb.compare.analytic import offset_along_normal, sphere_cap, wavy_height, wavy_height_field, wavy_normals
from dapuzzo_nb.errors import InputError

R = 20.0  # sphere radius [mm]


@pytest.fixture(scope="module")
def cap():
    return sphere_cap(R, 1.0, 0.5)


def _sphere_refs(n=400, seed=0, max_angle=0.9, offset=1.0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(4 * n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    u = u[u[:, 2] > math.cos(max_angle)][:n]
    t = rng.uniform(-offset, offset, len(u))
    return u * (R + t)[:, None], R - (R + t)  # points, exact signed distance (measured − reference)


def test_facet_error_formula_thesis_numbers():
    # thesis §6.3.2: l = 0.5 mm, r = 5 mm -> e = r(1 - cos asin(l/2r)) = 0.0063 mm ("0.01 mm")
    assert facet_error_mm(0.5, 5.0) == pytest.approx(5.0 * (1.0 - math.sqrt(1.0 - 0.05**2)), rel=1e-12)
    assert facet_error_mm(0.5, 5.0) == pytest.approx(0.0062539, abs=1e-7)
    assert facet_error_mm(10.0, 5.0) == pytest.approx(5.0)  # half circle: l = 2r
    assert facet_error_mm(0.0, 5.0) == 0.0
    with pytest.raises(InputError, match="radius_mm"):
        facet_error_mm(0.5, 0.0)
    with pytest.raises(InputError, match="diameter"):
        facet_error_mm(11.0, 5.0)


@pytest.mark.parametrize("method", ["3nn", "3nn-robust", "mesh", "plane"])
def test_sphere_distances_within_facet_error(cap, method):
    ref, d_true = _sphere_refs()
    pdist = point_distances(ref, cap, method=method, towards=[0, 0, 1])
    assert pdist.n_ok == len(ref)
    err = pdist.distance_mm - d_true
    spacing = cloud_spacing_mm(cap)
    assert 0.45 < spacing < 0.55
    # a facet of the cloud has sides up to about two spacings: e(2l) bounds the chord error
    e = facet_error_mm(2 * spacing, R)
    bound = {"3nn": e, "3nn-robust": e, "mesh": e, "plane": 3 * e}[method]
    if method == "3nn":
        # the thesis's three closest points need not surround the reference point: where the plane is
        # extrapolated (a few %), a slight tilt times the 1 mm offset exceeds the facet error
        assert np.percentile(np.abs(err), 95) < bound and np.abs(err).mean() < bound
    else:
        assert np.abs(err).max() < bound, (method, np.abs(err).max(), bound)
    # facets are chords: the measured surface seems inside the sphere -> distances biased negative
    assert err.mean() < 0
    assert np.abs(err).max() > 1e-5  # not trivially exact: the facet error is really there


def test_sign_convention(cap):
    # a reference point outside the sphere (towards the viewer): measured surface lies behind -> negative
    ref = np.array([[0.0, 0.0, R + 0.3], [0.0, 0.0, R - 0.4]])
    pdist = point_distances(ref, cap, towards=[0, 0, 1])
    np.testing.assert_allclose(pdist.distance_mm, [-0.3, 0.4], atol=facet_error_mm(2 * 0.5, R))
    np.testing.assert_allclose(pdist.normal[:, 2], [1.0, 1.0], atol=1e-2)
    # the convex side of the cap is found without a hint
    np.testing.assert_allclose(viewing_side(cap), [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(point_distances(ref, cap).distance_mm, pdist.distance_mm, atol=1e-12)


@pytest.mark.parametrize("method", ["3nn", "3nn-robust", "mesh", "plane"])
def test_wavy_height_field_known_feet(method):
    wave = {"amplitude_mm": 2.0, "wavelength_mm": (40.0, 55.0)}
    cloud = wavy_height_field((60.0, 50.0), 0.5, seed=1, **wave)
    rng = np.random.default_rng(2)
    x = rng.uniform(5, 55, 300)
    y = rng.uniform(5, 45, 300)
    z, _, _ = wavy_height(x, y, **wave)
    t = rng.uniform(-2.0, 2.0, 300)  # well below the smallest curvature radius (~13 mm)
    ref = offset_along_normal(np.column_stack([x, y, z]), wavy_normals(x, y, **wave), t)
    pdist = point_distances(ref, cloud, method=method, towards=[0, 0, 1])
    assert pdist.n_ok == 300
    r_min = 1.0 / (2.0 * ((2 * math.pi / 40.0) ** 2 + (2 * math.pi / 55.0) ** 2))  # 1 / (A (kx² + ky²)), A = 2 mm
    e = facet_error_mm(2 * cloud_spacing_mm(cloud), r_min)
    tol = {"3nn": e, "3nn-robust": e, "mesh": e, "plane": 3 * e}[method]
    if method == "3nn":  # extrapolated planes of the three closest points (see the sphere test)
        err = np.abs(pdist.distance_mm + t)
        assert np.percentile(err, 95) < tol and err.mean() < tol
        return
    np.testing.assert_allclose(pdist.distance_mm, -t, atol=tol)
    if method != "plane":
        foot = np.column_stack([x, y, z])
        # feet where they are, up to the facet's tilt (≈ l / r) times the offset
        tilt = 2 * cloud_spacing_mm(cloud) / r_min
        assert np.abs(pdist.foot_mm - foot).max() < 2.0 * tilt


def test_flat_grid_exact_and_collinear_neighbours_handled():
    # regular grid on z = 0: queries on grid lines have collinear nearest triples
    g = np.arange(0.0, 10.01, 0.5)
    X, Y = np.meshgrid(g, g)
    cloud = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    ref = np.array([[5.0, 5.0, 0.7], [5.2, 5.0, -0.3], [5.0, 5.25, 1.1], [3.1, 7.7, 0.0]])
    for method in ("3nn", "3nn-robust", "mesh", "plane"):
        pdist = point_distances(ref, cloud, method=method, towards=[0, 0, 1])
        assert (pdist.status == STATUS_OK).all(), method
        np.testing.assert_allclose(pdist.distance_mm, [-0.7, 0.3, -1.1, 0.0], atol=1e-12)
        np.testing.assert_allclose(pdist.foot_mm[:, :2], ref[:, :2], atol=1e-12)


def test_points_beyond_the_cloud_are_outside(cap):
    # beyond the cap's rim (half angle 1.0 rad) at 1.3 rad: no overlap there
    far = R * np.array([[math.sin(1.3), 0.0, math.cos(1.3)], [0.0, -math.sin(1.4), math.cos(1.4)]])
    inside = np.array([[0.0, 0.0, R]])
    for method in ("3nn", "3nn-robust", "mesh", "plane"):
        pdist = point_distances(np.vstack([far, inside]), cap, method=method, towards=[0, 0, 1])
        assert list(pdist.status) == [STATUS_OUTSIDE, STATUS_OUTSIDE, STATUS_OK], method
        assert np.isfinite(pdist.distance_mm[1:]).all()  # values of outside points kept for inspection


def test_mesh_25d_drops_long_edges_and_orients_faces(cap):
    mesh = mesh_25d(cap, towards=[0, 0, 1])
    v, f = mesh.vertices_mm, mesh.faces
    edges = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2)
    assert edges.max() < 4.0 * np.median(edges) + 1e-9
    centroid = v[f].mean(axis=1)
    assert (np.einsum("ij,ij->i", mesh.face_normals, centroid / np.linalg.norm(centroid, axis=1)[:, None]) > 0.98).all()
    # given faces are used as they are
    m2 = mesh_25d(cap, faces=f[:100], towards=[0, 0, 1])
    assert len(m2.faces) == 100


def test_normals_of_sphere(cap):
    n = estimate_normals(cap, k=12, towards=[0, 0, 1])
    radial = cap / R
    assert np.einsum("ij,ij->i", n, radial).min() > 0.999


def test_bad_input_raises_input_error(cap):
    bad = cap.copy()
    bad[5, 1] = np.nan
    with pytest.raises(InputError, match="cloud: 1 of .* NaN"):
        point_distances(cap[:3], bad)
    with pytest.raises(InputError, match="method"):
        point_distances(cap[:3], cap, method="icp")
    with pytest.raises(InputError, match=r"reference: expected an \(n, 3\)"):
        point_distances(np.zeros((4, 2)), cap)
    with pytest.raises(InputError, match="towards"):
        point_distances(cap[:3], cap, towards=[0, 0])
    with pytest.raises(InputError, match="faces"):
        mesh_25d(cap, faces=np.array([[0, 1, len(cap)]]))
