"""Recording multi-image sets straight into a session folder, with a bounded writer queue (appendix B).

:func:`record_sequence` grabs sets from a :class:`~.grab.MultiCamera` and hands them to a
:class:`SessionRecorder`, whose writer thread stores ``images/<camera>/<frame:06d>.png`` while the
next sets are grabbed. The queue between them holds at most ``queue_size`` sets: when the disk is
slower than the cameras a set that finds the queue full is **dropped** (counted, and listed in
``timestamps.csv`` with status ``dropped_queue``) instead of growing memory. Frame numbers count the
grabbed sets, so a dropped set leaves a visible gap in the frame numbers.

The sidecar files (docs/formats.md, "acquisition sidecar"):

- ``acquisition.json``: one entry per recording run (source, cameras with backend and requested /
  read-back settings, queue size, counters, spread statistics, status and message), rewritten
  atomically when a run starts and ends;
- ``timestamps.csv``: one row per camera and set, appended (and flushed) as the sets are written, so
  a crash loses nothing already on disk: ``frame, camera, host_time_s, device_time_s, device_frame,
  dropped_before, spread_s, device_spread_s, status``.

A camera that stops delivering, or a full disk, ends the recording with one clear message; the sets
written so far stay, and a set that could not be written completely is removed (every camera of a
session must have the same frames).
"""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import queue
import threading
import time
import warnings
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError

from .grab import CameraError, FrameSet, MultiCamera, backend_name

