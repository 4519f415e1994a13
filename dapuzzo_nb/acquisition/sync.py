"""Synchronisation of unsynchronised camcorders (thesis 7.7.1, 8.1.1: "multiple digital video camcorders
synchronized using a clapper", "aligning the audio signals"), to a fraction of a frame.

Convention: the **lag** of camera k to the reference camera is the time to add to camera k's clock to
read the reference clock, t_ref = t_k + lag_k (a camera that started recording 0.4 s after the
reference has lag +0.4 s). Clocks are the containers' presentation times (PyAV ``frame.time``), so
a file's audio and video share one clock.

- From sound (:func:`audio_lag`): each audio track becomes an onset envelope on one absolute time grid
  of ``envelope_step_s`` (1 ms): the mean power of the samples in every bin (exact time binning, so
  tracks of different sample rates share the grid), in dB relative to the track's median power, and
  its positive derivative (the onset strength: a clap is a jump of tens of dB within a millisecond).
  The lag is the peak of the cross-correlation of the two envelopes, refined to a fraction of a bin by
  a parabola through the peak and its neighbours.
- From images (:func:`image_lag`): a per-frame signal, the mean grey level ("brightness": a flash, a
  lamp, the light changing) or the mean absolute difference to the previous frame ("motion"), its
  first difference normalised robustly (median / MAD), cross-correlated on a fine common grid for the
  coarse lag, then refined to a fraction of a frame by maximising the correlation of the reference's
  samples with the other camera's signal interpolated by a cubic spline at the shifted instants.
- :func:`common_instants` resamples to common instants: for every reference frame time, the nearest
  frame of every other camera (``mode="nearest"``; the residual offset per frame is reported) or its
  two neighbours with linear weights (``mode="linear"``).

Failures are one clear message: a video without an audio track asked to sync by audio, no clap (the
strongest onset is not far above the track's background), no unambiguous correlation peak, signals
that do not overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

METHODS = ("audio", "brightness", "motion", "image", "auto")
#: documented defaults (dimensionless ratios or times; see docs/acquisition.md)
ENVELOPE_STEP_S = 0.001
ONSET_WINDOW_S = 0.01  # audio: the power before and after every instant is averaged over this window
MIN_ONSET_SNR = 12.0  # the strongest onset must exceed the median onset by this many robust σ (MAD · 1.4826)
MIN_PEAK_RATIO = 1.5  # correlation peak / the highest correlation outside the exclusion window
EXCLUSION_S = 0.05  # audio: half-width of the window around the peak excluded for the peak ratio
EXCLUSION_FRAMES = 3.0  # images: the same in frames of the reference


@dataclass(frozen=True)
class Signal:
    """A sampled signal: times_s (n,) on the source's clock, values (n,), kind, source file, rate."""

    times_s: np.ndarray
    values: np.ndarray
    kind: str
    source: str
    step_s: float
    signed: np.ndarray | None = None


@dataclass(frozen=True)
class LagEstimate:
    """lag_s: t_ref = t_other + lag_s; peak: correlation at the peak; peak_ratio: peak / best other peak;
    lag_frames: lag in frames of the reference video (NaN if unknown)."""

    reference: str
    other: str
    method: str
    lag_s: float
    peak: float
    peak_ratio: float
    lag_frames: float = float("nan")
    extra: dict = field(default_factory=dict)


# --- reading -----------------------------------------------------------------------------------------
def _open_av(path):
    import av

    path = Path(path)
    if not path.is_file():
        raise InputError(f"video file not found: {path}")
    try:
        return av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise InputError(f"video {path}: cannot be opened ({exc})") from None


