"""Notebook plumbing: live vs unattended detection, static 3-D pictures; every notebook's papermill
parameters parsed (names, types, no warnings) so that papermill / nbmake run them unattended."""

from __future__ import annotations

import ast
import logging
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import nbformat
import numpy as np
import pytest

from dapuzzo_nb.widgets import notebook as nbw

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_live_detection(monkeypatch):
    import IPython

    monkeypatch.delenv("DAPUZZO_NOTEBOOK", raising=False)
    assert nbw.is_live() is False  # pytest is no kernel
    monkeypatch.setattr(IPython, "get_ipython", lambda: SimpleNamespace(kernel=object()))
    for chain, live in [
        (["/venv/bin/python /venv/bin/jupyter-lab --no-browser", "bash"], True),
        (["python -m papermill in.ipynb out.ipynb"], False),
        (["python -c import sys;exec(eval(sys.stdin.readline()))", "/venv/bin/python -m pytest --nbmake"], False),
        (["/usr/bin/python3 -m jupyter_server", "python -m pytest tests/test_browser_notebook04.py"], True),
        (["code --type=utility"], True),
    ]:
        monkeypatch.setattr(nbw, "_ancestry", lambda chain=chain: chain)
        assert nbw.is_live() is live, chain
    monkeypatch.setenv("DAPUZZO_NOTEBOOK", "unattended")
    assert nbw.is_live() is False
    monkeypatch.setenv("DAPUZZO_NOTEBOOK", "live")
    assert nbw.is_live() is True


def test_static_3d_pictures(monkeypatch):
    from dapuzzo_nb.surface import PointCloud
    from dapuzzo_nb.synth.rigs import rig

    monkeypatch.setitem(nbw._state, "mode", "unattended")
    cams = rig("validation-triplet", scale=0.25)
    pts = np.random.default_rng(0).uniform(-100, 100, (50, 3))
    img = nbw.show_plotter(nbw.rig_plotter(cams, pts, point_labels=range(50)), window_size=(320, 240))
    assert img.shape == (240, 320, 3) and img.std() > 5  # something drawn on the background
    cloud = PointCloud(pts, sigma=np.linspace(0.1, 0.3, 50))
    img = nbw.show_plotter(nbw.cloud_plotter(cloud), window_size=(200, 160))
    assert img.shape == (160, 200, 3) and img.std() > 1


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_papermill_parses_every_parameter(path, caplog):
    import papermill

    nb = nbformat.read(path, as_version=4)
    cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(cells) == 1 and all("id" in c for c in nb.cells)
    tree = ast.parse(cells[0].source)
    names = [n.target.id if isinstance(n, ast.AnnAssign) else n.targets[0].id for n in tree.body]
    assert all(isinstance(n, ast.AnnAssign) for n in tree.body), "every parameter has a type annotation"
    with caplog.at_level(logging.WARNING, logger="papermill"):
        params = papermill.inspect_notebook(str(path))
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    assert list(params) == names
    assert all(p["inferred_type_name"] not in ("None", "Unknown") and p["help"] for p in params.values())


def test_help_notebook_cli_without_warnings():
    for path in NOTEBOOKS:
        out = subprocess.run(
            [sys.executable, "-m", "papermill", "--help-notebook", str(path)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0 and "Unknown type" not in out.stdout, out.stdout
        assert "Unable to parse" not in out.stderr and "Warning" not in out.stderr, out.stderr


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_scratch_space_is_removed_with_the_kernel(path):
    # a mkdtemp folder outlives the kernel: every unattended run left its rendered session under /tmp
    src = "\n".join(c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code")
    assert "mkdtemp(" not in src, "use tempfile.TemporaryDirectory held in a variable"
