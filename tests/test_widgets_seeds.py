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