def read_audio(path) -> tuple[np.ndarray, np.ndarray]:
    """(samples (n,) float64 mono, times_s (n,) on the container clock) of the first audio track."""
    import av

    path = Path(path)
    with _open_av(path) as c:
        if not c.streams.audio:
            raise InputError(
                f"video {path}: has no audio track, so it cannot be synchronised by sound; use the image "
                "content instead (method 'image', 'brightness' or 'motion')"
            )
        st = c.streams.audio[0]
        chunks, times = [], []
        try:
            for frame in c.decode(st):
                a = frame.to_ndarray()
                if a.dtype.kind == "i":
                    a = a.astype(np.float64) / float(np.iinfo(a.dtype).max)
                a = np.asarray(a, np.float64)
                if frame.format.is_planar:
                    mono = a.mean(axis=0)
                else:  # packed: (1, n·channels)
                    ch = max(1, len(frame.layout.channels))
                    mono = a.reshape(-1, ch).mean(axis=1)
                t0 = frame.time if frame.time is not None else (times[-1][-1] + 1 / frame.sample_rate if times else 0.0)
                chunks.append(mono)
                times.append(t0 + np.arange(len(mono)) / frame.sample_rate)
        except av.error.FFmpegError as exc:
            if not chunks:
                raise InputError(f"video {path}: the audio track cannot be decoded ({exc})") from None
    if not chunks or sum(len(x) for x in chunks) == 0:
        raise InputError(f"video {path}: the audio track is empty")
    return np.concatenate(chunks), np.concatenate(times)


def frame_times(path) -> tuple[np.ndarray, float]:
    """(presentation times (n,) [s] of every decodable video frame, nominal fps) of a video file."""
    return _video_pass(path, None)[:2]


def _video_pass(path, kind):
    import av

    path = Path(path)
    with _open_av(path) as c:
        if not c.streams.video:
            raise InputError(f"video {path}: has no video track")
        st = c.streams.video[0]
        rate = st.average_rate or st.guessed_rate or st.base_rate
        fps = float(rate) if rate else float("nan")
        times, values = [], []
        prev = None
        try:
            for frame in c.decode(st):
                t = frame.time
                if t is None:
                    t = (times[-1] + 1 / fps) if times else 0.0
                times.append(float(t))
                if kind is not None:
                    g = frame.to_ndarray(format="gray").astype(np.float32)
                    if kind == "brightness":
                        values.append(float(g.mean()))
                    else:
                        values.append(float(np.abs(g - prev).mean()) if prev is not None else float("nan"))
                        prev = g
        except av.error.FFmpegError:
            pass  # keep every frame decoded before the damage
    if not times:
        raise InputError(f"video {path}: no frame could be decoded")
    order = np.argsort(times, kind="stable")
    t = np.asarray(times)[order]
    v = np.asarray(values)[order] if values else np.zeros(0)
    return t, fps, v


def video_signal(path, kind: str = "brightness") -> Signal:
    """Per-frame image signal of a video: "brightness" (mean grey) or "motion" (mean |frame − previous|,
    at the midpoint of the two frames)."""
    if kind not in ("brightness", "motion"):
        raise InputError(f"video_signal: kind must be 'brightness' or 'motion', got {kind!r}")
    t, fps, v = _video_pass(path, kind)
    if kind == "motion":
        t, v = 0.5 * (t[1:] + t[:-1]), v[1:]
    if len(t) < 8:
        raise InputError(f"video {path}: {len(t)} frames are too few to synchronise by image content")
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1 / fps
    return Signal(t, v, kind, str(path), step)


def onset_envelope(
    samples, times_s, *, step_s: float = ENVELOPE_STEP_S, window_s: float = ONSET_WINDOW_S, source: str = ""
) -> Signal:
    """Onset strength on the absolute time grid k · step_s (see the module docstring).

    The samples are binned by time (mean power per bin of ``step_s``); at every bin boundary the
    strength is the level step 10 log10(P_after / P_before) [dB] between the mean power of the
    ``window_s`` after and before it (positive part). ``Signal.values`` is that positive part;
    ``extra`` statistics use the signed step (see :func:`onset_snr`)."""
    x = np.asarray(samples, np.float64)
    t = np.asarray(times_s, np.float64)
    if x.shape != t.shape or x.ndim != 1 or len(x) < 16:
        raise InputError(f"onset_envelope {source}: need matching 1-D samples and times (got {x.shape}, {t.shape})")
    b = np.floor(t / step_s).astype(np.int64)
    b0 = int(b.min())
    b -= b0
    n = int(b.max()) + 1
    cnt = np.bincount(b, minlength=n).astype(float)
    pw = np.bincount(b, weights=x * x, minlength=n)
    W = max(1, int(round(window_s / step_s)))
    if n < 2 * W + 2:
        raise InputError(f"audio {source}: {n * step_s:.3f} s of sound is too short for an onset envelope")
    cs_p = np.concatenate([[0.0], np.cumsum(pw)])
    cs_n = np.concatenate([[0.0], np.cumsum(cnt)])
    j = np.arange(W, n - W + 1)  # boundary before bin j: before = bins j-W..j-1, after = bins j..j+W-1
    before = (cs_p[j] - cs_p[j - W]) / np.maximum(cs_n[j] - cs_n[j - W], 1)
    after = (cs_p[j + W] - cs_p[j]) / np.maximum(cs_n[j + W] - cs_n[j], 1)
    med = float(np.median(pw[cnt > 0] / cnt[cnt > 0]))
    floor = 1e-6 * med if med > 0 else 1e-20  # digital silence stays finite
    step_db = 10 * np.log10((after + floor) / (before + floor))
    times = (b0 + j) * step_s  # the boundary instant
    return Signal(times, np.maximum(step_db, 0.0), "onset", source, step_s, step_db)


