"""Region growing continued from pre-matched nodes (a resumed run): they are kept as given and the growing
goes on from their frontier, so that the result equals an uninterrupted run's."""

from __future__ import annotations

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.dense import match_dense
from dapuzzo_nb.matching.presets import dense_preset
from dapuzzo_nb.synth import rig
from tests.test_matching_dense import _plane_images


@pytest.fixture(scope="module")
def plane_full():
    cams = rig("validation-triplet", scale=0.5)
    imgs = _plane_images(cams)
    kw = dict(
        template_camera=cams[1],
        search_cameras=[cams[0], cams[2]],
        params=dense_preset("dummy").replace(pixel_shift=2),
        seeds=np.array([[160.0, 120.0]]),
        filters=False,
        callback=lambda fraction, grid: None,  # grow in chunks (order = the chunk of each node)
        chunk_nodes=1000,
    )
    full = match_dense(imgs[1], [imgs[0], imgs[2]], **kw)
    return cams, imgs, kw, full


def test_grow_continues_from_prematched_nodes(plane_full):
    cams, imgs, kw, full = plane_full
    g = full.grid
    matched = np.flatnonzero(g.status.ravel() == 0)
    assert len(matched) > 10000
    # the nodes matched in the first half of the growing, as an interrupted run's log holds them
    order = g.order.ravel()[matched]
    early = matched[order <= np.median(order)]
    assert order.max() >= 10 and 0.3 * len(matched) < len(early) < 0.7 * len(matched)
    out = g.out.reshape(-1, 2, K.N_OUT)[early]
    depth = g.depth_mm.ravel()[early]
    res = match_dense(imgs[1], [imgs[0], imgs[2]], prematched=(early, out, depth), **kw)
    r = res.grid
    # the given nodes are kept as they were
    assert (r.status.ravel()[early] == 0).all()
    np.testing.assert_array_equal(r.out.reshape(-1, 2, K.N_OUT)[early], out)
    np.testing.assert_array_equal(r.depth_mm.ravel()[early], depth)
    # the growing went on from their frontier: the same nodes as without the interruption, in fewer evaluations
    now = np.flatnonzero(r.status.ravel() == 0)
    assert abs(len(now) - len(matched)) <= 0.01 * len(matched)
    assert len(np.intersect1d(now, matched)) >= 0.99 * len(matched)
    assert r.evaluations <= g.evaluations - 0.9 * len(early)
    common = np.intersect1d(now, matched)
    uv_full = g.out.reshape(-1, 2, K.N_OUT)[common][:, :, K.OUT_U]
    uv_res = r.out.reshape(-1, 2, K.N_OUT)[common][:, :, K.OUT_U]
    assert np.nanmax(np.abs(uv_full - uv_res)) < 0.05  # px: the same matches (a node's start may differ)


def test_prematched_is_checked(plane_full):
    cams, imgs, kw, full = plane_full
    n = full.grid.status.size
    with pytest.raises(InputError, match="distinct grid indices"):
        match_dense(
            imgs[1], [imgs[0], imgs[2]], prematched=(np.array([n + 5]), np.zeros((1, 2, K.N_OUT)), np.zeros(1)), **kw
        )
    with pytest.raises(InputError, match="do not match"):
        match_dense(imgs[1], [imgs[0], imgs[2]], prematched=(np.array([3]), np.zeros((1, 3, K.N_OUT)), [0.0]), **kw)


def test_a_restart_reuses_the_previous_grids_results_array_with_the_same_result(plane_full, monkeypatch):
    # two separate ROI parts and one seed in the first: the second part is found by a restart, which writes into
    # the first growing's LSM-results array (no second array of the grid's size) and gives the same grid
    import dapuzzo_nb.matching.dense as D
    from dapuzzo_nb.matching import growing as G

    cams, imgs, kw, _ = plane_full
    h, w = imgs[1].shape
    roi = np.zeros((h, w), bool)
    roi[60:180, 40:140] = True
    roi[60:180, 180:290] = True
    kw = {**kw, "seeds": np.array([[90.0, 120.0]]), "roi_mask": roi}
    calls = []
    real = G.grow

    def spy(*a, reuse=None, **k):
        if reuse is not None:
            k["reuse_initial"] = reuse
        r = real(*a, **k)
        calls.append((k.get("initial"), k.get("reuse_initial", False), r))
        return r

    monkeypatch.setattr(D, "grow", spy)
    reused = match_dense(imgs[1], [imgs[0], imgs[2]], **kw)
    restarts = [(i, ru, r) for i, ru, r in calls if i is not None and ru]
    assert restarts and sum(x["new_nodes"] for x in reused.restarts) > 2000
    assert all(np.shares_memory(r.out, i.out) for i, _, r in restarts)
    calls.clear()
    monkeypatch.setattr(D, "grow", lambda *a, **k: spy(*a, reuse=False, **k))
    fresh = match_dense(imgs[1], [imgs[0], imgs[2]], **kw)
    assert not any(np.shares_memory(r.out, i.out) for i, _, r in calls if i is not None)
    np.testing.assert_array_equal(reused.grid.status, fresh.grid.status)
    np.testing.assert_array_equal(reused.grid.out, fresh.grid.out)
    np.testing.assert_array_equal(reused.template_points, fresh.template_points)


def test_the_results_array_is_allocated_outside_numpys_huge_page_advice():
    # numpy advises transparent huge pages for arrays of 4 MB and more; where the kernel then compacts memory on the
    # first fault, the grower's first results array of a process stalled (1.4-2.2 s for 192 MB): numba allocates it
    from dapuzzo_nb.matching import growing as G

    res = G._results_array(None, 5000, 3, 2)
    assert res.shape == (5003, 2, K.N_OUT) and np.isnan(res).all()
    assert res.base.shape == (5000 + G.SEED_ROWS, 2, K.N_OUT)  # spare seed rows for a restart's reuse
    assert not res.base.flags.owndata  # numba's allocation (numpy's own would own its data, with the advice)