SIDECAR_JSON = "acquisition.json"
TIMESTAMPS_CSV = "timestamps.csv"
TIMESTAMP_COLUMNS = (
    "frame",
    "camera",
    "host_time_s",
    "device_time_s",
    "device_frame",
    "dropped_before",
    "spread_s",
    "device_spread_s",
    "status",
)
#: status values of timestamps.csv rows
ROW_STATUS = ("written", "dropped_queue", "incomplete", "missing", "write_failed", "imported")
FORMAT = "dapuzzo-acquisition/1"


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording run did. frames: frame numbers written; spread_s / device_spread_s: (n,) [s]
    per written set; status: "complete", "stopped" (a camera stopped or the disk failed) or "interrupted"."""

    session: Path
    frames: tuple
    sets_grabbed: int
    sets_dropped_queue: int
    sets_incomplete: int
    frames_dropped_camera: dict
    spread_s: np.ndarray
    device_spread_s: np.ndarray
    status: str
    message: str = ""
    elapsed_s: float = float("nan")
    extra: dict = field(default_factory=dict)

    @property
    def frame_rate_hz(self) -> float:
        """Grabbed sets per second over the run."""
        return self.sets_grabbed / self.elapsed_s if self.elapsed_s > 0 else float("nan")

    def to_json(self) -> dict:
        def stats(a):
            a = np.asarray(a, float)
            a = a[np.isfinite(a)]
            if not len(a):
                return None
            return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}

        return {
            "frames_written": len(self.frames),
            "first_frame": int(self.frames[0]) if self.frames else None,
            "last_frame": int(self.frames[-1]) if self.frames else None,
            "sets_grabbed": self.sets_grabbed,
            "sets_dropped_queue": self.sets_dropped_queue,
            "sets_incomplete": self.sets_incomplete,
            "frames_dropped_camera": dict(self.frames_dropped_camera),
            "spread_s": stats(self.spread_s),
            "device_spread_s": stats(self.device_spread_s),
            "elapsed_s": self.elapsed_s,
            "status": self.status,
            "message": self.message,
        }


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    if isinstance(v, np.integer):
        return str(int(v))
    return str(v)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def read_sidecar(session_dir) -> dict:
    """The parsed ``acquisition.json`` of a session ({} when absent)."""
    p = Path(session_dir) / SIDECAR_JSON
    if not p.exists():
        return {}
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: unreadable acquisition sidecar ({exc})") from None


def read_timestamps(session_dir):
    """``timestamps.csv`` as a pandas DataFrame sorted by frame and camera (empty frame when absent)."""
    import pandas as pd

    p = Path(session_dir) / TIMESTAMPS_CSV
    if not p.exists():
        return pd.DataFrame(columns=list(TIMESTAMP_COLUMNS))
    df = pd.read_csv(p)
    missing = [c for c in ("frame", "camera", "status") if c not in df.columns]
    if missing:
        raise InputError(f"{p}: columns {missing} missing (expected {', '.join(TIMESTAMP_COLUMNS)})")
    return df.sort_values(["frame", "camera"], kind="stable").reset_index(drop=True)


class SidecarWriter:
    """Appends rows to ``timestamps.csv`` (thread-safe, flushed per row) and keeps ``acquisition.json``."""

    def __init__(self, session_dir, run: dict):
        self.root = Path(session_dir)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        path = self.root / TIMESTAMPS_CSV
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with path.open(encoding="utf-8") as f:
                header = f.readline().strip().split(",")
            if tuple(header) != TIMESTAMP_COLUMNS:
                raise InputError(f"{path}: existing file has columns {header}, expected {', '.join(TIMESTAMP_COLUMNS)}")
        self._file = path.open("a", encoding="utf-8", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(TIMESTAMP_COLUMNS)
            self._file.flush()
        side = read_sidecar(self.root)
        if side and side.get("format") != FORMAT:
            raise InputError(f"{self.root / SIDECAR_JSON}: format {side.get('format')!r}, expected {FORMAT!r}")
        self.doc = side or {"format": FORMAT, "runs": []}
        self.run = dict(run)
        self.run.setdefault("started_utc", datetime.now(UTC).isoformat(timespec="seconds"))
        self.run.setdefault("status", "running")
        self.doc["runs"].append(self.run)
        self.save()

    def rows(self, rows) -> None:
        with self._lock:
            for r in rows:
                self._csv.writerow([_fmt(r.get(c)) for c in TIMESTAMP_COLUMNS])
            self._file.flush()

    def save(self) -> None:
        with self._lock:
            _atomic_write_text(self.root / SIDECAR_JSON, json.dumps(self.doc, indent=1, default=_json_default) + "\n")

    def close(self, **final) -> None:
        self.run.update(final)
        self.run["ended_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
        self.save()
        with self._lock:
            self._file.close()


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def next_free_frame(session_dir, camera_names) -> int:
    """1 + the largest frame number already in ``images/<camera>/`` of any camera (0 for a new session)."""
    last = -1
    for n in camera_names:
        d = Path(session_dir) / "images" / n
        if d.is_dir():
            for f in d.iterdir():
                if f.stem.isdigit():
                    last = max(last, int(f.stem))
    return last + 1


def _write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it (the only place that touches the disk)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def encode_image(img: np.ndarray, ext: str = ".png") -> bytes:
    """PNG (or another OpenCV format) bytes of a grey (h, w) or BGR (h, w, 3) uint8/uint16 image."""
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(img))
    if not ok:
        raise InputError(f"could not encode an image of shape {img.shape} {img.dtype} as {ext}")
    return buf.tobytes()


class SessionRecorder:
    """Writer thread + bounded queue for multi-image sets into ``session_dir`` (see the module docstring).

    camera_names: the image folders; queue_size: sets held at most in memory; first_frame: frame number
    of the first submitted set (default: after the frames already there); run: extra metadata for
    ``acquisition.json`` (cameras, settings, …).
    """

    def __init__(
        self, session_dir, camera_names, *, queue_size: int = 8, first_frame: int | None = None, run: dict | None = None
    ):
        if int(queue_size) != queue_size or queue_size < 1:
            raise InputError(f"queue_size must be an integer >= 1, got {queue_size!r}")
        self.root = Path(session_dir)
        self.names = list(camera_names)
        for n in self.names:
            (self.root / "images" / n).mkdir(parents=True, exist_ok=True)
        self.first_frame = next_free_frame(self.root, self.names) if first_frame is None else int(first_frame)
        self.queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self.queue_size = int(queue_size)
        self.sidecar = SidecarWriter(
            self.root, {"queue_size": self.queue_size, "first_frame": self.first_frame, **(run or {})}
        )
        self.frames: list[int] = []
        self.spreads: list[float] = []
        self.device_spreads: list[float] = []
        self.sets_grabbed = 0
        self.sets_dropped_queue = 0
        self.sets_incomplete = 0
        self.frames_dropped_camera = {n: 0 for n in self.names}
        self.error: str | None = None
        self._first_index: int | None = None
        self._stop = object()
        self._t_start = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="session-writer", daemon=True)
        self._thread.start()

    def frame_number(self, fs: FrameSet) -> int:
        if self._first_index is None:
            self._first_index = fs.index
        return self.first_frame + fs.index - self._first_index

    def _rows(self, frame: int, fs: FrameSet, status_of) -> list[dict]:
        return [
            {
                "frame": frame,
                "camera": n,
                "host_time_s": fs.host_time_s.get(n),
                "device_time_s": fs.device_time_s.get(n),
                "device_frame": fs.device_frame.get(n),
                "dropped_before": fs.dropped.get(n, 0),
                "spread_s": fs.spread_s,
                "device_spread_s": fs.device_spread_s,
                "status": status_of(n),
            }
            for n in self.names
        ]

    def submit(self, fs: FrameSet) -> bool:
        """Queue a set for writing; False when it was not queued (queue full: dropped; incomplete set;
        or the writer has failed: see :attr:`error`)."""
        frame = self.frame_number(fs)
        self.sets_grabbed += 1
        for n in self.names:
            self.frames_dropped_camera[n] += int(fs.dropped.get(n, 0))
        if not fs.complete:
            self.sets_incomplete += 1
            self.sidecar.rows(self._rows(frame, fs, lambda n: "missing" if n in fs.failed else "incomplete"))
            return False
        if self.error is not None:
            return False
        try:
            self.queue.put_nowait((frame, fs))
        except queue.Full:
            self.sets_dropped_queue += 1
            self.sidecar.rows(self._rows(frame, fs, lambda n: "dropped_queue"))
            return False
        return True

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if item is self._stop:
                return
            frame, fs = item
            if self.error is not None:  # after a failure: drain without writing
                self.sidecar.rows(self._rows(frame, fs, lambda n: "write_failed"))
                continue
            written: list[Path] = []
            try:
                for n in self.names:
                    path = self.root / "images" / n / f"{frame:06d}.png"
                    _write_bytes(path, encode_image(fs.images[n]))
                    written.append(path)
            except (OSError, InputError) as exc:
                for p in written:  # a session needs every camera's image of a frame: remove the partial set
                    p.unlink(missing_ok=True)
                full = isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)
                where = self.root / "images"
                self.error = f"{'disk full' if full else 'cannot write'} at frame {frame:06d} in {where} ({exc})"
                self.sidecar.rows(self._rows(frame, fs, lambda n: "write_failed"))
                continue
            self.frames.append(frame)
            self.spreads.append(fs.spread_s)
            self.device_spreads.append(fs.device_spread_s)
            self.sidecar.rows(self._rows(frame, fs, lambda n: "written"))

    def close(self, *, status: str | None = None, message: str = "") -> RecordingSummary:
        """Write what is queued, finish the sidecar; returns the :class:`RecordingSummary`."""
        self.queue.put(self._stop)
        self._thread.join()
        if self.error and not message:
            message = self.error
        status = status or ("stopped" if self.error else "complete")
        summary = RecordingSummary(
            self.root,
            tuple(sorted(self.frames)),
            self.sets_grabbed,
            self.sets_dropped_queue,
            self.sets_incomplete,
            dict(self.frames_dropped_camera),
            np.asarray(self.spreads, float),
            np.asarray(self.device_spreads, float),
            status,
            message,
            time.perf_counter() - self._t_start,
        )
        self.sidecar.close(**summary.to_json())
        return summary


class RecordingStopped(CameraError):
    """A recording that ended early (a camera stopped delivering, the disk is full); ``.summary`` says what was kept."""

    def __init__(self, message: str, summary: RecordingSummary):
        super().__init__(message)
        self.summary = summary


def camera_metadata(multicam: MultiCamera, sources=None) -> list[dict]:
    """The cameras of a run for ``acquisition.json``: name, source, backend, requested and read-back settings."""
    out = []
    for k, (n, cap) in enumerate(zip(multicam.names, multicam.captures)):
        out.append(
            {
                "name": n,
                "source": None if sources is None else str(sources[k]),
                "backend": backend_name(cap),
                "settings_requested": dict(multicam.settings_requested),
                "settings_read": dict(multicam.settings_read[n]),
            }
        )
    return out


def record_sequence(
    multicam: MultiCamera,
    session_dir,
    *,
    n_sets: int | None = None,
    duration_s: float | None = None,
    queue_size: int = 8,
    stop_event=None,
    on_set=None,
    max_missing: int = 3,
    calibration_cameras=None,
    sources=None,
) -> RecordingSummary:
    """Record multi-image sets into ``session_dir`` until ``n_sets`` were grabbed, ``duration_s`` passed,
    or ``stop_event`` (a ``threading.Event``) is set. on_set(frame_set, recorder): called after every grab
    (previews, counters). max_missing: consecutive sets a camera may fail before the recording stops.
    calibration_cameras: cameras for a ``calibration.toml`` written when the session has none.

    Returns the :class:`RecordingSummary`; raises :class:`RecordingStopped` (with ``.summary``) when a
    camera stops delivering or the disk fails, after the sets written so far are safely stored.
    """
    if n_sets is None and duration_s is None and stop_event is None:
        raise InputError("record_sequence: give n_sets, duration_s or a stop_event")
    if n_sets is not None and (int(n_sets) != n_sets or n_sets < 1):
        raise InputError(f"record_sequence: n_sets must be an integer >= 1, got {n_sets!r}")
    if int(max_missing) != max_missing or max_missing < 1:
        raise InputError(f"record_sequence: max_missing must be an integer >= 1, got {max_missing!r}")
    root = Path(session_dir)
    if calibration_cameras is not None and not (root / "calibration.toml").exists():
        from dapuzzo_nb.camera import write_calibration

        root.mkdir(parents=True, exist_ok=True)
        with warnings.catch_warnings():  # the rig presets' tiny shear: dapuzzo_nb reads it back exactly
            warnings.filterwarnings("ignore", message=".*shear.*")
            write_calibration(root / "calibration.toml", list(calibration_cameras), metadata={"source": "recording"})
    rec = SessionRecorder(
        root,
        multicam.names,
        queue_size=queue_size,
        run={
            "source": "grab",
            "cameras": camera_metadata(multicam, sources),
            "nominal_fps": multicam.nominal_fps,
            "parallel_grab": multicam.parallel,
        },
    )
    missing = {n: 0 for n in multicam.names}
    t0 = time.perf_counter()
    stop_msg = ""
    status = None
    try:
        while True:
            if n_sets is not None and rec.sets_grabbed >= n_sets:
                break
            if duration_s is not None and time.perf_counter() - t0 >= duration_s:
                break
            if stop_event is not None and stop_event.is_set():
                break
            fs = multicam.grab_set()
            rec.submit(fs)
            if on_set is not None:
                on_set(fs, rec)
            for n in multicam.names:
                missing[n] = missing[n] + 1 if n in fs.failed else 0
            gone = [n for n in multicam.names if missing[n] >= max_missing or (n in fs.failed and n in multicam.dead)]
            if gone:
                n = gone[0]
                why = multicam.dead.get(n, f"{missing[n]} grabs in a row failed")
                last = rec.frame_number(fs) - missing[n]
                stop_msg = f"camera {n!r} stopped delivering after frame {last:06d} ({why})"
                break
            if rec.error is not None:
                break
    except KeyboardInterrupt:
        status, stop_msg = "interrupted", "interrupted by the user"
    except BaseException as exc:  # a bug or an on_set callback failing: store what is queued, then re-raise
        rec.close(status="failed", message=f"{type(exc).__name__}: {exc}")
        raise
    summary = rec.close(status=status or ("stopped" if stop_msg else None), message=stop_msg)
    if summary.status == "stopped":
        raise RecordingStopped(
            f"recording into {root}: {summary.message}; {len(summary.frames)} multi-image sets written are kept "
            f"(frames {summary.frames[0]:06d}..{summary.frames[-1]:06d})"
            if summary.frames
            else f"recording into {root}: {summary.message}; no set was written",
            summary,
        )
    return summary


def grab_one(multicam: MultiCamera, session_dir, **kw) -> RecordingSummary:
    """Grab and store one multi-image set (the next free frame number)."""
    return record_sequence(multicam, session_dir, n_sets=1, **kw)


__all__ = [
    "ROW_STATUS",
    "SIDECAR_JSON",
    "TIMESTAMPS_CSV",
    "TIMESTAMP_COLUMNS",
    "RecordingStopped",
    "RecordingSummary",
    "SessionRecorder",
    "SidecarWriter",
    "camera_metadata",
    "encode_image",
    "grab_one",
    "next_free_frame",
    "read_sidecar",
    "read_timestamps",
    "record_sequence",
]