def onset_snr(env: Signal) -> float:
    """(max − median) / (1.4826 · MAD) of the signed level steps of an onset envelope: how many robust σ
    the strongest onset stands above the background."""
    v = env.signed if env.signed is not None else env.values
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med)))
    if mad <= 0:
        mad = float(np.std(v)) or 1e-12
    return (float(v.max()) - med) / mad


# --- correlation -----------------------------------------------------------------------------------
def _parabola(y_m, y_0, y_p) -> float:
    d = y_m - 2 * y_0 + y_p
    return 0.0 if d >= 0 else 0.5 * (y_m - y_p) / d


def _xcorr_peak(r: np.ndarray, o: np.ndarray, offset: float, step: float, max_lag_s: float | None, exclusion: int):
    """Cross-correlation c[m] = Σ r[j] o[j − m] of two sequences on one grid, lag(m) = offset + m · step
    restricted to |lag| <= max_lag_s; returns (refined m, peak, peak ratio)."""
    from scipy.signal import correlate, correlation_lags

    c = correlate(r, o, mode="full", method="fft")
    lags = correlation_lags(len(r), len(o), mode="full")
    if max_lag_s is not None:
        keep = np.abs(offset + lags * step) <= max_lag_s
        c, lags = c[keep], lags[keep]
    if not len(c):
        raise InputError("synchronisation: the signals do not overlap within the allowed lag")
    k = int(np.argmax(c))
    frac = _parabola(c[k - 1], c[k], c[k + 1]) if 0 < k < len(c) - 1 else 0.0
    outside = np.abs(lags - lags[k]) > exclusion
    second = float(c[outside].max()) if outside.any() else 0.0
    peak = float(c[k])
    ratio = peak / second if second > 0 else float("inf")
    return lags[k] + frac, peak, ratio


def audio_lag(
    reference,
    other,
    *,
    step_s: float = ENVELOPE_STEP_S,
    max_lag_s: float | None = None,
    min_onset_snr: float = MIN_ONSET_SNR,
    min_peak_ratio: float = MIN_PEAK_RATIO,
    exclusion_s: float = EXCLUSION_S,
) -> LagEstimate:
    """Lag of video ``other`` to video ``reference`` from their audio tracks (a clap), see the module docstring."""
    envs = []
    for path in (reference, other):
        x, t = read_audio(path)
        env = onset_envelope(x, t, step_s=step_s, source=str(path))
        snr = onset_snr(env)
        if snr < min_onset_snr:
            raise InputError(
                f"video {path}: no clap found in the audio (the strongest onset stands {snr:.1f} robust σ above the "
                f"background, {min_onset_snr:g} needed); clap once, sharply, where every camcorder hears it, or "
                "synchronise by image content"
            )
        envs.append((env, snr))
    (er, snr_r), (eo, snr_o) = envs
    # both envelopes live on the grid k · step_s: lag = (m + first bin of ref − first bin of other) · step
    k_r = int(round(er.times_s[0] / step_s))
    k_o = int(round(eo.times_s[0] / step_s))
    m, peak, ratio = _xcorr_peak(
        er.values - er.values.mean(),
        eo.values - eo.values.mean(),
        (k_r - k_o) * step_s,
        step_s,
        max_lag_s,
        int(round(exclusion_s / step_s)),
    )
    lag = (m + k_r - k_o) * step_s
    if ratio < min_peak_ratio:
        raise InputError(
            f"audio sync {Path(other).name} to {Path(reference).name}: no unambiguous clap match (correlation peak "
            f"only {ratio:.2f} times the next best, {min_peak_ratio:g} needed): several similar claps? clap once"
        )
    return LagEstimate(
        str(reference), str(other), "audio", float(lag), peak, float(ratio), extra={"onset_snr": (snr_r, snr_o)}
    )


