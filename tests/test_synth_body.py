"""The articulated body of the synthetic lab: skin, ray casting, material points, motions, rendering truth."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from dapuzzo_nb.acquisition import field_camera, split_fields
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import (
    BodyRenderSettings,
    HumanBody,
    Room,
    frame_camera,
    motion_pose,
    render_body,
    render_interlaced,
    rig,
)
from dapuzzo_nb.synth import body_kernels as K
from dapuzzo_nb.synth.body import BONES
from dapuzzo_nb.synth.body_motion import WALK_SPEED_MM_S, motion
from dapuzzo_nb.synth.body_session import point_truth, sample_material_points


@pytest.fixture(scope="module")
def body():
    return HumanBody()


def _surface_points(pose, n, seed=0):
    """Surface points by casting rays from around the body toward its joints."""
    rng = np.random.default_rng(seed)
    joints = np.array(list(pose.joint_positions().values()))
    target = joints[rng.integers(0, len(joints), n)] + rng.normal(0, 30, (n, 3))
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    origin = target + 2500 * d
    t, hit = pose.intersect(origin, target - origin)
    dirs = (target - origin) / np.linalg.norm(target - origin, axis=1)[:, None]
    return (origin + t[:, None] * dirs)[hit], origin[hit], dirs[hit], t[hit]


def test_rest_skin_is_one_closed_smooth_surface(body):
    rest = body.rest_pose()
    v, f = rest.mesh(10.0)
    # one closed surface of genus 0: V − E + F = 2
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    assert len(v) - len(edges) + len(f) == 2
    height = v[:, 2].max() - v[:, 2].min()
    assert abs(height - 1750) < 15  # the feet on z = 0, the head top at ≈ 1.75 m
    # no crease: normals 0.5 mm apart differ by < 0.5 mm / (smallest curvature radius: ≈ 4 mm under the nose)
    X, *_ = _surface_points(rest, 3000)
    n0 = rest.normals(X)
    t = np.cross(n0, np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t /= np.linalg.norm(t, axis=1)[:, None]
    Y = rest.project_to_surface(X + 0.5 * t)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n0, rest.normals(Y)), -1, 1)))
    assert np.abs(rest.implicit(Y)).max() < 1e-6
    assert ang.max() < 8.0 and np.percentile(ang, 99) < 2.5  # the sharpest fillet: under the nose


def test_ray_casting_finds_the_first_crossing(body):
    pose = motion_pose(body, "walking", 13)
    X, origin, dirs, t = _surface_points(pose, 2000, seed=1)
    assert len(X) > 1500
    assert np.abs(pose.implicit(X)).max() < 1e-6
    # no earlier crossing: F > 0 at 2 mm steps before the hit (the thinnest part is > 40 mm thick)
    s = np.linspace(0.0, 1.0, 400)[None, :-1] * (t[:, None] - 0.05)
    P = origin[:, None, :] + s[..., None] * dirs[:, None, :]
    assert pose.implicit(P.reshape(-1, 3)).min() > 0
    # a ray recorded once guides its neighbours to the same hits (the renderer's sub-pixel rays)
    c = np.array([0.0, -5000.0, 200.0])
    rng = np.random.default_rng(2)
    jp = np.array(list(pose.joint_positions().values()))
    tgt = jp[rng.integers(0, len(jp), 3000)] + rng.normal(0, 60, (3000, 3))
    ref = tgt - c
    ref /= np.linalg.norm(ref, axis=1)[:, None]
    sub = ref + rng.normal(0, 1.5e-3, ref.shape)  # ≈ 7 mm apart at 5 m: pixel-scale neighbours
    sub /= np.linalg.norm(sub, axis=1)[:, None]
    tg, tp = K.guided_pairs(pose.prim, pose.blend, pose.geo, c, ref, sub, 1e9)
    assert (tg >= 0).sum() > 1000 and np.array_equal(tg >= 0, tp >= 0)
    np.testing.assert_allclose(tg[tp >= 0], tp[tp >= 0], atol=1e-6)


def test_material_points_move_with_their_bones(body):
    poses = [motion_pose(body, "walking", f) for f in range(0, 55, 9)]
    m, parts = sample_material_points(body, poses, 1000, seed=3)
    assert len(m) == 1000 and len(np.unique(parts)) >= len(body.parts) - 1  # all but perhaps the small nose
    bones = [body.parts[k].bone for k in parts]
    joint = {b: j for b, _, j in BONES}
    dist = []
    for pose in poses:
        X = pose.to_world(m, parts)
        jp = pose.joint_positions()
        J = np.array([jp[joint[b]] for b in bones])
        dist.append(np.linalg.norm(X - J, axis=1))
        st = point_truth(pose, m, parts, [])
        on = st["on_surface"]
        assert on.mean() > 0.95  # a few are buried where a limb touches another
        assert np.abs(pose.implicit(X[on])).max() < 1e-6
        # the skin at X carries the same material point
        mm, part, wd = pose.material_points(X[on])
        np.testing.assert_allclose(mm, m[on], atol=1e-6)
        assert np.array_equal(part, parts[on]) and (wd == 1).all()
    dist = np.array(dist)
    assert np.abs(dist - dist[0]).max() < 1e-6  # rigid: the distance to the bone's joint never changes
    moved = np.linalg.norm(poses[-1].to_world(m, parts) - poses[0].to_world(m, parts), axis=1)
    assert np.median(moved) > 500  # while the body walks on


def test_walking_gait(body):
    m = motion("walking")
    floor = m.floor_z_mm
    poses = [motion_pose(body, "walking", f) for f in np.arange(0, 30, 0.5)]  # a gait cycle and more
    J = [p.joint_positions() for p in poses]
    pelvis = np.array([j["pelvis"] for j in J])
    speed = np.polyfit(np.arange(len(J)) * 0.5 / m.frame_rate_hz, pelvis[:, 0], 1)[0]
    assert abs(speed - WALK_SPEED_MM_S) < 1.0  # along +X, parallel to the cameras
    assert np.ptp(pelvis[:, 1]) < 60 and np.ptp(pelvis[:, 2]) < 80
    # the feet never sink into the floor, one always touches it (within 10 mm), the other lifts in swing
    from dapuzzo_nb.synth.body_motion import _sole_points

    pts, parts = _sole_points(body)
    lows = np.array(
        [[p.to_world(pts[parts == k], parts[parts == k])[:, 2].min() for k in np.unique(parts)] for p in poses]
    )
    assert lows.min() > floor - 1e-3 and lows.min(axis=1).max() < floor + 10
    assert lows.max() > floor + 25
    assert np.abs(np.diff(pelvis[:, 2])).max() < 15  # smooth: < 15 mm per half frame
    # no jumps: the joints' accelerations stay below their speeds (per half frame)
    P = np.array([[j[k] for k in j] for j in J])
    v, a = np.abs(np.diff(P, axis=0)).max(), np.abs(np.diff(P, 2, axis=0)).max()
    assert v < 100 and a < 0.6 * v
    # the legs and the arms pass each other (the near one hides the far one), the arms opposite to the legs
    ankle = np.array([j["ankle_r"][0] - j["ankle_l"][0] for j in J])
    wrist = np.array([j["wrist_r"][0] - j["wrist_l"][0] for j in J])
    assert ankle.min() < -400 and ankle.max() > 400 and np.corrcoef(ankle, wrist)[0, 1] < -0.8
    # the cameras on −Y see the right side: the right leg is nearer at every instant
    assert all(j["knee_r"][1] < j["knee_l"][1] for j in J)


def test_pitch_swings_the_arm_across_the_body(body):
    poses = [motion_pose(body, "pitch", f) for f in range(71)]
    J = [p.joint_positions() for p in poses]
    rel = np.array([(j["wrist_r"] - j["pelvis"]) for j in J])
    assert rel[:, 0].min() < -300 and rel[:, 0].max() > 100  # from its own side across to the left
    assert rel[:, 2].max() > J[0]["head"][2] - J[0]["pelvis"][2]  # raised above the head in the wind-up
    chest = np.array([j["bust"] - j["thorax"] for j in J])
    lean = np.degrees(np.arctan2(-chest[:, 1], chest[:, 2]))
    assert lean.max() > 20  # the trunk bends forward
    # smooth: second differences of the joint paths stay small (no jumps between keyframes)
    P = np.array([[j[k] for k in j] for j in J])
    v, a = np.abs(np.diff(P, axis=0)).max(), np.abs(np.diff(P, 2, axis=0)).max()
    assert 100 < v < 250 and a < 0.4 * v  # the hand at release: ≈ 4 m/s


@pytest.fixture(scope="module")
def triplet(body):
    cams = rig("baseball-triplet", scale=0.5)
    pose = motion_pose(body, "pitch", 20)
    room = Room(floor_z_mm=motion("pitch").floor_z_mm)
    return cams, pose, room, render_body(cams, pose, room=room, seed=4, frame=20)


def test_rendered_truth_reprojects_and_lies_on_the_skin(triplet):
    cams, pose, room, views = triplet
    for cam, (img, tr) in zip(cams, views):
        h, w = img.shape
        assert img.dtype == np.uint8 and (w, h) == cam.size
        body = tr["body"]
        assert 0.05 < body.mean() < 0.4
        vv, uu = np.nonzero(body)
        X = tr["xyz_mm"][body]
        assert np.abs(cam.project(X) - np.column_stack([uu, vv])).max() < 0.01
        assert np.abs(pose.implicit(X)).max() < 1e-6
        np.testing.assert_allclose(tr["normal"][body], pose.normals(X), atol=1e-6)
        # the material point seen is the one the bones carry there
        mm, part, wd = pose.material_points(X)
        np.testing.assert_allclose(tr["material_mm"][body], mm, atol=1e-9)
        assert np.array_equal(tr["label"][body], part + 10) and np.array_equal(tr["blend"][body], wd < 1)
        pure = ~tr["blend"][body]
        lab = tr["label"][body].astype(int) - 10
        np.testing.assert_allclose(pose.to_world(mm[pure], lab[pure]), X[pure], atol=1e-6)
        # the background: wall and floor points on their planes, seen through their pixels
        bg = ~body
        assert np.isin(tr["label"][bg], (1, 2)).all() and np.isnan(tr["material_mm"][bg]).all()
        wall = tr["label"] == 1
        np.testing.assert_allclose(tr["xyz_mm"][wall][:, 1], room.wall_y_mm, atol=1e-6)
        vb, ub = np.nonzero(bg)
        assert np.abs(cam.project(tr["xyz_mm"][bg]) - np.column_stack([ub, vb])).max() < 0.01


def _zncc(a, b):
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_patches_of_one_material_point_correlate_across_cameras_and_frames(body, triplet):
    cams, pose, room, views = triplet
    nxt = motion_pose(body, "pitch", 21)
    ((img1, _),) = render_body([cams[1]], nxt, room=room, seed=4, frame=21)
    imgA, trA = views[1]
    targets = [(cams[2], views[2][0], pose), (cams[1], img1, nxt)]
    rng = np.random.default_rng(5)
    r = 6
    h, w = imgA.shape
    z = []
    for _ in range(40000):
        if len(z) >= 40:
            break
        u, v = rng.integers(r + 1, w - r - 1), rng.integers(r + 1, h - r - 1)
        win = (slice(v - r, v + r + 1), slice(u - r, u + r + 1))
        if not trA["body"][win].all() or trA["blend"][win].any():
            continue
        M = trA["material_mm"][win].reshape(-1, 3)
        lab = trA["label"][win].ravel().astype(int) - 10
        row = []
        for cam, img, p in targets:
            X = p.to_world(M, lab)
            n = p.normals(X)
            d = cam.projection_centre_mm - X
            d /= np.linalg.norm(d, axis=1)[:, None]
            uv = cam.project(X)
            if (
                np.einsum("ij,ij->i", n, d).min() < 0.5
                or np.abs(p.implicit(X)).max() > 1e-6
                or not cam.in_image(uv, 2).all()
                or not p.unblocked(X, cam.projection_centre_mm, 0.01, n).all()
            ):
                break
            other = map_coordinates(img.astype(float), uv[:, ::-1].T, order=1)
            row.append(_zncc(imgA[win].astype(float).ravel(), other))
        if len(row) == 2:
            z.append(row)
    z = np.array(z)
    assert len(z) >= 20
    assert np.median(z[:, 0]) > 0.9 and np.median(z[:, 1]) > 0.9  # measured ≈ 0.97 (seed 4, 320×240)


def test_interlaced_frames_show_the_field_offset(body):
    cam = rig("walking-pair")[0]
    fc = frame_camera(cam)
    assert fc.size == (768, 576) and cam.size == (768, 288)
    odd_cam = field_camera(fc, "odd")
    X = np.random.default_rng(0).uniform([-1500, -300, -800], [1500, 300, 800], (200, 3))
    np.testing.assert_allclose(odd_cam.project(X), cam.project(X), atol=1e-9)
    room = Room()
    p0, p1 = motion_pose(body, "walking", 20), motion_pose(body, "walking", 20.5)
    fast = BodyRenderSettings(supersampling=1)
    full, odd, tr_odd, tr_even = render_interlaced(fc, p0, p1, fast, room, seed=1, frame=20)
    o, e = split_fields(full)
    assert np.array_equal(o, odd) and full.shape == (2 * cam.size[1], cam.size[0])
    # the even rows show the body half a frame later: as rendered directly at t + 0.5
    ((_, direct),) = render_body([field_camera(fc, "even")], p1, fast, room)
    assert np.array_equal(direct["body"], tr_even["body"])
    # the body moved by speed × 20 ms in the image: the expected shift of the pelvis projection
    shift = fc.project(p1.joint_positions()["pelvis"])[0, 0] - fc.project(p0.joint_positions()["pelvis"])[0, 0]
    cols = np.arange(full.shape[1])
    cx_odd = (tr_odd["body"] * cols).sum() / tr_odd["body"].sum()
    cx_even = (tr_even["body"] * cols).sum() / tr_even["body"].sum()
    assert shift > 3 and abs((cx_even - cx_odd) - shift) < 0.6 * shift  # the limbs swing on top
    # the saw pattern: where the body moved between the fields, a frame row and the next (other field) disagree
    g = full.astype(float)
    go, ge = g[1::2], g[0::2]
    mo, me = tr_odd["body"], tr_even["body"]
    saw = mo[:-1] != me[1:]  # odd row 2k + 1 against even row 2k + 2
    assert saw.sum() > 2 * cam.size[1]
    across = np.abs(go[:-1] - ge[1:])[saw].mean()
    within = np.abs(go[:-1] - go[1:])[saw].mean()  # the same pixels two rows apart in one field
    assert across > 1.5 * within


def test_visibility_agrees_with_ray_casting(body, triplet):
    cams, pose, room, views = triplet
    m, parts = sample_material_points(body, [pose], 3000, seed=6)
    st = point_truth(pose, m, parts, cams)
    X = st["X"]
    for cam, (_img, tr) in zip(cams, views):
        c = st["cameras"][cam.name]
        vis = c["visible"]
        assert 0.2 < vis.mean() < 0.7
        # through the pixel of a visible point nothing nearer is seen (but for edges within half a pixel)
        slack = 3 * np.linalg.norm(X - cam.projection_centre_mm, axis=1) * cam.pixel_mm[0] / cam.c_mm
        slack /= np.maximum(c["cos"], 0.2)
        px = np.rint(c["uv"][vis]).astype(int)
        d_seen = cam.depth(tr["xyz_mm"][px[:, 1], px[:, 0]])
        assert np.mean(d_seen > cam.depth(X[vis]) - slack[vis]) > 0.97
        assert np.median(np.abs(d_seen - cam.depth(X[vis]))) < np.median(slack[vis]) / 3
        # facing, inside the image, on the skin, but hidden: something nearer is seen through its pixel
        hid = st["on_surface"] & (c["cos"] > 0.3) & cam.in_image(c["uv"], 1) & ~vis
        assert hid.sum() > 20
        ph = np.rint(c["uv"][hid]).astype(int)
        depth = cam.depth(tr["xyz_mm"].reshape(-1, 3)).reshape(tr["label"].shape)
        near = np.min([depth[ph[:, 1] + i, ph[:, 0] + j] for i in (-1, 0, 1) for j in (-1, 0, 1)], axis=0)
        assert np.mean(near < cam.depth(X[hid]) - 20) > 0.97  # within a pixel


def test_bad_settings_are_refused():
    with pytest.raises(InputError, match="supersampling"):
        BodyRenderSettings(supersampling=0)
    with pytest.raises(InputError, match="vignetting"):
        BodyRenderSettings(vignetting=1.2)
    with pytest.raises(InputError, match="height_mm"):
        HumanBody(height_mm=-3)
    with pytest.raises(InputError, match="unknown bone"):
        HumanBody().pose({"tail": np.eye(3)})
    with pytest.raises(InputError, match="motion"):
        motion_pose(HumanBody(), "dance", 0)
    with pytest.raises(InputError, match="Room"):
        Room(texel_mm=0.1)
