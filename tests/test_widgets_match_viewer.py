"""Matching-result viewer (A.2.4) with point picking: a click on the template marks the match in every
search image and reports that point's LSM values."""

import matplotlib

matplotlib.use("Agg")

from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backend_bases import MouseEvent  # noqa: E402

from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.matching.lsm import LSMResult  # noqa: E402
from dapuzzo_nb.matching.multi import MultiResult  # noqa: E402
from dapuzzo_nb.widgets.match_viewer import MatchViewer  # noqa: E402


def _result(n=40):
    rng = np.random.default_rng(2)
    tp = rng.uniform(5, 70, (n, 2))
    per, pts, st = [], [], []
    for j, shift in enumerate((np.array([3.0, -1.0]), np.array([-4.0, 2.0]))):
        p = tp + shift
        aff = np.tile([0.0, 1.0 + 0.01 * j, 0.02, 0.0, -0.03, 1.0], (n, 1))
        status = np.zeros(n, np.int64)
        status[5] = 9 if j == 1 else 0
        per.append(
            LSMResult(
                points=p,
                sigma0=rng.uniform(1, 3, n),
                sigma_xy=rng.uniform(0.01, 0.05, (n, 2)),
                zncc=rng.uniform(0.8, 1, n),
                iterations=np.full(n, 4),
                affine=aff,
                quadratic=np.zeros((n, 6)),
                radiometric=np.tile([0.0, 1.0], (n, 1)),
                epipolar_distance=np.zeros(n),
                shift=np.zeros((n, 2)),
                n_params=np.full(n, 8),
                excluded=np.zeros(n, np.int32),
                status=status,
            )
        )
        pts.append(p)
        st.append(status)
    multi = MultiResult(np.stack(pts), np.stack(st), tuple(per), np.zeros((2, n), np.int64))
    return SimpleNamespace(template_points=tp, multi=multi, template_name="centre", search_names=("left", "right"))


def test_click_picks_the_point_and_shows_its_matches():
    res = _result()
    imgs = {n: np.zeros((80, 80), np.uint8) for n in ("centre", "left", "right")}
    mv = MatchViewer(res, imgs, colour_by="a1", search="left")
    mv.fig.canvas.draw()
    u, v = res.template_points[7] + 0.8
    x, y = mv.ax.transData.transform((u, v))
    mv.fig.canvas.callbacks.process("button_press_event", MouseEvent("button_press_event", mv.fig.canvas, x, y, 1))
    assert mv.selected == 7
    info = mv.info
    assert np.allclose(info["left"]["uv"], res.template_points[7] + [3, -1])
    assert np.allclose(info["right"]["uv"], res.template_points[7] + [-4, 2])
    assert info["left"]["a1"] == pytest.approx(1.0) and info["right"]["a1"] == pytest.approx(1.01)
    assert info["left"]["b1"] == pytest.approx(-0.03)
    assert np.allclose(mv._marks["right"].get_xydata(), [res.template_points[7] + [-4, 2]])
    # a point rejected in one image: no mark there
    mv.pick(*res.template_points[5])
    assert mv.info["right"]["status"] == 9 and len(mv._marks["right"].get_xydata()) == 0
    assert mv.pick(-50, -50) is None
    with pytest.raises(InputError, match="no image for cameras"):
        MatchViewer(res, {"centre": imgs["centre"]})
