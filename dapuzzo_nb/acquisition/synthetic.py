"""Synthetic camcorder videos with known time offsets, for the camcorder synchronisation (:mod:`.sync`).

One scene in world time T is filmed by several unsynchronised "camcorders": camera k starts recording
at ``starts_s[k]``, so its own clock reads t_k = T − start_k, and its offset to the reference
(camera 0) is ``lag_k = start_k − start_0`` (t_ref = t_k + lag_k, the convention of :mod:`.sync`).

- Images (``size``, grey, written as H.264 or FFV1): a fixed random texture lit by a light that drifts
  smoothly (a sum of slow random sinusoids), switched brighter for ``flashes`` (a lamp switched on
  for ``flash_duration_s``), and a bright disc moving on a smooth random path (the motion signal).
  Every frame integrates the scene over its exposure window [t, t + exposure] (``subsamples``
  instants), as a camera with a shutter does; each camera has its own gain, offset, noise and view
  (a shifted crop of the texture).
- Audio (PCM 16 bit or AAC): ``claps`` (noise bursts with a 0.5 ms attack and an exponential decay of
  ``clap_decay_s``) over a continuous background (noise and a few slowly modulated tones, so that the
  track is not silent between the claps); each camera has its own microphone gain, low-pass, noise
  and sample rate.

:func:`write_camcorder_videos` returns the file paths and the true lags, so tests can compare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError


@dataclass(frozen=True)
class CamcorderScene:
    """The filmed world (times in world seconds). claps_s / flashes_s: event times; seed: textures, paths, noise."""

    duration_s: float = 8.0
    claps_s: tuple = (2.0,)
    clap_decay_s: float = 0.01
    flashes_s: tuple = (3.0,)
    flash_duration_s: float = 0.3
    flash_gain: float = 0.6
    light_drift: float = 0.25
    motion: bool = True
    background_db: float = -40.0
    seed: int = 0

    def light(self, T: np.ndarray) -> np.ndarray:
        """Illumination factor at world times T (1 ± drift, + flash_gain during a flash)."""
        rng = np.random.default_rng([self.seed, 1])
        f = rng.uniform(0.15, 1.2, 5)
        ph = rng.uniform(0, 2 * np.pi, 5)
        a = rng.uniform(0.5, 1.0, 5)
        a = self.light_drift * a / a.sum()
        L = 1.0 + np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * T[None] + ph[:, None]), axis=0)
        for tf in self.flashes_s:
            L = L + self.flash_gain * ((T >= tf) & (T < tf + self.flash_duration_s))
        return L

    def disc(self, T: np.ndarray, size) -> np.ndarray:
        """Disc centre (n, 2) [px of a (w, h) frame] at world times T."""
        w, h = size
        rng = np.random.default_rng([self.seed, 2])
        out = []
        for extent in (w, h):
            f = rng.uniform(0.2, 1.0, 3)
            ph = rng.uniform(0, 2 * np.pi, 3)
            a = rng.uniform(0.5, 1.0, 3)
            a = 0.3 * extent * a / a.sum()
            out.append(extent / 2 + np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * T[None] + ph[:, None]), axis=0))
        return np.stack(out, axis=1)

    def audio(self, T: np.ndarray, rng) -> np.ndarray:
        """The sound pressure at world times T (claps + background), before each microphone."""
        x = np.zeros_like(T)
        crng = np.random.default_rng([self.seed, 3])
        for tc in self.claps_s:
            dt = T - tc
            on = (dt >= 0) & (dt < 12 * self.clap_decay_s)
            env = np.minimum(dt[on] / 0.0005, 1.0) * np.exp(-dt[on] / self.clap_decay_s)
            x[on] += env * crng.normal(0.0, 0.3, on.sum())
        bg = 10 ** (self.background_db / 20)
        brng = np.random.default_rng([self.seed, 4])
        for _ in range(3):  # tones with a slow amplitude modulation (voices, hum)
            f0, fm, ph = brng.uniform(150, 900), brng.uniform(0.2, 1.5), brng.uniform(0, 2 * np.pi)
            x += bg * (0.5 + 0.5 * np.sin(2 * np.pi * fm * T + ph)) * np.sin(2 * np.pi * f0 * T)
        return x + bg * rng.normal(0.0, 0.5, T.shape)


def _texture(size, seed):
    import cv2

    w, h = size
    rng = np.random.default_rng([seed, 5])
    t = cv2.GaussianBlur(rng.uniform(0, 1, (h + 40, w + 40)), (0, 0), 1.5)
    return (t - t.min()) / (t.max() - t.min())


def render_frames(
    scene: CamcorderScene,
    start_s: float,
    fps: float,
    n_frames: int,
    *,
    size=(96, 72),
    exposure_s: float | None = None,
    subsamples: int = 12,
    view_px=(0, 0),
    gain: float = 1.0,
    offset: float = 20.0,
    noise_grey: float = 1.5,
    seed: int = 0,
) -> np.ndarray:
    """(n, h, w) uint8 frames of one camera; frame i integrates world times [start + i/fps, + exposure]."""
    w, h = size
    exposure_s = 0.5 / fps if exposure_s is None else float(exposure_s)
    tex = _texture(size, scene.seed)
    dx, dy = int(view_px[0]) + 20, int(view_px[1]) + 20
    tex = tex[dy : dy + h, dx : dx + w]
    yy, xx = np.mgrid[0:h, 0:w]
    rng = np.random.default_rng([seed, 6])
    out = np.empty((n_frames, h, w), np.uint8)
    sub = (np.arange(subsamples) + 0.5) / subsamples * exposure_s
    r = 0.12 * min(w, h)
    for i in range(n_frames):
        T = start_s + i / fps + sub
        L = scene.light(T)
        img = np.zeros((h, w))
        for j in range(subsamples):
            frame = 0.6 * tex
            if scene.motion:
                cx, cy = scene.disc(T[j : j + 1], size)[0]
                frame = frame + 0.8 * np.clip(r + 0.5 - np.hypot(xx - cx, yy - cy), 0.0, 1.0)
            img += L[j] * frame
        img = offset + gain * 120.0 * img / subsamples + rng.normal(0.0, noise_grey, (h, w))
        out[i] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return out


def render_audio(
    scene: CamcorderScene,
    start_s: float,
    n_samples: int,
    rate_hz: int,
    *,
    gain: float = 1.0,
    lowpass_hz: float = 6000.0,
    seed: int = 0,
) -> np.ndarray:
    """(n,) float32 in [−1, 1]: the microphone signal of a camera from world time ``start_s``."""
    from scipy.signal import butter, sosfilt

    T = start_s + np.arange(n_samples) / rate_hz
    rng = np.random.default_rng([seed, 7])
    x = scene.audio(T, rng)
    sos = butter(2, min(lowpass_hz, 0.45 * rate_hz), fs=rate_hz, output="sos")
    x = sosfilt(sos, x) * gain
    x = x + 10 ** ((scene.background_db - 6) / 20) * rng.normal(0.0, 0.5, n_samples)  # the camera's own hiss
    return np.clip(x, -1.0, 1.0).astype(np.float32)


def write_video(
    path,
    frames: np.ndarray,
    fps: float,
    *,
    audio=None,
    audio_rate: int = 48000,
    codec: str = "libx264",
    audio_codec: str = "pcm_s16le",
) -> Path:
    """Write grey frames (n, h, w) uint8 (+ mono audio (m,) float32) with PyAV; returns the path."""
    from fractions import Fraction

    import av

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n, h, w = frames.shape
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w") as out:
        vs = out.add_stream(codec, rate=rate)
        vs.width, vs.height = w, h
        if codec == "libx264":
            vs.pix_fmt = "yuv420p"
            vs.options = {"crf": "16", "preset": "veryfast"}
        elif codec == "ffv1":
            vs.pix_fmt = "gray"
        else:
            vs.pix_fmt = "yuv420p"
        ast = None
        if audio is not None:
            ast = out.add_stream(audio_codec, rate=int(audio_rate), layout="mono")
        for i in range(n):
            fr = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[i]), format="gray")
            fr.pts = i
            fr.time_base = 1 / rate
            for pkt in vs.encode(fr):
                out.mux(pkt)
        for pkt in vs.encode():
            out.mux(pkt)
        if ast is not None:
            fmt = "s16" if audio_codec == "pcm_s16le" else "fltp"
            chunk = 1024
            for k in range(0, len(audio), chunk):
                a = audio[k : k + chunk]
                if fmt == "s16":
                    arr = np.clip(np.rint(a * 32767), -32768, 32767).astype(np.int16)[None]
                else:
                    arr = a.astype(np.float32)[None]
                af = av.AudioFrame.from_ndarray(arr, format=fmt, layout="mono")
                af.sample_rate = int(audio_rate)
                af.pts = k
                af.time_base = Fraction(1, int(audio_rate))
                for pkt in ast.encode(af):
                    out.mux(pkt)
            for pkt in ast.encode():
                out.mux(pkt)
    return path


def write_camcorder_videos(
    folder,
    starts_s,
    *,
    fps=25.0,
    scene: CamcorderScene | None = None,
    durations_s=None,
    size=(96, 72),
    audio: bool = True,
    audio_rates=48000,
    container: str = "mkv",
    codec: str = "libx264",
    audio_codec: str = "pcm_s16le",
    seed: int = 0,
    names=None,
) -> tuple[list[Path], dict]:
    """Film ``scene`` with one camcorder per start time; returns (paths, {name: true lag [s] to camera 0}).

    fps, durations_s, audio_rates: one value or one per camera (different frame rates and lengths
    are allowed). Camera k's view, gain, noise and microphone differ (seeded by ``seed`` and k).
    """
    scene = scene or CamcorderScene()
    starts = [float(s) for s in starts_s]
    n = len(starts)
    if n < 1:
        raise InputError("write_camcorder_videos: give at least one start time")

    def per_cam(v, what):
        v = list(v) if isinstance(v, (list, tuple)) else [v] * n
        if len(v) != n:
            raise InputError(f"write_camcorder_videos: {len(v)} values of {what} for {n} cameras")
        return v

    fps_l = per_cam(fps, "fps")
    rates = per_cam(audio_rates, "audio_rates")
    durs = per_cam(durations_s if durations_s is not None else [None] * n, "durations_s")
    names = list(names) if names is not None else [f"cam{k}" for k in range(n)]
    folder = Path(folder)
    paths, lags = [], {}
    rng = np.random.default_rng([seed, 8])
    for k in range(n):
        dur = durs[k] if durs[k] is not None else scene.duration_s - max(starts) + min(starts) - 0.2
        if dur <= 0:
            raise InputError(f"write_camcorder_videos: camera {k} has no time to film (duration {dur:.2f} s)")
        nf = int(math.floor(dur * fps_l[k]))
        frames = render_frames(
            scene,
            starts[k],
            fps_l[k],
            nf,
            size=size,
            view_px=tuple(rng.integers(-8, 9, 2)),
            gain=float(rng.uniform(0.8, 1.2)),
            offset=float(rng.uniform(10, 30)),
            seed=seed * 100 + k,
        )
        snd = None
        if audio:
            snd = render_audio(
                scene,
                starts[k],
                int(round(nf / fps_l[k] * rates[k])),
                int(rates[k]),
                gain=float(rng.uniform(0.5, 1.5)),
                lowpass_hz=float(rng.uniform(3000, 9000)),
                seed=seed * 100 + k,
            )
        paths.append(
            write_video(
                folder / f"{names[k]}.{container}",
                frames,
                fps_l[k],
                audio=snd,
                audio_rate=int(rates[k]),
                codec=codec,
                audio_codec=audio_codec,
            )
        )
        lags[names[k]] = starts[k] - starts[0]
    return paths, lags


__all__ = ["CamcorderScene", "render_audio", "render_frames", "write_camcorder_videos", "write_video"]
