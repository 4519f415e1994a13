"""`dapuzzo compare` end to end: PLY cloud + CSV profiles -> JSON/HTML; bad inputs end in one line, exit 2."""

import json

import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.cli.main import main
from dapuzzo_nb.compare import apply_transform, compare_cloud_to_reference, facet_error_mm, rotation_angle_deg
from dapuzzo_nb.compare.analytic import (
    BUMPY_MIN_RADIUS_MM,
    bumpy_ellipsoid_cloud,
    bumpy_ellipsoid_profiles,
    random_rigid_transform,
)
from dapuzzo_nb.compare.reference import read_reference
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface.cloud import PointCloud
from dapuzzo_nb.surface.io import write_point_cloud

T = random_rigid_transform(20.0, [10.0, 4.0, -6.0], seed=11)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("compare")
    cloud = bumpy_ellipsoid_cloud(15_000, seed=2)
    truth, prof = bumpy_ellipsoid_profiles(12, 40)
    ref = apply_transform(np.linalg.inv(T), truth)
    write_point_cloud(d / "cloud.ply", PointCloud(cloud))
    pd.DataFrame({"x_mm": ref[:, 0], "y_mm": ref[:, 1], "z_mm": ref[:, 2], "profile": prof}).to_csv(
        d / "ref.csv", index=False
    )
    pd.DataFrame({"x": ref[:, 0] / 1000, "y": ref[:, 1] / 1000, "z": ref[:, 2] / 1000}).to_csv(
        d / "ref_m.csv", index=False
    )
    pd.DataFrame({"x": -ref[:, 0], "y": ref[:, 1], "z": ref[:, 2]}).to_csv(d / "ref_mirror.csv", index=False)
    bad = cloud[:2000].copy()
    bad[7, 2] = np.nan
    np.savetxt(d / "nan_cloud.csv", bad, delimiter=",", header="x,y,z", comments="")
    return d, cloud, ref, truth


def test_cli_writes_json_and_html(files, capsys):
    d, cloud, ref, truth = files
    rc = main(
        [
            "compare",
            str(d / "cloud.ply"),
            str(d / "ref.csv"),
            "--json",
            str(d / "out.json"),
            "--report",
            str(d / "out.html"),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    out = json.loads((d / "out.json").read_text())
    for key in (
        "n_reference",
        "alignment_rms_mm",
        "signed_mean_mm",
        "signed_std_mm",
        "abs_mean_mm",
        "abs_std_mm",
        "min_mm",
        "max_mm",
        "transform",
    ):
        assert key in out
    assert out["n_reference"] == 480
    assert out["alignment_rms_mm"] < 1e-3  # exact data
    Te = np.array(out["transform"])
    dT = Te @ np.linalg.inv(T)
    assert rotation_angle_deg(dT[:3, :3]) < 1e-3 and np.linalg.norm(dT[:3, 3]) < 1e-3
    # exact reference on the surface: the distances are the facet error of the cloud (the thesis's three
    # closest points need not surround the reference point: a few extrapolated planes go beyond it)
    e = facet_error_mm(2 * out["cloud_spacing_mm"], BUMPY_MIN_RADIUS_MM)
    dist = np.abs([v for v in out["distances_mm"] if v is not None])
    assert abs(out["signed_mean_mm"]) < e and out["abs_mean_mm"] < e and np.percentile(dist, 95) < e
    assert out["method"] == "3nn" and out["problems"] == [] and out["alignment_converged"]
    assert len(out["distances_mm"]) == 480
    html = (d / "out.html").read_text()
    assert html.count("data:image/png;base64,") >= 3
    assert "table 6.2" in html and "Tolerance bands" in html
    assert "<script" not in html and 'src="http' not in html  # self-contained


def test_library_mesh_and_plane_methods_within_facet_error(files):
    _, cloud, ref, _ = files
    r3 = compare_cloud_to_reference(cloud, ref, method="3nn", check_reflection=False)
    e = facet_error_mm(2 * r3.cloud_spacing_mm, BUMPY_MIN_RADIUS_MM)
    # the 2.5-D mesh triangulates in the best-fit plane: on tilted parts its triangles are longer
    # in 3-D than the cloud spacing (up to ~4 l here), and its facet error grows with them
    e_mesh = facet_error_mm(4 * r3.cloud_spacing_mm, BUMPY_MIN_RADIUS_MM)
    for m, tol in (("mesh", e_mesh), ("plane", 3 * e)):
        r = compare_cloud_to_reference(cloud, ref, method=m, initial_transform=r3.transform, check_reflection=False)
        assert r.n_used >= 0.95 * r3.n_used
        assert max(abs(r.min_mm), abs(r.max_mm)) < tol, (m, r.min_mm, r.max_mm, tol)


def _run_err(capsys, *argv):
    rc = main(["compare", *map(str, argv), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    return err


def test_reference_in_metres_is_refused_then_accepted(files, capsys):
    d = files[0]
    err = _run_err(capsys, d / "cloud.ply", d / "ref_m.csv")
    assert "--reference-unit m" in err
    assert (
        main(
            [
                "compare",
                str(d / "cloud.ply"),
                str(d / "ref_m.csv"),
                "--reference-unit",
                "m",
                "--json",
                str(d / "m.json"),
            ]
        )
        == 0
    )
    assert json.loads((d / "m.json").read_text())["alignment_rms_mm"] < 1e-3


def test_mirrored_reference_nan_cloud_missing_file_no_overlap(files, capsys):
    d = files[0]
    assert "mirrored" in _run_err(capsys, d / "cloud.ply", d / "ref_mirror.csv")
    assert "NaN" in _run_err(capsys, d / "nan_cloud.csv", d / "ref.csv")
    assert "not found" in _run_err(capsys, d / "missing.ply", d / "ref.csv")
    eye = d / "eye.json"
    eye.write_text(json.dumps({"transform": np.eye(4).tolist()}))
    far = d / "far.csv"
    pd.DataFrame({"x": [500.0 + 5 * i for i in range(20)], "y": [0.0] * 20, "z": [5.0 * i for i in range(20)]}).to_csv(
        far
    )
    assert "overlap" in _run_err(capsys, d / "cloud.ply", far, "--initial-transform", eye, "--no-align")
    bad_t = d / "bad_t.json"
    bad_t.write_text("[[1, 0], [0, 1]]")
    assert "4x4" in _run_err(capsys, d / "cloud.ply", d / "ref.csv", "--initial-transform", bad_t)


def test_read_reference_formats(tmp_path):
    p = tmp_path / "r.txt"
    p.write_text("# CMM export\n1 2 3 0\n4 5 6 0\n7 8 9 1\n")
    xyz, prof = read_reference(p)
    np.testing.assert_array_equal(xyz, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(prof, [0, 0, 1])
    q = tmp_path / "r.csv"
    q.write_text("X;Y;Z\n1;2;3\n")
    assert read_reference(q)[1] is None
    q.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="x,y,z or x_mm"):
        read_reference(q)
    q.write_text("x,y,z\n1,2,\n")
    with pytest.raises(InputError, match="NaN"):
        read_reference(q)
