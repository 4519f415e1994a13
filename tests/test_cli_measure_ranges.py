"""`dapuzzo measure --depth-range / --disparity-range / --blunders` on a rectified parallel pair (issue 14)."""

from __future__ import annotations

import json

import pytest

from dapuzzo_nb.acquisition.session import write_image
from dapuzzo_nb.camera import write_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.surface import read_point_cloud
from tests.test_matching_dense_scenes import WALL_Z, _pair, _scene


@pytest.fixture(scope="module")
def pair_session(tmp_path_factory):
    d = tmp_path_factory.mktemp("parallel_pair")
    cams = _pair()
    write_calibration(d / "calibration.toml", list(cams))
    for c, img in zip(cams, _scene(False)):
        write_image(d, c.name, 0, img)
    return d


def test_measure_a_parallel_pair_with_a_disparity_range(pair_session, tmp_path, capsys):
    out, js = tmp_path / "cloud.ply", tmp_path / "stats.json"
    args = ["measure", str(pair_session), "--template", "left", "--step", "3", "--quiet"]
    rc = main([*args, "--disparity-range", "12,20", "--out", str(out), "--json", str(js)])
    assert rc == 0, capsys.readouterr().err
    stats = json.loads(js.read_text())
    near, far = stats["seed_depth_range"]
    assert near < WALL_Z < far < 3 * WALL_Z and stats["seeds"]["accepted"] >= 10
    cloud = read_point_cloud(out)
    assert len(cloud) > 5000 and abs(float(cloud.xyz[:, 2].mean()) - WALL_Z) < 2.0
    # the same with a depth range and no blunder rule
    rc = main([*args, "--depth-range", "1000,2500", "--blunders", "off", "--out", str(out), "--json", str(js)])
    assert rc == 0 and json.loads(js.read_text())["seed_depth_range"] == [1000.0, 2500.0]
    assert len(read_point_cloud(out)) >= len(cloud)
    # automatic: the whole overlap
    rc = main([*args, "--out", str(out), "--json", str(js)])
    assert rc == 0 and json.loads(js.read_text())["seed_depth_range"][1] > 20 * WALL_Z


@pytest.mark.parametrize(
    "extra, text",
    [
        (["--depth-range", "1500"], "two numbers"),
        (["--depth-range", "2500,1000"], "A < B"),
        (["--depth-range", "0,1000"], "near depth must be > 0"),
        (["--disparity-range", "500,600"], "no depth"),
        (["--depth-range", "1000,2500", "--disparity-range", "12,20"], "not both"),
        (["--depth-range", "100,200"], "could be matched"),  # a range that misses the wall
    ],
)
def test_bad_ranges_are_one_line_errors(pair_session, tmp_path, capsys, extra, text):
    rc = main(["measure", str(pair_session), "--quiet", "--step", "4", "--out", str(tmp_path / "c.ply"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and text in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
