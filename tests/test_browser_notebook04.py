"""A real browser: JupyterLab on a free loopback port, driven by Playwright in Debian's headless Chromium.

Opens notebook 04 (a copy with small parameters: one pixel shift, reduced images), runs it cell by
cell, clicks three seeds and draws an ROI polygon on the ipympl canvas of the seed picker with the
mouse, runs the matching cell and the rest, then checks the saved seeds.json / roi.json against the
clicked pixels, the cloud's point count (every point inside the ROI) and takes a screenshot
(``build/browser/notebook04.png``). Skipped, with the reason, when Chromium or Playwright is missing
(``make browser-setup`` installs Chromium; ``.ci/run`` does so, so CI always runs it).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get("DAPUZZO_CHROMIUM", "/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "04_surface_measurement.ipynb"
SHOT = ROOT / "build" / "browser" / "notebook04.png"
PARAMS = {"scale": 0.5, "shifts": [2]}

try:
    import playwright.sync_api as pw
except ImportError:  # pragma: no cover
    pw = None

pytestmark = [
    pytest.mark.skipif(pw is None, reason="Playwright is not installed (pip install playwright; no browser download)"),
    pytest.mark.skipif(
        not Path(CHROMIUM).exists(),
        reason=f"no Chromium at {CHROMIUM}: run `make browser-setup` (apt-get install chromium)",
    ),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _notebook_copy(folder: Path) -> tuple[Path, dict]:
    import nbformat
    from papermill.iorw import load_notebook_node
    from papermill.parameterize import parameterize_notebook

    nb = load_notebook_node(str(NOTEBOOK))
    session = folder / "session"
    nb = parameterize_notebook(nb, {**PARAMS, "workdir": str(session)})
    path = folder / "nb04.ipynb"
    nbformat.write(nb, path)
    code = [i for i, c in enumerate(nb.cells)]
    index = {
        "picker": next(i for i, c in enumerate(nb.cells) if "SeedPicker(" in c.source and c.cell_type == "code"),
        "choice": next(i for i, c in enumerate(nb.cells) if "picker.choices(" in c.source),
        "view3d": next(i for i, c in enumerate(nb.cells) if "nbw.show_plotter(" in c.source),
        "n": len(code),
    }
    return path, {**index, "session": session}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lab")
    settings = folder / "settings" / "@jupyterlab" / "apputils-extension"
    settings.mkdir(parents=True)
    (settings / "notification.jupyterlab-settings").write_text(
        json.dumps({"fetchNews": "false", "checkForUpdates": False})
    )
    port, token = _free_port(), secrets.token_hex(16)
    env = {**os.environ, "JUPYTER_CONFIG_DIR": str(folder / "config"), "JUPYTER_RUNTIME_DIR": str(folder / "runtime")}
    env.pop("DAPUZZO_NOTEBOOK", None)
    cmd = [
        sys.executable,
        "-m",
        "jupyterlab",
        "--no-browser",
        "--allow-root",
        f"--ServerApp.port={port}",
        "--ServerApp.ip=127.0.0.1",
        "--ServerApp.port_retries=0",
        f"--IdentityProvider.token={token}",
        f"--ServerApp.root_dir={folder}",
        f"--LabApp.user_settings_dir={folder / 'settings'}",
        f"--LabApp.workspaces_dir={folder / 'workspaces'}",
        "--LabApp.news_url=",
    ]
    log = open(folder / "jupyterlab.log", "w")
    proc = subprocess.Popen(cmd, cwd=folder, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while True:
        try:
            with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2):
                break
        except OSError:
            if proc.poll() is not None or time.monotonic() - t0 > 90:
                proc.kill()
                pytest.fail(f"JupyterLab did not start: {(folder / 'jupyterlab.log').read_text()[-2000:]}")
            time.sleep(0.5)
    yield {"url": url, "token": token, "folder": folder}
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


def _cell(page, i):
    return page.locator(".jp-Notebook .jp-Cell").nth(i)


def _run(page, i, timeout_s=480.0):
    """Select cell i (click its prompt, command mode), run it with Ctrl+Enter, wait for its execution
    count; a cell that was not queued (a key press lost while the page was busy) is run again."""
    cell = _cell(page, i)
    code = "jp-CodeCell" in (cell.get_attribute("class") or "")
    prompt = cell.locator(".jp-InputArea-prompt")
    t0 = time.monotonic()
    for _attempt in range(3):
        cell.scroll_into_view_if_needed()
        prompt.click()
        page.keyboard.press("Escape")
        page.keyboard.press("Control+Enter")
        if not code:
            return
        t_try = time.monotonic()
        while True:
            text = (prompt.inner_text() or "").strip()
            if re.fullmatch(r"\[\d+\]:", text):
                err = cell.locator(".jp-OutputArea-output[data-mime-type='application/vnd.jupyter.stderr']")
                if err.count() and "Traceback" in err.last.inner_text():  # kept for the diagnosis; errors of the
                    SHOT.parent.mkdir(parents=True, exist_ok=True)  # cells themselves fail the test at the end
                    (SHOT.parent / f"cell{i:02d}_stderr.txt").write_text(err.last.inner_text())
                return
            if text == "[ ]:" and time.monotonic() - t_try > 15.0:
                break  # never queued: select and run it again
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"cell {i} still running after {timeout_s} s: {text!r}")
            time.sleep(0.2)
    raise AssertionError(f"cell {i} could not be started")


def test_notebook04_clicks_in_a_real_browser(lab):
    from dapuzzo_nb.acquisition.session import load_roi, load_seeds
    from dapuzzo_nb.surface import read_point_cloud
    from dapuzzo_nb.synth.rigs import rig
    from dapuzzo_nb.widgets.seeds import TITLE_PX

    t_start = time.monotonic()
    path, idx = _notebook_copy(lab["folder"])
    cam = {c.name: c for c in rig("validation-triplet", scale=PARAMS["scale"])}["centre"]
    w, h = cam.size
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 1200})
        page.goto(f"{lab['url']}/lab/tree/{path.name}?token={lab['token']}")
        page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=60_000)
        page.wait_for_selector(".jp-Notebook-ExecutionIndicator[data-status='idle']", timeout=90_000)
        cells, t0 = page.locator(".jp-Notebook .jp-Cell"), time.monotonic()
        while cells.count() != idx["n"] or "jp-MarkdownCell" not in (cells.first.get_attribute("class") or ""):
            assert time.monotonic() - t0 < 120, f"the notebook shows {cells.count()} of {idx['n']} cells"
            time.sleep(0.25)  # the notebook's cells are still being rendered
        for i in range(idx["picker"] + 1):
            _run(page, i)
        # the picker's canvas (ipympl): three seeds, then the ROI polygon
        canvas = _cell(page, idx["picker"]).locator(".jupyter-matplotlib-canvas-div canvas").last
        canvas.wait_for(timeout=60_000)
        canvas.scroll_into_view_if_needed()
        box = canvas.bounding_box()
        n_panels = 3
        css = box["width"] / (n_panels * w * min(1.0, 480 / w))  # CSS pixels per figure pixel
        scale = min(1.0, 480 / w) * css

        def to_page(u, v):
            return box["x"] + (u + 0.5) * scale, box["y"] + TITLE_PX * css + (v + 0.5) * scale

        status = _cell(page, idx["picker"]).locator(".widget-label", has_text="mode:")

        def wait_status(text):  # the picker's status line, updated by the kernel: clicks were processed
            t0 = time.monotonic()
            while text not in status.inner_text():
                assert time.monotonic() - t0 < 60, f"picker says {status.inner_text()!r}, expected {text!r}"
                time.sleep(0.1)

        seeds = [(w * 0.47, h * 0.45), (w * 0.55, h * 0.52), (w * 0.50, h * 0.62)]
        for k, (u, v) in enumerate(seeds):
            page.mouse.click(*to_page(u, v))
            wait_status(f"seeds mode: {k + 1} seeds")
        _cell(page, idx["picker"]).get_by_role("button", name="roi").click()
        wait_status("roi mode: 3 seeds")
        polygon = [(w * 0.38, h * 0.33), (w * 0.64, h * 0.33), (w * 0.66, h * 0.72), (w * 0.40, h * 0.74)]
        for u, v in polygon + polygon[:1]:
            x, y = to_page(u, v)
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.up()
            time.sleep(0.3)
        wait_status("ROI 4 vertices")
        # the matching cell and everything after it
        for i in range(idx["picker"] + 1, idx["n"]):
            _run(page, i)
        # live 3-D: the PyVista view of the last 3-D cell is an interactive trame (server) view
        frames = page.locator(".jp-Notebook .jp-Cell").nth(idx["view3d"]).locator("iframe")
        assert frames.count() >= 1, "no interactive 3-D view (trame iframe) in the 3-D cell"
        page.keyboard.press("Escape")
        page.keyboard.press("Control+s")
        t0 = time.monotonic()
        while page.locator(".jp-mod-dirty").count():  # the tab shows unsaved changes until the save is done
            assert time.monotonic() - t0 < 60, "the notebook was not saved"
            time.sleep(0.2)
        SHOT.parent.mkdir(parents=True, exist_ok=True)
        _cell(page, idx["picker"]).scroll_into_view_if_needed()
        page.screenshot(path=str(SHOT), full_page=False)
        browser.close()
    import nbformat

    saved = nbformat.read(path, as_version=4)
    errors = [
        (i, o.get("ename"), o.get("evalue"))
        for i, c in enumerate(saved.cells)
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors, errors
    assert saved.cells[idx["choice"]].get("outputs"), "the notebook saved by JupyterLab has no outputs"
    session = idx["session"]
    s = load_seeds(session / "seeds.json")
    assert s.template == "centre" and s.mode == "semi-automatic" and len(s) == 3
    assert np.allclose(s.points["centre"], seeds, atol=1.0), s.points["centre"]
    r = load_roi(session / "roi.json")
    assert r.camera == "centre" and np.allclose(r.polygon, polygon, atol=1.0), r.polygon
    cloud = read_point_cloud(session / "measure" / "cloud_step2.ply")
    from matplotlib.path import Path as MPath

    uv = cam.project(cloud.xyz)
    inside = MPath(np.asarray(polygon)).contains_points(uv, radius=2.0)
    assert len(cloud) > 300 and inside.mean() > 0.98, (len(cloud), inside.mean())
    assert SHOT.stat().st_size > 10_000
    print(f"\nbrowser test: {len(cloud)} points, screenshot {SHOT}, {time.monotonic() - t_start:.1f} s")
    shutil.copy(session / "seeds.json", SHOT.with_name("seeds.json"))
