"""Compare like the thesis (§6.3.2): "3nn" is exactly the plane through the three closest points; the robust
variant keeps its own name and its downward bias; a failed or wrong alignment is an error of the CLI."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.compare import apply_transform, compare_cloud_to_reference, point_distances
from dapuzzo_nb.compare.analytic import (
    bumpy_ellipsoid_cloud,
    bumpy_ellipsoid_profiles,
    random_rigid_transform,
    wavy_height,
)
from dapuzzo_nb.surface.cloud import PointCloud
from dapuzzo_nb.surface.io import write_point_cloud

EXIT_RESULT = 3  # dapuzzo_nb.errors.EXIT_RESULT: the result failed a check
WAVE = {"amplitude_mm": 2.0, "wavelength_mm": (40.0, 55.0)}


def _anisotropic_noisy_grid(noise_mm=0.03, seed=0):
    """A measured-like cloud: grid rows 0.3 mm apart along x, 0.6 mm along y, noise along z."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.arange(0.0, 60.0, 0.3), np.arange(0.0, 50.0, 0.6))
    x, y = X.ravel(), Y.ravel()
    z, _, _ = wavy_height(x, y, **WAVE)
    cloud = np.column_stack([x, y, z + rng.normal(0.0, noise_mm, x.size)])
    qx, qy = rng.uniform(5, 55, 600), rng.uniform(5, 45, 600)
    qz, _, _ = wavy_height(qx, qy, **WAVE)
    return cloud, np.column_stack([qx, qy, qz])


