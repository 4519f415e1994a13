"""Camcorder synchronisation on synthetic videos with known offsets (PyAV-written frames + audio with claps).

The cases here were not used to develop the method (developed on scenes with seeds 0-2, 25 fps, one clap
at 2.6 s, a flash at 4.0 s): other offsets, scenes, clap shapes, frame rates, sample rates and codecs.
Targets (issue 13): <= 1/10 frame from audio, <= 1/4 frame from images.
"""

from __future__ import annotations

import numpy as np
import pytest

from dapuzzo_nb.acquisition import sync
from dapuzzo_nb.acquisition.synthetic import CamcorderScene, write_camcorder_videos
from dapuzzo_nb.errors import InputError

CASES = {
    "A": dict(
        starts=list(np.random.default_rng(2024).uniform(0, 2.4, 3)),
        fps=30.0,
        scene=CamcorderScene(
            duration_s=9.0, claps_s=(4.1, 6.3), clap_decay_s=0.006, flashes_s=(5.2,), flash_duration_s=0.25, seed=41
        ),
        audio_rates=[48000, 32000, 44100],
        container="mp4",
        audio_codec="aac",
        seed=7,
    ),
    "B": dict(
        starts=[0.55, 1.7731],
        fps=25.0,
        scene=CamcorderScene(
            duration_s=8.0,
            claps_s=(3.4,),
            clap_decay_s=0.02,
            flashes_s=(4.6,),
            flash_gain=0.4,
            light_drift=0.35,
            motion=False,
            seed=77,
        ),
        audio_rates=[44100, 48000],
        container="mkv",
        audio_codec="pcm_s16le",
        seed=8,
    ),
    "C": dict(
        starts=[0.3, 1.0137],
        fps=[25.0, 30.0],
        scene=CamcorderScene(duration_s=8.0, claps_s=(3.0,), clap_decay_s=0.012, flashes_s=(4.2,), seed=5),
        audio_rates=[48000, 48000],
        container="mkv",
        audio_codec="pcm_s16le",
        seed=9,
    ),
}


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    out = {}
    for name, c in CASES.items():
        c = dict(c)
        starts = c.pop("starts")
        out[name] = write_camcorder_videos(tmp_path_factory.mktemp(f"case{name}"), starts, **c)
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_offsets_from_audio_and_images(videos, case):
    paths, lags = videos[case]
    fps = CASES[case]["fps"]
    fps0 = fps if isinstance(fps, float) else fps[0]
    assert max(abs(v) for v in lags.values()) > 0.5  # offsets of many frames, not fractions only
    audio = sync.estimate_lags(paths, method="audio")
    image = sync.estimate_lags(paths, method="brightness")
    for name, true in lags.items():
        if name == "cam0":
            continue
        assert abs(audio[name].lag_s - true) * fps0 <= 0.1, (case, name, audio[name].lag_s, true)
        assert abs(image[name].lag_s - true) * fps0 <= 0.25, (case, name, image[name].lag_s, true)
        assert audio[name].lag_frames == pytest.approx(audio[name].lag_s * fps0)
        assert audio[name].peak_ratio >= sync.MIN_PEAK_RATIO


def test_auto_picks_audio_and_motion_signal(videos):
    paths, lags = videos["A"]
    auto = sync.estimate_lags(paths, method="auto")
    assert all(e.method == "audio" for n, e in auto.items() if n != "cam0")
    motion = sync.estimate_lags(paths, method="motion")
    for name, true in lags.items():
        assert abs(motion[name].lag_s - true) * 30.0 <= 0.25


def test_common_instants_nearest_and_linear():
    t_ref = np.arange(50) / 25.0
    t_b = np.arange(70) / 30.0
    lags = {"a": 0.0, "b": 0.3137}  # t_ref = t_b + lag
    m = sync.common_instants({"a": t_ref, "b": t_b}, lags, "a", mode="nearest")
    T = m.times_s
    assert T[0] >= 0.3137 - 0.5 / 30 and np.allclose(m.residual_s["a"], 0)
    used = t_b[m.index0["b"]] + 0.3137
    assert np.allclose(m.residual_s["b"], used - T) and np.abs(m.residual_s["b"]).max() <= 0.5 / 30 + 1e-12
    lin = sync.common_instants({"a": t_ref, "b": t_b}, lags, "a", mode="linear")
    tb = t_b + 0.3137
    interp = (1 - lin.weight1["b"]) * tb[lin.index0["b"]] + lin.weight1["b"] * tb[lin.index1["b"]]
    assert np.allclose(interp, lin.times_s, atol=1e-12)
    with pytest.raises(InputError, match="do not overlap"):
        sync.common_instants({"a": t_ref, "b": t_b}, {"a": 0.0, "b": 100.0}, "a")


def test_no_audio_no_clap_and_flat_images(tmp_path):
    silent, _ = write_camcorder_videos(
        tmp_path / "silent", [0.0, 0.4], audio=False, scene=CamcorderScene(duration_s=4.0, claps_s=(), flashes_s=(1.5,))
    )
    with pytest.raises(InputError, match=r"cam0.mkv: has no audio track.*image content"):
        sync.estimate_lags(silent, method="audio")
    assert all(e.method == "brightness" for e in sync.estimate_lags(silent, method="auto").values())
    noclap, _ = write_camcorder_videos(
        tmp_path / "noclap", [0.0, 0.4], scene=CamcorderScene(duration_s=4.0, claps_s=(), flashes_s=(1.5,), seed=3)
    )
    with pytest.raises(InputError, match="no clap found in the audio"):
        sync.estimate_lags(noclap, method="audio")
    flat, _ = write_camcorder_videos(
        tmp_path / "flat",
        [0.0, 0.4],
        audio=False,
        scene=CamcorderScene(duration_s=3.0, claps_s=(), flashes_s=(), light_drift=0.0, motion=False),
    )
    with pytest.raises(InputError, match="no unambiguous match"):
        sync.estimate_lags(flat, method="brightness")
    with pytest.raises(InputError, match="sync method"):
        sync.estimate_lags(flat, method="psychic")
