"""PointCloud and its files: PLY (binary, ASCII) and CSV round trips, other tools' files, resumable writer."""

import json

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import (
    PointCloud,
    cloud_from_intersection,
    colour_from_image,
    forward_intersection,
    read_point_cloud,
    write_point_cloud,
)
from dapuzzo_nb.synth.rigs import rig


def _cloud(n=50, seed=0, grey=False, k=3):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 100, (n, 3))
    A = rng.normal(0, 0.1, (n, 3, 3))
    cov = A @ np.transpose(A, (0, 2, 1)) + 1e-4 * np.eye(3)
    sigma = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    colour = rng.integers(0, 256, (n,) if grey else (n, 3)).astype(np.uint8)
    ip = rng.uniform(0, 640, (n, k, 2))
    ip[::4, 1] = np.nan
    names = ("left", "centre", "right")[:k]
    diag = {
        "zncc": rng.uniform(0.5, 1, n),
        "sigma0_lsm": rng.uniform(0, 3, n),
        "a1 right": rng.normal(1, 0.01, n),  # a name with a space
        "iterations": rng.integers(1, 30, n),
        "converged": rng.random(n) > 0.3,
    }
    return PointCloud(xyz, sigma, cov, colour, ip, names, diag)


def _assert_same(a: PointCloud, b: PointCloud):
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.cov, b.cov)
    np.testing.assert_array_equal(a.colour, b.colour)
    assert a.colour.dtype == b.colour.dtype == np.uint8
    np.testing.assert_array_equal(a.image_points, b.image_points)
    assert a.camera_names == b.camera_names
    assert set(a.diagnostics) <= set(b.diagnostics)
    for k, v in a.diagnostics.items():
        np.testing.assert_array_equal(v, b.diagnostics[k])
        assert (v.dtype == bool) == (b.diagnostics[k].dtype == bool)


def test_cloud_basics():
    c = _cloud()
    assert len(c) == 50
    s = c.subset(c.xyz[:, 0] > 0)
    assert len(s) == int((c.xyz[:, 0] > 0).sum())
    np.testing.assert_array_equal(s.diagnostics["zncc"], c.diagnostics["zncc"][c.xyz[:, 0] > 0])
    idx = c.subset(np.array([3, 1]))
    np.testing.assert_array_equal(idx.xyz, c.xyz[[3, 1]])
    df = c.to_dataframe()
    assert list(df.columns[:10]) == [
        "x_mm",
        "y_mm",
        "z_mm",
        "sigma_mm",
        "cov_xx",
        "cov_xy",
        "cov_xz",
        "cov_yy",
        "cov_yz",
        "cov_zz",
    ]
    assert {"red", "green", "blue", "u_left", "v_right", "zncc", "a1 right"} <= set(df.columns)
    assert df["cov_xy"].to_numpy() == pytest.approx(c.cov[:, 0, 1])
    np.testing.assert_allclose(c.sigma_xyz**2, np.diagonal(c.cov, axis1=1, axis2=2))
    with pytest.raises(InputError, match="xyz"):
        PointCloud(np.full((2, 3), np.nan))
    with pytest.raises(InputError, match="sigma"):
        PointCloud(np.zeros((2, 3)), sigma=np.ones(3))
    with pytest.raises(InputError, match="camera_names"):
        PointCloud(np.zeros((2, 3)), image_points=np.zeros((2, 2, 2)), camera_names=("a",))
    with pytest.raises(InputError, match="mask"):
        c.subset(np.ones(3, bool))


@pytest.mark.parametrize("suffix,binary", [(".ply", True), (".ply", False), (".csv", True)])
@pytest.mark.parametrize("grey", [False, True])
def test_round_trip_exact(tmp_path, suffix, binary, grey):
    c = _cloud(grey=grey)
    p = write_point_cloud(tmp_path / f"cloud{suffix}", c, binary=binary)
    head = p.read_bytes()[:40]
    if suffix == ".ply":
        assert head.startswith(b"ply\nformat " + (b"binary_little_endian" if binary else b"ascii"))
    _assert_same(c, read_point_cloud(p))


@pytest.mark.parametrize("suffix", [".ply", ".csv"])
def test_empty_and_single_point(tmp_path, suffix):
    for n in (0, 1):
        c = PointCloud(np.arange(3.0 * n).reshape(n, 3), sigma=np.full(n, 0.2))
        back = read_point_cloud(write_point_cloud(tmp_path / f"c{n}{suffix}", c))
        assert len(back) == n and back.xyz.dtype == np.float64
        np.testing.assert_array_equal(back.xyz, c.xyz)
        np.testing.assert_array_equal(back.sigma, c.sigma)


