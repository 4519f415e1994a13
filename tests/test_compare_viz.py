"""Figures 6.13–6.15: histograms and the deviation colour map render with the right colours."""

import numpy as np
import pytest

from dapuzzo_nb.viz.deviation import deviation_image, error_histogram, png_bytes


def _plane_with_deviation():
    g = np.linspace(-10, 10, 41)
    X, Y = np.meshgrid(g, g)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    d = np.where(pts[:, 0] > 0, 0.5, -0.5)  # right half: +0.5 mm (red), left half: -0.5 mm (blue)
    return pts, d


@pytest.mark.parametrize("backend", ["pyvista", "matplotlib"])
def test_deviation_image_colours(backend, monkeypatch):
    # as `make test` sets it: OSMesa, which crashes VTK where libOSMesa is missing; the helper must cope
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    pts, d = _plane_with_deviation()
    img = deviation_image(pts, d, clim_mm=1.0, window_size=(320, 240), backend=backend)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    h, w, _ = img.shape
    rgb = img.astype(int)
    # central band of rows, left and right of the image centre
    left = rgb[h // 3 : 2 * h // 3, w // 8 : w // 3].reshape(-1, 3)
    right = rgb[h // 3 : 2 * h // 3, w // 2 + w // 16 : w // 2 + w // 5].reshape(-1, 3)
    left = left[(np.abs(left - 255).sum(axis=1) > 60)]  # drop background
    right = right[(np.abs(right - 255).sum(axis=1) > 60)]
    assert len(left) > 50 and len(right) > 50
    assert left[:, 2].mean() > left[:, 0].mean() + 40  # blue for negative deviations
    assert right[:, 0].mean() > right[:, 2].mean() + 40  # red for positive deviations
    assert png_bytes(img)[:8] == b"\x89PNG\r\n\x1a\n"


def test_histograms():
    import matplotlib.pyplot as plt

    d = np.array([-0.3, -0.1, 0.0, 0.05, 0.15, 0.4, 1.2])
    fig = error_histogram(d, bin_width_mm=0.1)
    heights = [p.get_height() for p in fig.axes[0].patches]
    assert sum(heights) == len(d)
    fig2 = error_histogram(d, absolute=True, bin_width_mm=0.1)
    assert min(p.get_x() for p in fig2.axes[0].patches) >= 0.0
    assert sum(p.get_height() for p in fig2.axes[0].patches) == len(d)
    assert png_bytes(fig)[:4] == b"\x89PNG"
    plt.close("all")
