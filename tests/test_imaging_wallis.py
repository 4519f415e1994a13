"""Wallis filter (anchors.md §3): exact formula, targets reached, dtypes, flat and bad input."""

import numpy as np
import pytest
from scipy import ndimage

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.imaging.wallis import local_mean_std, wallis_filter


def weak_texture(shape=(120, 160), mean=90.0, std=3.0, seed=1, ramp_grey=40.0):
    rng = np.random.default_rng(seed)
    t = ndimage.gaussian_filter(rng.normal(size=shape), 1.5)
    t = (t - t.mean()) / t.std()
    ramp = np.linspace(-ramp_grey / 2, ramp_grey / 2, shape[1])[None, :]  # illumination gradient
    return mean + ramp + std * t


def brute_force(g, i, j, window, b, c, mf, sf):
    """Direct evaluation at pixel (i, j) with reflected borders (scipy 'reflect' = numpy 'symmetric')."""
    r = window // 2
    p = np.pad(g, r, mode="symmetric")[i : i + window, j : j + window]
    mg, sg = p.mean(), p.std()
    r1 = c * sf / (c * sg + (1 - c) * sf)
    r0 = b * mf + (1 - b - r1) * mg
    return r1 * g[i, j] + r0


@pytest.mark.parametrize("b,c", [(1.0, 0.94), (0.6, 0.5), (1.0, 1.0), (0.0, 0.0)])
def test_matches_formula_pixelwise(b, c):
    g = weak_texture()
    out = wallis_filter(g, window=21, b=b, c=c, target_mean=127.0, target_std=40.0)
    for i, j in [(0, 0), (5, 70), (60, 80), (119, 159), (30, 3)]:
        assert out[i, j] == pytest.approx(brute_force(g, i, j, 21, b, c, 127.0, 40.0), abs=1e-8)


def test_local_mean_std_exact():
    g = weak_texture(seed=3)
    m, s = local_mean_std(g, 7)
    p = g[40:47, 50:57]
    assert m[43, 53] == pytest.approx(p.mean(), abs=1e-10)
    assert s[43, 53] == pytest.approx(p.std(), abs=1e-9)


def test_weak_texture_moves_to_targets():
    g = weak_texture(ramp_grey=0.0)  # a ramp would add to s_g yet be removed by the filter
    m0, s0 = local_mean_std(g, 21)
    inner = (slice(15, -15), slice(15, -15))
    assert abs(m0[inner] - 127).mean() > 30 and s0[inner].mean() < 3.5
    full = wallis_filter(g, c=1.0, b=1.0)
    m1, s1 = local_mean_std(full, 21)
    # c = b = 1: each pixel's own window gets mean 127 and std 40 exactly; neighbouring windows nearly
    assert np.median(np.abs(m1[inner] - 127.0)) < 6.0  # was > 30
    assert np.median(s1[inner]) == pytest.approx(40.0, rel=0.1)
    # thesis defaults c = 0.94: r1 = c sf / (c sg + (1 - c) sf) bounds the gain
    d = wallis_filter(g)
    m2, s2 = local_mean_std(d, 21)
    sg = np.median(s0[inner])
    expected_std = 0.94 * 40 / (0.94 * sg + 0.06 * 40) * sg
    assert np.median(s2[inner]) == pytest.approx(expected_std, rel=0.1)
    assert expected_std > 5 * sg
    assert np.median(np.abs(m2[inner] - 127.0)) < 6.0


def test_illumination_gradient_removed():
    g = weak_texture(ramp_grey=80.0)
    m0, _ = local_mean_std(g, 21)
    out = wallis_filter(g)
    m1, _ = local_mean_std(out, 21)
    inner = (slice(15, -15), slice(15, -15))
    assert np.ptp(m0[inner]) > 50
    assert np.ptp(m1[inner]) < 0.25 * np.ptp(m0[inner])


def test_flat_image_finite():
    flat = np.full((40, 50), 77, np.uint8)
    out = wallis_filter(flat)
    assert np.isfinite(out).all()
    assert np.allclose(out, 127.0)  # b = 1: the mean is forced to the target
    out_b = wallis_filter(flat, b=0.5, c=1.0)
    assert np.allclose(out_b, 0.5 * 127 + 0.5 * 77)


def test_dtypes_agree():
    g = weak_texture()
    g8 = np.clip(np.rint(g), 0, 255).astype(np.uint8)
    ref = wallis_filter(g8.astype(np.float64))
    for img in (g8, g8.astype(np.uint16), g8.astype(np.float32)):
        out = wallis_filter(img)
        assert out.dtype == np.float64 and out.shape == g8.shape
        assert np.allclose(out, ref, atol=1e-6)
    g16 = g8.astype(np.uint16) * 257  # full 16-bit range: same image scaled
    out16 = wallis_filter(g16, target_mean=127 * 257, target_std=40 * 257)
    assert np.allclose(out16 / 257, ref, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"window": 20}, "window"),
        ({"window": 1}, "window"),
        ({"window": 301}, "larger"),
        ({"b": 1.5}, "b must"),
        ({"c": -0.1}, "c must"),
        ({"target_std": 0.0}, "target_std"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(InputError, match=match):
        wallis_filter(weak_texture(), **kwargs)


def test_bad_images():
    with pytest.raises(InputError, match="grey"):
        wallis_filter(np.zeros((30, 30, 3)))
    bad = weak_texture()
    bad[3, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        wallis_filter(bad)


def test_wallis_params_mean_the_same_on_any_bit_depth():
    from dapuzzo_nb.imaging.wallis import WallisParams

    rng = np.random.default_rng(4)
    img8 = np.clip(rng.normal(60, 6, (80, 90)), 0, 255).round()
    img8[0, 0] = 255.0  # a highlight: the white level of the data is 255, of the 16-bit copy 65535
    img16 = img8 * 257.0
    p = WallisParams(window=15)
    out8, out16 = p.apply(img8), p.apply(img16)
    assert np.allclose(out16, out8 * 257.0, rtol=1e-9, atol=1e-6)
    # the local statistics forced toward the targets, 127 / 40 grey levels of an 8-bit image: the mean reached
    # (b = 1), the std expanded from 6 to c s_f s_g / (c s_g + (1 - c) s_f) = 28.1 (c = 0.94)
    inner = out8[20:-20, 20:-20]
    assert abs(inner.mean() - 127.0) < 3.0 and abs(inner.std() / 28.1 - 1.0) < 0.1
    assert out8.min() >= 0.0 and out8.max() <= 255.0


def test_parse_wallis():
    from dapuzzo_nb.imaging.wallis import WallisParams, parse_wallis

    assert parse_wallis("off") is None and parse_wallis("on") == WallisParams()
    assert parse_wallis("window=31, c=0.8") == WallisParams(window=31, c=0.8)
    for bad, needle in (("window=30", "odd"), ("size=3", "keys"), ("c=high", "not a float"), ("b=2", "b")):
        with pytest.raises(InputError, match=needle):
            parse_wallis(bad)
