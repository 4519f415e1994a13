"""Real-time growing view and the matching-result viewer (A.2.4) on the exact plane, headless (Agg)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.matching.dense import match_dense  # noqa: E402
from dapuzzo_nb.matching.presets import dense_preset  # noqa: E402
from dapuzzo_nb.synth import rig  # noqa: E402
from dapuzzo_nb.widgets.growing_view import GrowingView  # noqa: E402
from dapuzzo_nb.widgets.match_viewer import parameter_values, plot_match_parameters  # noqa: E402
from tests.test_matching_dense import _plane_images, _truth_uv  # noqa: E402


def test_growing_view_and_affine_viewer():
    cams = rig("validation-triplet", scale=0.5)
    imgs = _plane_images(cams)
    t, s = cams[1], [cams[0], cams[2]]
    view = GrowingView(imgs[1], show_bar=False)
    r = match_dense(
        imgs[1],
        [imgs[0], imgs[2]],
        template_camera=t,
        search_cameras=s,
        params=dense_preset("dummy", pixel_shift=2),
        roi_polygon=[[60, 50], [260, 50], [260, 190], [60, 190]],
        callback=view.callback,
        chunk_nodes=1500,
    )
    counts = [c for c, _ in view.history]
    assert len(counts) >= 3 and counts == sorted(counts) and counts[-1] >= r.n_points > 0
    assert view.history[-1][1] > 0.95
    drawn = sum(len(c.get_offsets()) for c in view.ax.collections)
    assert drawn == counts[-1]  # every matched node drawn exactly once
    # a1 a2 b1 b2 against the exact plane mapping (central differences of the true correspondence)
    tp = r.template_points
    for j, sc in enumerate(s):
        ok = r.multi.status[j] == 0
        du = (_truth_uv(t, sc, tp + [1, 0]) - _truth_uv(t, sc, tp - [1, 0])) / 2
        dv = (_truth_uv(t, sc, tp + [0, 1]) - _truth_uv(t, sc, tp - [0, 1])) / 2
        for name, truth in (("a1", du[:, 0]), ("a2", dv[:, 0]), ("b1", du[:, 1]), ("b2", dv[:, 1])):
            err = parameter_values(r, sc.name, name)[ok] - truth[ok]
            assert np.median(np.abs(err)) < 0.01, (sc.name, name, np.median(np.abs(err)))
    fig = plot_match_parameters(r, "left", template_image=imgs[1])
    assert len(fig.axes) == 8  # 4 panels + 4 colour bars
    with pytest.raises(InputError, match="no search camera"):
        parameter_values(r, "nobody")
    with pytest.raises(InputError, match="parameter"):
        parameter_values(r, 0, "c7")
    plt.close("all")
