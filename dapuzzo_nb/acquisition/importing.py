"""Making a session from video files or image files (``dapuzzo import``; thesis 7.7.1, 8.1.1).

Every source is one camera:

- a **video file**: every decodable frame is kept (a damaged packet is skipped and counted, the
  frames around it stay), with its presentation time; frame k of the session is the k-th decoded
  frame. Interlaced video: ``fields="odd"`` / ``"even"`` keeps one field per frame (768×288 from
  768×576, see :mod:`.fields`), ``"both"`` keeps both as consecutive frames 2k (the field exposed
  first, ``field_order`` "tff": the even rows 0, 2, … first; "bff": the odd rows) and 2k + 1, half a
  frame period apart in time;
- a **folder** of image files, or a **glob pattern** (``'calib/left*.jpg'``): the frame number is
  the last run of digits in the file name (``left_0007.jpg`` → 7); every camera must have the same
  frame numbers. Image files are copied unchanged (no recompression) unless fields are asked for.

Videos of different lengths keep the frames they all have (a message names what was left out);
videos of different frame rates need synchronisation (``sync=...``): the frames are then resampled
to the reference's frame instants (:func:`.sync.common_instants`) and the residual offsets reported.
Timestamps go to ``timestamps.csv`` and the sources, lags and residuals to ``acquisition.json``
(docs/formats.md).
"""

from __future__ import annotations

import errno
import glob
import math
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

from .fields import split_fields
from .recorder import SidecarWriter, _write_bytes, encode_image
from .session import IMAGE_EXTENSIONS

FIELD_CHOICES = ("odd", "even", "both")
FIELD_ORDERS = ("tff", "bff")
_DIGITS = re.compile(r"(\d+)")
_WILDCARDS = re.compile(r"[*?\[]")


@dataclass(frozen=True)
class ImageSource:
    """Image files of one camera: name, the pattern or folder given, {frame number: path}."""

    name: str
    given: str
    files: dict