def _robust_derivative(sig: Signal) -> tuple[np.ndarray, np.ndarray]:
    """Brightness: its first difference (offsets and gains of the cameras drop out); motion: itself
    (already a difference of frames). Both normalised by median and MAD."""
    t, v = sig.times_s, sig.values
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if sig.kind == "motion":
        d, tm = v, t
    else:
        d = np.diff(v)
        tm = 0.5 * (t[1:] + t[:-1])
    med = float(np.median(d))
    mad = 1.4826 * float(np.median(np.abs(d - med)))
    scale = mad if mad > 0 else (float(np.std(d)) or 1.0)
    return tm, (d - med) / scale


def signal_lag(
    ref: Signal,
    other: Signal,
    *,
    max_lag_s: float | None = None,
    min_peak_ratio: float = MIN_PEAK_RATIO,
    exclusion_frames: float = EXCLUSION_FRAMES,
) -> LagEstimate:
    """Lag between two per-frame image signals (t_ref = t_other + lag), to a fraction of a frame."""
    from scipy.interpolate import CubicSpline
    from scipy.optimize import minimize_scalar

    tr, dr = _robust_derivative(ref)
    to, do = _robust_derivative(other)
    if len(tr) < 6 or len(to) < 6:
        raise InputError(f"image sync: too few frames ({len(tr) + 1}, {len(to) + 1})")
    frame = min(ref.step_s, other.step_s)
    h = frame / 8.0
    gr = np.arange(tr[0], tr[-1], h)
    go = np.arange(to[0], to[-1], h)
    r = np.interp(gr, tr, dr)
    o = np.interp(go, to, do)
    m, peak, ratio = _xcorr_peak(
        r - r.mean(), o - o.mean(), gr[0] - go[0], h, max_lag_s, int(round(exclusion_frames * ref.step_s / h))
    )
    coarse = gr[0] - go[0] + m * h
    if ratio < min_peak_ratio:
        raise InputError(
            f"image sync {Path(other.source).name} to {Path(ref.source).name}: the {ref.kind} signals give no "
            f"unambiguous match (peak {ratio:.2f} times the next best, {min_peak_ratio:g} needed); the scene must "
            "change (light, flash, motion) in a way every camera sees"
        )
    spline = CubicSpline(to, do, extrapolate=False)

    def neg_corr(lag):
        x = spline(tr - lag)
        ok = np.isfinite(x)
        if ok.sum() < 6:
            return 1.0
        a, b = dr[ok] - dr[ok].mean(), x[ok] - x[ok].mean()
        den = math.sqrt(float(a @ a) * float(b @ b))
        return -float(a @ b) / den if den > 0 else 1.0

    res = minimize_scalar(
        neg_corr, bounds=(coarse - 2 * h, coarse + 2 * h), method="bounded", options={"xatol": frame * 1e-4}
    )
    lag = float(res.x)
    if max_lag_s is not None and abs(lag) > max_lag_s:
        raise InputError(f"image sync {Path(other.source).name}: the best lag {lag:+.3f} s exceeds {max_lag_s} s")
    return LagEstimate(ref.source, other.source, ref.kind, lag, -float(res.fun), float(ratio))


def image_lag(reference, other, kind: str = "brightness", **kw) -> LagEstimate:
    """Lag of video ``other`` to ``reference`` from their image content ("brightness" or "motion")."""
    return signal_lag(video_signal(reference, kind), video_signal(other, kind), **kw)


def has_audio(path) -> bool:
    with _open_av(path) as c:
        return bool(c.streams.audio)