def _numpy_three_closest(ref, cloud):
    """Thesis §6.3.2 written out: (a) the three closest points, (b) the distance to their plane."""
    _, nb = cKDTree(cloud).query(ref, k=3)
    a, b, c = cloud[nb[:, 0]], cloud[nb[:, 1]], cloud[nb[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    return np.abs(np.einsum("ij,ij->i", ref - a, n))


def test_3nn_is_the_plane_through_the_three_closest_points():
    cloud, ref = _anisotropic_noisy_grid()
    pdist = point_distances(ref, cloud, method="3nn", towards=[0, 0, 1])
    assert pdist.n_ok == len(ref)
    np.testing.assert_allclose(np.abs(pdist.distance_mm), _numpy_three_closest(ref, cloud), rtol=1e-9, atol=1e-12)


def test_robust_variant_has_its_own_name_and_reports_smaller_distances():
    cloud, ref = _anisotropic_noisy_grid()
    thesis = point_distances(ref, cloud, method="3nn", towards=[0, 0, 1])
    robust = point_distances(ref, cloud, method="3nn-robust", towards=[0, 0, 1])
    t, r = np.abs(thesis.distance_mm[thesis.ok]).mean(), np.abs(robust.distance_mm[robust.ok]).mean()
    # the reference points lie on the true surface: the cloud's noise (0.03 mm) is the truth's scale; the
    # robust selection reports a mean |d| well below the thesis's (here 0.068 vs 0.016 mm)
    assert r < 0.5 * t
    assert 0.5 * 0.03 < t < 4 * 0.03


T = random_rigid_transform(20.0, [10.0, 4.0, -6.0], seed=11)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("compare_thesis")
    cloud = bumpy_ellipsoid_cloud(15_000, seed=2)
    truth, prof = bumpy_ellipsoid_profiles(12, 40)
    ref = apply_transform(np.linalg.inv(T), truth)
    write_point_cloud(d / "cloud.ply", PointCloud(cloud))
    pd.DataFrame({"x": ref[:, 0], "y": ref[:, 1], "z": ref[:, 2]}).to_csv(d / "ref.csv", index=False)
    m = ref.copy()
    m[:, 1] *= -1.0
    pd.DataFrame({"x": m[:, 0], "y": m[:, 1], "z": m[:, 2]}).to_csv(d / "ref_mirror_y.csv", index=False)
    # a start that puts the mirrored reference at the true place: the reflection check is skipped (a start is
    # given), and the mirrored reference settles onto part of the surface
    (d / "start.json").write_text(json.dumps({"transform": (T).tolist()}))
    return d, cloud, ref


def _err(capsys, rc_expected, *argv):
    rc = main(["compare", *map(str, argv), "--quiet"])
    err = capsys.readouterr().err
    assert rc == rc_expected, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_unconverged_alignment_is_an_error_unless_kept(files, capsys):
    d = files[0]
    err = _err(capsys, EXIT_RESULT, d / "cloud.ply", d / "ref.csv", "--max-iterations", "1", "--json", d / "u.json")
    assert "did not converge" in err and "1 ICP iterations" in err
    assert not (d / "u.json").exists()  # nothing written that could be taken for a result
    rc = main(
        ["compare", str(d / "cloud.ply"), str(d / "ref.csv"), "--max-iterations", "1", "--keep-failed-alignment"]
        + ["--json", str(d / "u.json"), "--quiet"]
    )
    cap = capsys.readouterr()
    assert rc == 0 and "warning" in cap.err and "did not converge" in cap.err
    out = json.loads((d / "u.json").read_text())
    assert out["alignment_converged"] is False and out["problems"]


def test_mirrored_reference_that_settles_on_part_of_the_surface_is_detected(files, capsys):
    d, cloud, ref = files
    m = ref * np.array([1.0, -1.0, 1.0])
    res = compare_cloud_to_reference(cloud, m, initial_transform=T)
    assert res.problems and res.outlier_share > 0.2
    from dapuzzo_nb.errors import ResultError

    with pytest.raises(ResultError, match="does not fit the cloud"):
        res.raise_problems()
    good = compare_cloud_to_reference(cloud, ref, check_reflection=False)
    assert good.problems == () and good.outlier_share < 0.05 and good.residual_ratio < 3
    err = _err(capsys, EXIT_RESULT, d / "cloud.ply", d / "ref_mirror_y.csv", "--initial-transform", d / "start.json")
    assert "does not fit the cloud" in err and "mirrored" in err


def test_json_to_stdout_holds_only_the_json(files, capsys):
    d = files[0]
    rc = main(["compare", str(d / "cloud.ply"), str(d / "ref.csv"), "--json", "-", "--method", "3nn-robust"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    out = json.loads(cap.out)  # stdout is the JSON and nothing else
    assert out["method"] == "3nn-robust" and out["n_reference"] == 480 and out["problems"] == []
    assert "signed distance mean" in cap.err  # the summary went to stderr
    assert not (d / "-").exists()


def test_compare_shows_progress_on_stderr(files, capsys, monkeypatch):
    import dapuzzo_nb.progress as P

    monkeypatch.setitem(__import__("sys").modules, "papermill", object())  # plain text progress lines
    monkeypatch.setattr(P._TextProgress, "__init__", _eager_init(P._TextProgress.__init__))
    d = files[0]
    assert main(["compare", str(d / "cloud.ply"), str(d / "ref.csv")]) == 0
    err = capsys.readouterr().err
    lines = [line.split(":") for line in err.splitlines() if line.startswith("compare:")]
    stages = [p[1].strip() for p in lines]
    for stage in ("normals", "coarse start", "icp", "reflection check", "distances"):
        assert stage in stages, err
    done = [int(p[2].split("/")[0]) for p in lines]
    assert done == sorted(done) and done[-1] == 100 and len(set(done)) >= 8


def _eager_init(init):
    def wrapped(self, iterable, total, desc, every_s):
        init(self, iterable, total, desc, 0.0)  # print every update

    return wrapped


def test_a_reference_of_another_surface_is_detected(files, capsys):
    d, cloud, _ = files
    # CMM-like profiles of a sphere of 15 mm radius: it "fits" somewhere on the ellipsoid, but not as a surface
    from dapuzzo_nb.compare.analytic import sphere_cap

    other = sphere_cap(15.0, 1.0, 1.0) + np.array([0.0, 0.0, 40.0])
    pd.DataFrame(other, columns=["x", "y", "z"]).to_csv(d / "other.csv", index=False)
    rc = main(["compare", str(d / "cloud.ply"), str(d / "other.csv"), "--quiet", "--json", str(d / "other.json")])
    err = capsys.readouterr().err
    assert rc in (2, 3) and len(err.strip().splitlines()) == 1, err  # no overlap (2) or no fit (3): never 0
    assert any(m in err for m in ("overlap", "does not fit the cloud", "did not converge")), err
    assert not (d / "other.json").exists()