@dataclass(frozen=True)
class VideoSource:
    name: str
    given: str
    path: Path


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote: session, cameras, frames (session frame numbers), messages (what was left
    out or resampled), lags_s / residual_s per camera (synchronised imports), skipped damaged packets."""

    session: Path
    cameras: tuple
    frames: tuple
    kind: str
    messages: tuple = ()
    lags_s: dict = field(default_factory=dict)
    residual_s: dict = field(default_factory=dict)
    skipped_packets: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "session": str(self.session),
            "kind": self.kind,
            "cameras": list(self.cameras),
            "frames": len(self.frames),
            "first_frame": self.frames[0] if self.frames else None,
            "last_frame": self.frames[-1] if self.frames else None,
            "messages": list(self.messages),
            "lags_s": self.lags_s,
            "residual_s": self.residual_s,
            "skipped_packets": self.skipped_packets,
        }


# --- sources ---------------------------------------------------------------------------------------
def frame_number_of(path) -> int:
    """The frame number in a file name: its last run of digits (``cam2_000041.png`` → 41)."""
    runs = _DIGITS.findall(Path(path).stem)
    if not runs:
        raise InputError(f"image file {path}: its name has no frame number (digits), e.g. left_0001.jpg")
    return int(runs[-1])


def _default_name(given: str, kind: str) -> str:
    p = Path(given)
    if kind == "video":
        return p.stem
    if kind == "folder":
        return p.resolve().name
    stem = p.name
    m = _WILDCARDS.search(stem)
    prefix = stem[: m.start()] if m else p.stem
    prefix = prefix.rstrip("_-. ")
    return prefix or p.parent.resolve().name


def _is_video(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() not in IMAGE_EXTENSIONS


def resolve_sources(sources, names=None) -> list:
    """Sources (video files, image folders, glob patterns) → :class:`VideoSource` / :class:`ImageSource`."""
    sources = [str(s) for s in sources]
    if not sources:
        raise InputError("import: give at least one source (video file, image folder or quoted glob pattern)")
    out = []
    for s in sources:
        p = Path(s)
        if _is_video(p):
            out.append(("video", s, p))
        elif p.is_dir():
            files = sorted(
                f
                for f in p.iterdir()
                if f.is_file() and f.suffix.lower() in IMAGE_EXTENSIONS and not f.name.startswith(".")
            )
            if not files:
                raise InputError(f"import: folder {p} has no image files ({', '.join(IMAGE_EXTENSIONS)})")
            out.append(("folder", s, files))
        else:
            matches = sorted(Path(m) for m in glob.glob(s))
            if not matches:
                hint = " (quote the pattern so that the shell does not expand it)" if _WILDCARDS.search(s) else ""
                raise InputError(f"import: no file matches {s!r}{hint}")
            vids = [m for m in matches if _is_video(m)]
            imgs = [m for m in matches if m.is_file() and m.suffix.lower() in IMAGE_EXTENSIONS]
            if vids and not imgs and len(vids) == 1:
                out.append(("video", s, vids[0]))
            elif vids:
                raise InputError(
                    f"import: {s!r} matches {len(vids)} video files; give one video per camera (one source each)"
                )
            else:
                out.append(("glob", s, imgs))
    kinds = {k == "video" for k, _, _ in out}
    if len(kinds) > 1:
        raise InputError("import: give either video files or image files (folders / patterns), not both")
    if names is None:
        names = [_default_name(s, k) for k, s, _ in out]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup or any(not n for n in names):
            raise InputError(f"import: cannot name the cameras from the sources (got {names}); give --names a,b,…")
    else:
        names = [n.strip() for n in names]
        if len(names) != len(out):
            raise InputError(f"import: {len(names)} names (--names) for {len(out)} sources")
        if len(set(names)) != len(names):
            raise InputError(f"import: camera names must be unique, got {names}")
    for n in names:
        if not n or "/" in n or "\\" in n or n.startswith("."):
            raise InputError(f"import: invalid camera name {n!r} (it becomes a folder name)")
    # one image per camera (a stereo pair 'left.png right.png', Middlebury's 'im0.png im1.png'): one frame, the
    # number in the names where they all agree, else 0; an unnumbered image beside a sequence cannot be paired
    images = [what for k, _, what in out if k != "video"]
    single_frame = None
    if images and all(len(what) == 1 for what in images):
        numbers = {int(r[-1]) if (r := _DIGITS.findall(what[0].stem)) else None for what in images}
        single_frame = numbers.pop() if len(numbers) == 1 and None not in numbers else 0
    single = [k != "video" and single_frame is not None for k, _, _ in out]
    result = []
    for (kind, s, what), n, one in zip(out, names, single):
        if kind == "video":
            result.append(VideoSource(n, s, what))
        elif one:
            result.append(ImageSource(n, s, {single_frame: what[0]}))
        else:
            files: dict[int, Path] = {}
            for f in what:
                k = frame_number_of(f)
                if k in files:
                    raise InputError(f"import {s!r}: frame {k} given twice ({files[k].name}, {f.name})")
                files[k] = f
            result.append(ImageSource(n, s, dict(sorted(files.items()))))
    return result


def _check_target(session: Path, sources) -> None:
    for src in sources:
        target = (session / "images" / src.name).resolve()
        if target.is_dir() and any(f.suffix.lower() in IMAGE_EXTENSIONS for f in target.iterdir()):
            raise InputError(f"import: {target} already has images; import into a new session (or another camera name)")
        inputs = [src.path] if isinstance(src, VideoSource) else list(src.files.values())
        for p in inputs:
            rp = p.resolve()
            if rp.parent == target or rp == (session / "timestamps.csv").resolve():
                raise InputError(f"import: the output {target} would overwrite the input {p}")


def _store(path: Path, img: np.ndarray) -> None:
    """Write one image (PNG, atomically); a full disk or another OS error becomes one clear message."""
    try:
        _write_bytes(path, encode_image(img))
    except OSError as exc:
        n = sum(1 for f in path.parent.iterdir() if f.suffix == ".png" and not f.name.startswith("."))
        what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "cannot write"
        raise InputError(
            f"import: {what} writing {path} ({exc.strerror or exc}); the {n} frames of {path.parent.name!r} "
            f"written so far are kept in {path.parent}"
        ) from None


# --- units: frames or fields with their times -------------------------------------------------------
def _units(img: np.ndarray, t: float | None, period: float, fields, field_order):
    """The images (1 or 2) a frame gives with their times."""
    if fields is None:
        return [(img, t)]
    odd, even = split_fields(img)
    if fields == "odd":
        return [(odd, t)]
    if fields == "even":
        return [(even, t)]
    first, second = (even, odd) if field_order == "tff" else (odd, even)
    t2 = None if t is None or not math.isfinite(period) else t + 0.5 * period
    return [(first, t), (second, t2)]


def iter_video(path, *, grey: bool = True, counter: dict | None = None):
    """(time_s, image) of every decodable frame of a video (grey (h, w) or BGR (h, w, 3) uint8); damaged
    packets are skipped and counted in ``counter["skipped"]``."""
    import av

    from .sync import _open_av

    counter = counter if counter is not None else {}
    counter.setdefault("skipped", 0)
    with _open_av(path) as c:
        if not c.streams.video:
            raise InputError(f"video {path}: has no video track")
        st = c.streams.video[0]
        st.thread_type = "AUTO"
        fmt = "gray" if grey else "bgr24"
        demux = c.demux(st)
        while True:
            try:
                packet = next(demux)
            except StopIteration:
                break
            except av.error.FFmpegError:
                counter["skipped"] += 1
                break  # the container itself is damaged from here: keep what was decoded
            try:
                frames = packet.decode()
            except av.error.FFmpegError:
                counter["skipped"] += 1
                continue
            for fr in frames:
                yield (fr.time, fr.to_ndarray(format=fmt))


def video_meta(path) -> dict:
    """{"fps", "frames" (container estimate, −1 unknown), "size" (w, h), "audio": bool} of a video file."""
    from .sync import _open_av

    with _open_av(path) as c:
        if not c.streams.video:
            raise InputError(f"video {path}: has no video track")
        st = c.streams.video[0]
        rate = st.average_rate or st.guessed_rate or st.base_rate
        return {
            "fps": float(rate) if rate else float("nan"),
            "frames": int(st.frames) if st.frames else -1,
            "size": (int(st.codec_context.width), int(st.codec_context.height)),
            "audio": bool(c.streams.audio),
        }


# --- the import -----------------------------------------------------------------------------------
def import_sources(
    session_dir,
    sources,
    names=None,
    *,
    fields: str | None = None,
    field_order: str = "tff",
    grey: bool = True,
    sync: str | None = None,
    resample: str = "nearest",
    reference: int = 0,
    show_progress: bool = True,
) -> ImportSummary:
    """Import video files or image files into the session folder ``session_dir`` (see the module docstring).

    fields: None, "odd", "even" or "both"; sync: None, or a :data:`.sync.METHODS` name to synchronise
    videos (resample "nearest" or "linear" to the frame instants of ``sources[reference]``)."""
    if fields is not None and fields not in FIELD_CHOICES:
        raise InputError(f"import: fields must be one of {', '.join(FIELD_CHOICES)}, got {fields!r}")
    if field_order not in FIELD_ORDERS:
        raise InputError(f"import: field_order must be 'tff' or 'bff', got {field_order!r}")
    srcs = resolve_sources(sources, names)
    session = Path(session_dir)
    _check_target(session, srcs)
    if not 0 <= reference < len(srcs):
        raise InputError(f"import: reference index {reference} out of range (0..{len(srcs) - 1})")
    if isinstance(srcs[0], ImageSource):
        if sync:
            raise InputError("import: synchronisation needs video files (image files carry no time)")
        return _import_images(session, srcs, fields, field_order, grey, show_progress)
    return _import_videos(session, srcs, fields, field_order, grey, sync, resample, reference, show_progress)


def _import_images(session, srcs, fields, field_order, grey, show_progress) -> ImportSummary:
    from dapuzzo_nb.progress import progress

    frames = set(srcs[0].files)
    for s in srcs[1:]:
        if set(s.files) != frames:
            a, b = sorted(frames - set(s.files)), sorted(set(s.files) - frames)
            raise InputError(
                f"import: cameras {srcs[0].name!r} and {s.name!r} have different frames "
                f"({srcs[0].name} only: {a[:5]}{' …' if len(a) > 5 else ''}; {s.name} only: {b[:5]}"
                f"{' …' if len(b) > 5 else ''}); every camera needs the same frame numbers"
            )
    frames = sorted(frames)
    side = SidecarWriter(
        session,
        {
            "source": "import",
            "kind": "images",
            "fields": fields,
            "cameras": [{"name": s.name, "source": s.given, "files": len(s.files)} for s in srcs],
        },
    )
    bar = progress(total=len(frames) * len(srcs), desc="import", disable=not show_progress)
    written = []
    from .session import read_image

    for k in frames:
        rows = []
        for s in srcs:
            src = s.files[k]
            folder = session / "images" / s.name
            folder.mkdir(parents=True, exist_ok=True)
            if fields is None:
                ext = src.suffix.lower()
                dst = folder / f"{k:06d}{ext}"
                tmp = dst.with_name(f".{dst.name}.tmp")
                try:
                    shutil.copyfile(src, tmp)
                    tmp.replace(dst)
                except OSError as exc:
                    tmp.unlink(missing_ok=True)
                    raise InputError(
                        f"import: cannot copy {src} to {dst} ({exc.strerror or exc}); the frames "
                        f"copied so far are kept in {session / 'images'}"
                    ) from None
                nums = [k]
            else:
                img = read_image(src, grey=grey, dtype=None)
                if img.ndim == 3:
                    img = img[..., ::-1]  # RGB -> BGR for the encoder
                units = _units(img, None, float("nan"), fields, field_order)
                nums = [k] if len(units) == 1 else [2 * k, 2 * k + 1]
                for (u, _t), num in zip(units, nums):
                    _store(folder / f"{num:06d}.png", u)
            for num in nums:
                rows.append({"frame": num, "camera": s.name, "status": "imported"})
            bar.update(1)
        side.rows(rows)
        written += [r["frame"] for r in rows[: len(rows) // len(srcs)]]
    bar.close()
    side.close(status="complete", frames_written=len(written))
    return ImportSummary(session, tuple(s.name for s in srcs), tuple(sorted(set(written))), "images")


def _import_videos(session, srcs, fields, field_order, grey, sync, resample, reference, show_progress):
    from dapuzzo_nb.progress import progress

    from . import sync as S

    metas = {s.name: video_meta(s.path) for s in srcs}
    fps = {n: m["fps"] for n, m in metas.items()}
    rates = sorted({round(f, 3) for f in fps.values()})
    if len(rates) > 1 and not sync:
        listing = ", ".join(f"{n} {f:.3f} fps" for n, f in fps.items())
        raise InputError(
            f"import: the videos have different frame rates ({listing}); synchronise them (--sync audio|image) to "
            "resample every camera to the reference's frame instants, or import them into separate sessions"
        )
    messages: list[str] = []
    lags: dict = {}
    residual: dict = {}
    skipped = {s.name: 0 for s in srcs}
    run = {
        "source": "import",
        "kind": "video",
        "fields": fields,
        "field_order": field_order if fields == "both" else None,
        "cameras": [{"name": s.name, "source": str(s.path), **metas[s.name]} for s in srcs],
    }
    total = sum(max(m["frames"], 0) for m in metas.values()) * (2 if fields == "both" else 1)
    bar = progress(total=total or None, desc="import", disable=not show_progress)
    if not sync:
        side = SidecarWriter(session, run)
        counts = {}
        for s in srcs:
            counts[s.name] = _write_all_units(session, s, fields, field_order, grey, fps[s.name], side, bar, skipped)
        common = min(counts.values())
        for s in srcs:
            extra = counts[s.name] - common
            if extra > 0:
                for num in range(common, counts[s.name]):
                    (session / "images" / s.name / f"{num:06d}.png").unlink(missing_ok=True)
                messages.append(
                    f"{s.name}: {extra} frames after frame {common - 1:06d} were not imported (the shortest video has "
                    f"{common})"
                )
        bar.close()
        for s in srcs:
            if skipped[s.name]:
                messages.append(
                    f"{s.name}: {skipped[s.name]} damaged packets skipped (the frames around them are kept)"
                )
        side.close(status="complete", frames_written=common, messages=messages, skipped_packets=skipped)
        return ImportSummary(
            session,
            tuple(s.name for s in srcs),
            tuple(range(common)),
            "video",
            tuple(messages),
            skipped_packets=skipped,
        )
    # synchronised: lags, common instants, then one decoding pass per camera
    names = [s.name for s in srcs]
    est = S.estimate_lags([s.path for s in srcs], names, method=sync, reference=reference)
    lags = {n: e.lag_s for n, e in est.items()}
    times = {}
    for s in srcs:
        t, f = S.frame_times(s.path)
        period = 1.0 / f if f and math.isfinite(f) else float(np.median(np.diff(t)))
        if fields == "both":
            t = np.column_stack([t, t + 0.5 * period]).ravel()
        times[s.name] = t
    fmap = S.common_instants(times, lags, names[reference], mode=resample)
    for n in names:
        r = fmap.residual_s[n]
        residual[n] = {"mean": float(np.mean(r)), "max_abs": float(np.max(np.abs(r)))}
    run["sync"] = {
        "method": est[names[-1]].method if len(names) > 1 else sync,
        "reference": names[reference],
        "resample": resample,
        "lags_s": lags,
        "residual_s": residual,
        "peak_ratio": {n: e.peak_ratio for n, e in est.items()},
    }
    side = SidecarWriter(session, run)
    for s in srcs:
        _write_mapped(session, s, fmap, fields, field_order, grey, fps[s.name], side, bar, skipped)
    bar.close()
    m = len(fmap)
    messages.append(
        f"synchronised by {run['sync']['method']} to {names[reference]!r}: lags "
        + ", ".join(f"{n} {lags[n]:+.4f} s" for n in names)
        + f"; {m} common instants ({resample}); residual offsets "
        + ", ".join(f"{n} {residual[n]['max_abs'] * 1000:.1f} ms" for n in names)
    )
    side.close(status="complete", frames_written=m, messages=messages, skipped_packets=skipped)
    return ImportSummary(session, tuple(names), tuple(range(m)), "video", tuple(messages), lags, residual, skipped)


def _write_all_units(session, s: VideoSource, fields, field_order, grey, fps, side, bar, skipped) -> int:
    folder = session / "images" / s.name
    folder.mkdir(parents=True, exist_ok=True)
    period = 1.0 / fps if fps and math.isfinite(fps) else float("nan")
    counter = {"skipped": 0}
    num = 0
    for t, img in iter_video(s.path, grey=grey, counter=counter):
        rows = []
        for u, tu in _units(img, t, period, fields, field_order):
            _store(folder / f"{num:06d}.png", u)
            rows.append({"frame": num, "camera": s.name, "device_time_s": tu, "status": "imported"})
            num += 1
            bar.update(1)
        side.rows(rows)
    skipped[s.name] = counter["skipped"]
    if num == 0:
        raise InputError(f"video {s.path}: no frame could be decoded")
    return num


def _write_mapped(session, s: VideoSource, fmap, fields, field_order, grey, fps, side, bar, skipped) -> None:
    folder = session / "images" / s.name
    folder.mkdir(parents=True, exist_ok=True)
    period = 1.0 / fps if fps and math.isfinite(fps) else float("nan")
    i0, i1, w1 = fmap.index0[s.name], fmap.index1[s.name], fmap.weight1[s.name]
    counter = {"skipped": 0}
    cache: dict[int, tuple] = {}
    units = (
        u
        for t, img in iter_video(s.path, grey=grey, counter=counter)
        for u in _units(img, t, period, fields, field_order)
    )
    next_index = 0
    spread_of = _spreads(fmap)
    for j in range(len(fmap)):
        need = int(max(i0[j], i1[j]))
        while next_index <= need:
            try:
                cache[next_index] = next(units)
            except StopIteration:
                raise InputError(
                    f"video {s.path}: ended at frame {next_index} while frame {need} was needed (damaged video?); "
                    f"{j} frames written to {folder}"
                ) from None
            next_index += 1
        for k in [k for k in cache if k < min(i0[j], i1[j])]:
            del cache[k]
        a, ta = cache[int(i0[j])]
        if w1[j] > 0 and i1[j] != i0[j]:
            b, tb = cache[int(i1[j])]
            img = np.clip(np.rint((1 - w1[j]) * a.astype(np.float32) + w1[j] * b.astype(np.float32)), 0, 255)
            img = img.astype(np.uint8)
            t_used = (1 - w1[j]) * ta + w1[j] * tb
        else:
            img, t_used = a, ta
        _store(folder / f"{j:06d}.png", img)
        side.rows(
            [{"frame": j, "camera": s.name, "device_time_s": t_used, "spread_s": spread_of[j], "status": "imported"}]
        )
        bar.update(1)
    skipped[s.name] = counter["skipped"]


def _spreads(fmap) -> np.ndarray:
    """Per common instant: max − min of the cameras' residual times (the timing spread of the set)."""
    r = np.stack([fmap.residual_s[c] for c in fmap.residual_s])
    return r.max(axis=0) - r.min(axis=0)


__all__ = [
    "FIELD_CHOICES",
    "FIELD_ORDERS",
    "ImageSource",
    "ImportSummary",
    "VideoSource",
    "frame_number_of",
    "import_sources",
    "iter_video",
    "resolve_sources",
    "video_meta",
]
