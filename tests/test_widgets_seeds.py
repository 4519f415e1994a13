"""Seed/ROI picker driven headless (Agg) by synthetic mouse events."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import MouseEvent  # noqa: E402

from dapuzzo_nb.acquisition.session import load_roi, load_seeds  # noqa: E402
from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.widgets.seeds import SeedPicker  # noqa: E402


def _event(picker, kind, u, v, button=1):
    x, y = picker.ax.transData.transform((u, v))
    ev = MouseEvent(kind, picker.fig.canvas, x, y, button=button)
    picker.fig.canvas.callbacks.process(kind, ev)
    return ev


def test_click_adds_and_removes_seeds(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (60, 80)).astype(np.uint8)
    p = SeedPicker(img, "centre", pick_radius_px=4.0)
    p.fig.canvas.draw()
    _event(p, "button_press_event", 20.0, 30.0)
    _event(p, "button_press_event", 50.0, 10.0)
    assert np.allclose(p.seed_array, [[20, 30], [50, 10]], atol=0.05)
    _event(p, "button_press_event", 21.5, 31.0)  # within 4 px: removes the first
    assert np.allclose(p.seed_array, [[50, 10]], atol=0.05)
    _event(p, "button_press_event", 70.0, 40.0, button=3)  # right click: ignored
    assert len(p.seeds) == 1
    # ROI by the polygon selector: press/release at each vertex, back to the first closes it
    p.set_mode("roi")
    for u, v in [(10, 10), (60, 12), (55, 50), (10, 10)]:
        _event(p, "motion_notify_event", u, v, button=None)
        _event(p, "button_press_event", u, v)
        _event(p, "button_release_event", u, v)
    assert p.polygon is not None and p.polygon.shape == (3, 2)
    assert np.allclose(p.polygon, [[10, 10], [60, 12], [55, 50]], atol=0.1)
    _event(p, "button_press_event", 30.0, 30.0)  # ROI mode: no seed added
    assert len(p.seeds) == 1
    files = p.save(tmp_path)
    assert len(files) == 2
    s = load_seeds(tmp_path / "seeds.json")
    assert (
        s.template == "centre" and s.mode == "semi-automatic" and np.allclose(s.points["centre"], [[50, 10]], atol=0.05)
    )
    r = load_roi(tmp_path / "roi.json")
    assert r.camera == "centre" and np.allclose(r.polygon, p.polygon)
    q = SeedPicker(img, "centre")
    q.load(tmp_path)
    assert np.allclose(q.seed_array, p.seed_array) and np.allclose(q.polygon, p.polygon)
    with pytest.raises(InputError, match="picker is for"):
        SeedPicker(img, "left").load(tmp_path)
    plt.close("all")


def _click(picker, camera, u, v, button=1):
    ax = picker.axes[camera]
    x, y = ax.transData.transform((u, v))
    ev = MouseEvent("button_press_event", picker.fig.canvas, x, y, button=button)
    picker.fig.canvas.callbacks.process("button_press_event", ev)


def test_manual_seeds_in_every_image(tmp_path):
    rng = np.random.default_rng(1)
    imgs = {n: rng.integers(0, 255, (60, 80)).astype(np.uint8) for n in ("left", "centre", "right")}
    p = SeedPicker(imgs["centre"], "centre", others={"left": imgs["left"], "right": imgs["right"]})
    p.fig.canvas.draw()
    _click(p, "centre", 20, 30)
    _click(p, "left", 24, 31)
    _click(p, "right", 15, 29)
    _click(p, "centre", 50, 10)
    _click(p, "left", 55, 12)
    assert not p.complete
    p.save(tmp_path)
    s = load_seeds(tmp_path / "seeds.json")
    assert s.mode == "semi-automatic" and s.given("right").tolist() == [True, False]
    _click(p, "centre", 20.5, 30.5, button=3)  # right click: seed 0 active again
    assert p.active == 0
    _click(p, "right", 16, 28)  # moves seed 0 in the right image
    p.set_active(1)
    _click(p, "right", 45, 11)
    assert p.complete
    p.save(tmp_path)
    s = load_seeds(tmp_path / "seeds.json")
    assert s.mode == "manual"
    assert np.allclose(s.points["right"], [[16, 28], [45, 11]], atol=0.05)
    assert np.allclose(s.points["left"], [[24, 31], [55, 12]], atol=0.05)
    q = SeedPicker(imgs["centre"], "centre", others={"left": imgs["left"], "right": imgs["right"]})
    q.load(tmp_path)
    assert q.complete and np.allclose(q.points_by_camera()["right"], s.points["right"])
    # the panel geometry for scripted clicks: figure pixel -> image pixel
    box = p.panel_box("right")
    assert box["width"] == pytest.approx(80) and box["x0"] == pytest.approx(160) and box["height"] == pytest.approx(60)
    fx, fy = box["x0"] + (10 + 0.5) * box["scale"], box["y0"] + (20 + 0.5) * box["scale"]
    x, y = fx, box["figure_px"][1] - fy  # matplotlib display coordinates have y up
    assert np.allclose(p.axes["right"].transData.inverted().transform((x, y)), (10, 20), atol=1e-6)
    with pytest.raises(InputError, match="not one of the other images"):
        p.place("top", 1, 1)
    plt.close("all")