def test_ply_header_and_pyvista(tmp_path):
    pv = pytest.importorskip("pyvista")
    c = _cloud(n=30)
    p = write_point_cloud(tmp_path / "c.ply", c)
    header = p.read_bytes().split(b"end_header")[0].decode()
    for prop in ("double x", "double sigma", "double cov_xx", "double cov_zz", "uchar red", "double zncc"):
        assert f"property {prop}\n" in header
    meta = json.loads(header.split("comment dapuzzo_nb ")[1].splitlines()[0])
    assert meta["cameras"] == ["left", "centre", "right"]
    mesh = pv.read(p)
    assert mesh.n_points == 30
    np.testing.assert_allclose(mesh.points, c.xyz, rtol=1e-6)  # VTK keeps points as float32
    # VTK's PLY reader (9.x) keeps only the standard properties: extra ones are ignored, not misread
    np.testing.assert_array_equal(np.asarray(mesh["RGB"]), c.colour)


def test_other_tools_files(tmp_path):
    # plain x,y,z CSV (e.g. CloudCompare export), headerless whitespace, minimal ASCII PLY with faces
    (tmp_path / "plain.csv").write_text("X,Y,Z,intensity\n1,2,3,0.5\n4,5,6.25,0.75\n")
    c = read_point_cloud(tmp_path / "plain.csv")
    np.testing.assert_array_equal(c.xyz, [[1, 2, 3], [4, 5, 6.25]])
    assert c.sigma is None and c.diagnostics["intensity"].tolist() == [0.5, 0.75]
    (tmp_path / "pts.xyz").write_text("1 2 3\n4 5 6\n7 8 9\n")
    assert read_point_cloud(tmp_path / "pts.xyz").xyz[2].tolist() == [7, 8, 9]
    (tmp_path / "tri.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0.5 0 0 255\n3 0 1 2\n"
    )
    t = read_point_cloud(tmp_path / "tri.ply")
    assert t.xyz.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0.5]]
    assert t.colour.tolist() == [[255, 0, 0], [0, 255, 0], [0, 0, 255]]


def test_pyvista_written_ply_reads(tmp_path):
    pv = pytest.importorskip("pyvista")
    pts = np.array([[0.0, 0, 0], [1, 2, 3], [4, 5, 6]], dtype=np.float32)
    pv.PolyData(pts).save(tmp_path / "pv.ply", binary=True)
    np.testing.assert_array_equal(read_point_cloud(tmp_path / "pv.ply").xyz, pts)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_point_cloud(tmp_path / "missing.ply")
    p = write_point_cloud(tmp_path / "c.ply", _cloud(n=20))
    (tmp_path / "cut.ply").write_bytes(p.read_bytes()[:-10])
    with pytest.raises(InputError, match="cut.ply.*truncated"):
        read_point_cloud(tmp_path / "cut.ply")
    (tmp_path / "junk.ply").write_bytes(b"hello")
    with pytest.raises(InputError, match="junk.ply"):
        read_point_cloud(tmp_path / "junk.ply")
    (tmp_path / "noxyz.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="noxyz.csv.*x, y, z"):
        read_point_cloud(tmp_path / "noxyz.csv")
    (tmp_path / "nan.csv").write_text("x,y,z\n1,,3\n")
    with pytest.raises(InputError, match="nan.csv"):
        read_point_cloud(tmp_path / "nan.csv")
    with pytest.raises(InputError, match="format"):
        write_point_cloud(tmp_path / "c.obj", _cloud())


def test_cloud_from_intersection():
    cams = rig("validation-triplet", scale=0.5)
    X = np.array([[0.0, 0, 0], [10, 20, 30], [-30, 5, 60]])
    uv = np.stack([c.project(X) for c in cams], 1)
    uv[1, 1:] = np.nan  # one ray only
    inter = forward_intersection(cams, uv, 0.1, variance="a-priori")
    cloud = cloud_from_intersection(
        inter, uv, colour=np.array([10, 20, 30]), diagnostics={"zncc": np.array([0.9, 0.8, 0.7])}
    )
    assert len(cloud) == 2 and cloud.camera_names == ("left", "centre", "right")
    np.testing.assert_allclose(cloud.xyz, X[[0, 2]], atol=1e-6)
    assert cloud.colour.tolist() == [10, 30] and cloud.diagnostics["zncc"].tolist() == [0.9, 0.7]
    np.testing.assert_array_equal(cloud.sigma, inter.sigma[[0, 2]])


def test_colour_from_image():
    img = np.arange(12, dtype=np.uint8).reshape(3, 4) * 10  # grey value 10·(4v + u): bilinear is exact
    g = colour_from_image(img, [[0, 0], [3, 2], [1.5, 0.5], [2.2, 1]])
    assert g.dtype == np.uint8 and g.tolist() == [0, 110, 35, 62]
    rgb = colour_from_image(np.stack([img, img // 2, 255 - img], axis=2), [[1.5, 0.5]])
    assert rgb.tolist() == [[35, 18, 220]]  # 17.5 → 18 (rounded half to even), 255 − 35
    with pytest.raises(InputError, match="inside"):
        colour_from_image(img, [[4, 0]])
