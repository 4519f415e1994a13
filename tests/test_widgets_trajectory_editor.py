"""3-D trajectory viewer / key-point editor (thesis A.2.7) driven headless: pick, size, move, connect, track,
save/load, static images."""

import os

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from dapuzzo_nb import status as S  # noqa: E402
from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.tracking.keypoints import KeyPointSet, template  # noqa: E402
from dapuzzo_nb.widgets.keypoint_editor import KeypointEditor  # noqa: E402

STEP = np.array([1.0, 0.0, -0.5])


def _cloud(frames=8, n=300, seed=0):
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(0, 50, (n, 3))
    rows = [(i, f, *(p + f * STEP)) for i, p in enumerate(p0) for f in range(frames)]
    return pd.DataFrame(rows, columns=["point_id", "frame", "X", "Y", "Z"]), p0


def test_editor_places_moves_connects_and_tracks(tmp_path):
    tab, p0 = _cloud()
    ed = KeypointEditor(tab, template("walking"), frame=3, interactive=False, window_size=(320, 240))
    assert ed.size > 0  # derived: 4 x the point spacing
    name = ed.new_keypoint()  # the template's first unplaced name
    assert name == "head"
    target = p0[10] + 3 * STEP
    kp = ed.pick(target + 0.2)  # nearest tracked point at the current frame
    assert kp.frame == 3 and np.allclose(kp.position, target)
    ed.set_size(12.0)
    ed.move("Z", 2.0)
    moved = [k for k in ed.set.keypoints if k.name == "head"][-1]
    assert np.allclose(moved.position, target + [0, 0, 2.0]) and moved.size == 12.0
    ed.new_keypoint("neck")
    ed.pick(p0[20] + 3 * STEP)
    ed.connect("head", "neck")
    kp_tab = ed.track()
    ok = kp_tab[kp_tab.status == S.OK]
    assert set(ok.keypoint) == {"head", "neck"} and ok.groupby("keypoint").size().min() == 8
    h = ok[ok.keypoint == "head"].sort_values("frame")[["X", "Y", "Z"]].to_numpy()
    assert np.allclose(np.diff(h, axis=0), STEP, atol=1e-9)  # follows the rigid field, forward and backward
    state = ed.redraw()
    assert state["keypoints"] == 2 and state["links"] == 1
    for mode in ("all trajs", "all trajs + actual crosses", "trajs with tail"):
        ed.set_mode(mode)
        assert ed.state["mode"] == mode
    assert ed.step(1) == 4 and ed.step(-2) == 2
    img = ed.screenshot()
    assert img.shape == (240, 320, 3) and img.std() > 0
    w = ed.widget()  # static image under papermill
    assert "image" in ed._ui and len(ed._ui["image"].value) > 1000
    ed._ui["direction"].value = -1
    ed._ui["play"].value = 1  # a tick of the Play widget: one frame backward
    assert ed.frame == 1
    p = ed.save(tmp_path / "set.json")
    again = KeypointEditor(tab, interactive=False, window_size=(160, 120))
    loaded = again.load(p)
    assert loaded.placed().names == ["head", "neck"] and ("head", "neck") in loaded.connections
    assert isinstance(KeyPointSet.load(p), KeyPointSet) and w is not None


def test_editor_errors_are_messages_in_the_ui():
    tab, _ = _cloud(frames=4)
    ed = KeypointEditor(tab, interactive=False, window_size=(160, 120))
    with pytest.raises(InputError, match="place the key-point first"):
        ed.new_keypoint("a")
        ed.move("X", 1.0)
    with pytest.raises(InputError, match="axis must be"):
        ed.move("W", 1.0)
    with pytest.raises(InputError, match="no key-point 'a' to connect"):
        ed.connect("a", "zz")  # 'a' is not placed yet
    ed.widget()
    ed._guard(ed.set_size, -1.0)  # a bad value typed in the UI: a status message, no exception
    assert "size must be > 0" in ed._ui["status"].value