def estimate_lags(videos, names=None, *, method: str = "auto", reference: int = 0, **kw) -> dict:
    """{name: LagEstimate} of every video to ``videos[reference]`` (the reference gets lag 0).

    method: "audio", "brightness", "motion", "image" (= brightness) or "auto" (audio when every video
    has a sound track, else brightness)."""
    if method not in METHODS:
        raise InputError(f"sync method must be one of {', '.join(METHODS)}, got {method!r}")
    videos = [Path(v) for v in videos]
    names = list(names) if names is not None else [v.stem for v in videos]
    if len(names) != len(videos):
        raise InputError(f"{len(names)} names for {len(videos)} videos")
    if method == "auto":
        method = "audio" if all(has_audio(v) for v in videos) else "brightness"
    if method == "image":
        method = "brightness"
    ref = videos[reference]
    fps_ref = frame_times(ref)[1]
    out = {}
    sig_ref = video_signal(ref, method) if method != "audio" else None
    for k, (v, n) in enumerate(zip(videos, names)):
        if k == reference:
            out[n] = LagEstimate(str(ref), str(v), method, 0.0, float("nan"), float("inf"), 0.0)
            continue
        est = audio_lag(ref, v, **kw) if method == "audio" else signal_lag(sig_ref, video_signal(v, method), **kw)
        out[n] = LagEstimate(
            est.reference, est.other, est.method, est.lag_s, est.peak, est.peak_ratio, est.lag_s * fps_ref, est.extra
        )
    return out


# --- common instants ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameMap:
    """Session frames at common instants. times_s (m,): the instants on the reference clock; for every
    camera: index0 (m,) int, index1 (m,) int, weight1 (m,) (image = (1 − w) frame index0 + w frame index1;
    w = 0 in "nearest" mode) and residual_s (m,) (time of the used frame minus the instant, in the
    reference clock; 0 where interpolated)."""

    reference: str
    mode: str
    times_s: np.ndarray
    index0: dict
    index1: dict
    weight1: dict
    residual_s: dict

    def __len__(self) -> int:
        return len(self.times_s)


def common_instants(frame_times_s: dict, lags_s: dict, reference: str, *, mode: str = "nearest") -> FrameMap:
    """Map the reference's frame times to every camera's frames (see :class:`FrameMap`).

    frame_times_s: {camera: (n,) presentation times on its own clock}; lags_s: {camera: lag} (t_ref =
    t_k + lag_k). Only instants that every camera covers are kept (nearest: within half a frame of its
    first and last frame; linear: between them)."""
    if mode not in ("nearest", "linear"):
        raise InputError(f"resampling mode must be 'nearest' or 'linear', got {mode!r}")
    if reference not in frame_times_s:
        raise InputError(f"common_instants: reference {reference!r} not among {list(frame_times_s)}")
    missing = [c for c in frame_times_s if c not in lags_s]
    if missing:
        raise InputError(f"common_instants: no lag for cameras {missing}")
    T = np.asarray(frame_times_s[reference], float) + float(lags_s[reference])
    keep = np.ones(len(T), bool)
    for c, t in frame_times_s.items():
        t = np.asarray(t, float) + float(lags_s[c])  # on the reference clock
        half = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        lo, hi = (t[0] - half, t[-1] + half) if mode == "nearest" else (t[0], t[-1])
        keep &= (T >= lo - 1e-9) & (T <= hi + 1e-9)
    T = T[keep]
    if not len(T):
        raise InputError("common_instants: the videos do not overlap in time once synchronised")
    i0, i1, w1, res = {}, {}, {}, {}
    for c, t in frame_times_s.items():
        t = np.asarray(t, float) + float(lags_s[c])
        j = np.clip(np.searchsorted(t, T), 1, max(1, len(t) - 1))
        if len(t) == 1:
            a = b = np.zeros(len(T), int)
        else:
            a, b = j - 1, j
        if mode == "nearest":
            near = np.where(np.abs(t[a] - T) <= np.abs(t[b] - T), a, b)
            i0[c], i1[c] = near, near
            w1[c] = np.zeros(len(T))
            res[c] = t[near] - T
        else:
            span = np.where(t[b] > t[a], t[b] - t[a], 1.0)
            w = np.clip((T - t[a]) / span, 0.0, 1.0)
            i0[c], i1[c], w1[c] = a, b, w
            res[c] = np.zeros(len(T))
    return FrameMap(reference, mode, T, i0, i1, w1, res)


__all__ = [
    "METHODS",
    "FrameMap",
    "LagEstimate",
    "Signal",
    "audio_lag",
    "common_instants",
    "estimate_lags",
    "frame_times",
    "has_audio",
    "image_lag",
    "onset_envelope",
    "onset_snr",
    "read_audio",
    "signal_lag",
    "video_signal",
]
