"""Synchronized grab of multi-image sets from N cameras through OpenCV ``VideoCapture`` (thesis appendix B).

The Dragonfly cameras of B.2 synchronise their exposures on the IEEE-1394 bus to within 20 µs; with
OpenCV the nearest software equivalent is to **grab every camera first** (``grab()`` only latches a
frame, it is cheap) and **retrieve** (decode) afterwards, so that the latching instants are as close
as possible. :class:`MultiCamera` does exactly that, in one thread per camera by default (the grabs of
all cameras start together; OpenCV releases the GIL while it waits), and measures for every
multi-image set:

- ``host_time_s``: per camera, the host clock (``time.perf_counter``, seconds since the
  :class:`MultiCamera` was opened) when its ``grab()`` returned;
- ``device_time_s``: per camera, the backend's frame timestamp (``CAP_PROP_POS_MSEC`` / 1000: the
  V4L2 buffer time, a video file's presentation time, the virtual camera's exposure start) or NaN
  where the backend has none;
- ``spread_s``: max − min of the host times of the set (the measured synchronisation of the grab);
  ``device_spread_s`` the same from the device times where every camera has them;
- ``dropped``: per camera, the frames that the camera delivered but nobody grabbed since the last
  set (a gap in its timestamps, in units of its frame period: round(Δt · fps) − 1; the device times
  are used where they exist, else the host times).

The same code runs real cameras (an int device index or a URL / device path, any OpenCV backend)
and the virtual cameras of :mod:`.virtual` (objects with the ``VideoCapture`` methods ``grab``,
``retrieve``, ``get``, ``set``, ``isOpened``, ``release``), and video files (which then behave as
cameras whose frames come from the file).

Camera settings (B.3, fig. B.5: "the five cameras have exactly the same features"):
:class:`CameraSettings` names exposure, shutter, gain, brightness, white balance, frame rate, size
and the automatic modes; :meth:`MultiCamera.apply_settings` writes the same values to every camera,
reads every property back and keeps requested and read-back values (stored by the recorder).
Values are in the backend's own units (OpenCV's properties are not normalised across backends);
OpenCV has a single exposure-time property, so ``shutter`` is written to ``CAP_PROP_EXPOSURE``.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from dapuzzo_nb.errors import DapuzzoError, InputError

#: CameraSettings field -> OpenCV property id ("shutter" shares CAP_PROP_EXPOSURE).
PROPERTIES = {
    "width": cv2.CAP_PROP_FRAME_WIDTH,
    "height": cv2.CAP_PROP_FRAME_HEIGHT,
    "fps": cv2.CAP_PROP_FPS,
    "auto_exposure": cv2.CAP_PROP_AUTO_EXPOSURE,
    "exposure": cv2.CAP_PROP_EXPOSURE,
    "shutter": cv2.CAP_PROP_EXPOSURE,
    "gain": cv2.CAP_PROP_GAIN,
    "brightness": cv2.CAP_PROP_BRIGHTNESS,
    "auto_white_balance": cv2.CAP_PROP_AUTO_WB,
    "white_balance": cv2.CAP_PROP_WB_TEMPERATURE,
}


class CameraError(InputError):
    """A camera that does not open, or stops delivering frames; the message names the camera."""


@dataclass(frozen=True)
class CameraSettings:
    """Settings written to every camera alike (None: leave as it is). Units are the backend's.

    width, height [px]; fps [Hz]; auto_exposure (backend value, e.g. V4L2: 1 manual, 3 auto);
    exposure / shutter (the exposure time, backend units; give one of them); gain; brightness;
    auto_white_balance (0/1); white_balance (colour temperature [K] where the backend has it).
    """

    width: int | None = None
    height: int | None = None
    fps: float | None = None
    auto_exposure: float | None = None
    exposure: float | None = None
    shutter: float | None = None
    gain: float | None = None
    brightness: float | None = None
    auto_white_balance: float | None = None
    white_balance: float | None = None

    def __post_init__(self):
        if self.exposure is not None and self.shutter is not None:
            raise InputError("CameraSettings: give exposure or shutter, not both (OpenCV has one exposure property)")
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise InputError(f"CameraSettings.{f.name}: expected a finite number or None, got {v!r}")
        for name in ("width", "height", "fps"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise InputError(f"CameraSettings.{name}: must be > 0, got {v!r}")

    def requested(self) -> dict:
        """{name: value} of the settings that are given, in the order they are written."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, d: dict) -> CameraSettings:
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise InputError(
                f"camera settings: unknown names {unknown}; known: {', '.join(f.name for f in fields(cls))}"
            )
        return cls(**d)


def read_properties(capture) -> dict:
    """{setting name: value read back} for every property of :data:`PROPERTIES` (``shutter`` omitted)."""
    out = {}
    for name, prop in PROPERTIES.items():
        if name == "shutter":
            continue
        try:
            out[name] = float(capture.get(prop))
        except (cv2.error, TypeError, ValueError):
            out[name] = float("nan")
    return out


def open_camera(source, *, name: str | None = None, backend: int | str | None = None):
    """Open one camera: an int device index, a device path / URL / video file (str), or an object
    that already behaves as a ``cv2.VideoCapture`` (a virtual camera). backend: an OpenCV API id
    (``cv2.CAP_V4L2``) or its name ("V4L2", "GSTREAMER", …); None lets OpenCV choose.
    Raises :class:`CameraError` naming the camera when it does not open."""
    label = name or str(source)
    if hasattr(source, "grab") and hasattr(source, "retrieve"):
        cap = source
    else:
        api = _backend_id(backend)
        if isinstance(source, (int, np.integer)) and not isinstance(source, bool):
            cap = cv2.VideoCapture(int(source), api)
        elif isinstance(source, str) and source.isdigit():
            cap = cv2.VideoCapture(int(source), api)
        elif isinstance(source, str) and source:
            cap = cv2.VideoCapture(source, api)
        else:
            raise InputError(f"camera {label!r}: a source must be a device index, a path / URL or a capture object")
    if not cap.isOpened():
        cap.release()
        names = ", ".join(sorted({cv2.videoio_registry.getBackendName(b) for b in cv2.videoio_registry.getBackends()}))
        raise CameraError(
            f"camera {label!r}: source {source!r} did not open (backend {backend or 'any'}; this OpenCV has {names}); "
            "check the index / path and that no other program holds the camera"
        )
    return cap


def _backend_id(backend) -> int:
    if backend is None:
        return cv2.CAP_ANY
    if isinstance(backend, str):
        key = "CAP_" + backend.upper().removeprefix("CAP_")
        if not hasattr(cv2, key):
            raise InputError(f"unknown OpenCV backend {backend!r} (e.g. V4L2, GSTREAMER, FFMPEG, DSHOW, MSMF)")
        return int(getattr(cv2, key))
    return int(backend)


def backend_name(capture) -> str:
    """The OpenCV backend of a capture ("V4L2", "FFMPEG", …) or the class name of a virtual one."""
    try:
        return str(capture.getBackendName())
    except (AttributeError, cv2.error):
        return type(capture).__name__


@dataclass(frozen=True)
class FrameSet:
    """One multi-image set (a grab of every camera), see the module docstring for the times.

    index: the set counter of the :class:`MultiCamera` (0, 1, …); images: {camera: array or None
    where the camera failed}; host_time_s / device_time_s / device_frame / dropped: {camera: value};
    ok: {camera: bool}; spread_s, device_spread_s [s] (NaN where not measurable); failed: the cameras
    that did not deliver, in camera order.
    """

    index: int
    images: dict
    host_time_s: dict
    device_time_s: dict
    device_frame: dict
    dropped: dict
    ok: dict
    spread_s: float
    device_spread_s: float
    failed: tuple = field(default=())

    @property
    def complete(self) -> bool:
        return not self.failed


class MultiCamera:
    """N cameras grabbed together (grab all, then retrieve all); see the module docstring.

    captures: a list of opened captures (or sources for :func:`open_camera`), names: one per camera
    (default cam0, cam1, …). parallel: grab in one thread per camera (True) or one after another.
    timeout_s: a grab that takes longer marks the camera as not delivering (default
    max(1 s, 5 frame periods)). nominal_fps: the frame rate for the drop detection (default the
    cameras' CAP_PROP_FPS; where that is 0, the median interval of the first sets).
    """

    def __init__(
        self,
        captures,
        names=None,
        *,
        parallel: bool = True,
        timeout_s: float | None = None,
        nominal_fps: float | None = None,
        backend=None,
    ):
        caps = list(captures)
        if not caps:
            raise InputError("MultiCamera: no cameras given")
        names = list(names) if names is not None else [f"cam{k}" for k in range(len(caps))]
        if len(names) != len(caps):
            raise InputError(f"MultiCamera: {len(names)} names for {len(caps)} cameras")
        if len(set(names)) != len(names):
            raise InputError(f"MultiCamera: camera names must be unique, got {names}")
        for n in names:
            if not n or "/" in n or "\\" in n or n.startswith("."):
                raise InputError(f"MultiCamera: invalid camera name {n!r} (it becomes a folder name)")
        opened = []
        try:
            for src, n in zip(caps, names):
                opened.append(open_camera(src, name=n, backend=backend))
        except DapuzzoError:
            for c in opened:
                c.release()
            raise
        self.names: list[str] = names
        self.captures = opened
        self.parallel = bool(parallel) and len(opened) > 1
        self._pool = ThreadPoolExecutor(max_workers=len(opened), thread_name_prefix="grab") if self.parallel else None
        self._t0 = time.perf_counter()
        self._lock = threading.Lock()
        self._index = 0
        self._last_time: dict[str, float] = {}
        self._intervals: dict[str, list] = {n: [] for n in names}
        self.nominal_fps = float(nominal_fps) if nominal_fps else None
        self.dead: dict[str, str] = {}  # camera -> why it is not delivering
        self.settings_requested: dict = {}
        self.settings_read: dict = {n: read_properties(c) for n, c in zip(names, opened)}
        fps = [self.settings_read[n]["fps"] for n in names]
        self._timeout_fixed = timeout_s
        self.dropped_total = {n: 0 for n in names}
        if self.nominal_fps is None and all(math.isfinite(f) and f > 0 for f in fps):
            self.nominal_fps = float(np.median(fps))

    # --- settings ------------------------------------------------------------------------------
    def apply_settings(self, settings: CameraSettings | dict) -> dict:
        """Write the same settings to every camera, read everything back; returns {camera: {name: read value}}.

        A value the backend refuses (``set`` returns False) or reads back differently is kept as
        read: :meth:`settings_report` lists them.
        """
        if isinstance(settings, dict):
            settings = CameraSettings.from_dict(settings)
        req = settings.requested()
        self.settings_requested = dict(req)
        self._accepted = {}
        for n, cap in zip(self.names, self.captures):
            acc = {}
            for name, value in req.items():
                try:
                    acc[name] = bool(cap.set(PROPERTIES[name], float(value)))
                except cv2.error:
                    acc[name] = False
            self._accepted[n] = acc
            self.settings_read[n] = read_properties(cap)
        fps = [self.settings_read[n]["fps"] for n in self.names]
        if all(math.isfinite(f) and f > 0 for f in fps):
            self.nominal_fps = float(np.median(fps))
        return {n: dict(v) for n, v in self.settings_read.items()}

    def settings_report(self) -> list[dict]:
        """Rows camera, setting, requested, read, accepted (the backend's ``set`` answer), equal (read ≈ requested)."""
        rows = []
        for n in self.names:
            for name, value in self.settings_requested.items():
                key = "exposure" if name == "shutter" else name
                got = self.settings_read[n].get(key, float("nan"))
                rows.append(
                    {
                        "camera": n,
                        "setting": name,
                        "requested": float(value),
                        "read": got,
                        "accepted": getattr(self, "_accepted", {}).get(n, {}).get(name, False),
                        "equal": bool(math.isfinite(got) and abs(got - value) <= 1e-6 * max(1.0, abs(value))),
                    }
                )
        return rows

    # --- grabbing ------------------------------------------------------------------------------
    @property
    def timeout_s(self) -> float:
        if self._timeout_fixed is not None:
            return float(self._timeout_fixed)
        return max(1.0, 5.0 / self.nominal_fps) if self.nominal_fps else 2.0

    def _grab_one(self, k: int):
        cap = self.captures[k]
        ok = bool(cap.grab())
        t = time.perf_counter() - self._t0
        return ok, t

    def grab_set(self) -> FrameSet:
        """Grab every camera (together), then retrieve every image; returns a :class:`FrameSet`.

        A camera whose grab fails or times out is listed in ``failed`` (its image None); it stays in
        :attr:`dead` (and is not grabbed again) when it timed out, since its thread is still blocked.
        """
        with self._lock:
            n = len(self.captures)
            oks = [False] * n
            times = [float("nan")] * n
            live = [k for k in range(n) if self.names[k] not in self.dead]
            if self._pool is not None:
                futures = {k: self._pool.submit(self._grab_one, k) for k in live}
                deadline = time.perf_counter() + self.timeout_s
                for k, fut in futures.items():
                    try:
                        oks[k], times[k] = fut.result(timeout=max(0.0, deadline - time.perf_counter()))
                    except FutureTimeout:
                        self.dead[self.names[k]] = f"no frame within {self.timeout_s:.2f} s"
                    except cv2.error as exc:
                        self.dead[self.names[k]] = f"OpenCV error: {exc}"
            else:
                for k in live:
                    t_start = time.perf_counter()
                    try:
                        oks[k], times[k] = self._grab_one(k)
                    except cv2.error as exc:
                        self.dead[self.names[k]] = f"OpenCV error: {exc}"
                        continue
                    if time.perf_counter() - t_start > self.timeout_s:
                        oks[k] = False
                        self.dead[self.names[k]] = f"no frame within {self.timeout_s:.2f} s"
            images, host, dev, devf, dropped, okd = {}, {}, {}, {}, {}, {}
            for k, name in enumerate(self.names):
                img = None
                if oks[k]:
                    try:
                        ok, img = self.captures[k].retrieve()
                    except cv2.error:
                        ok, img = False, None
                    oks[k] = bool(ok) and img is not None
                    if not oks[k]:
                        img = None
                okd[name] = oks[k]
                images[name] = img
                host[name] = times[k]
                dev[name] = self._device_time(k) if oks[k] else float("nan")
                devf[name] = self._device_frame(k) if oks[k] else -1
                dropped[name] = self._dropped(name, dev[name], host[name]) if oks[k] else 0
                self.dropped_total[name] += dropped[name]
            ht = np.array([host[m] for m in self.names if okd[m]])
            dt = np.array([dev[m] for m in self.names if okd[m]])
            spread = float(ht.max() - ht.min()) if len(ht) > 1 else (0.0 if len(ht) == 1 else float("nan"))
            dspread = float(dt.max() - dt.min()) if len(dt) > 1 and np.isfinite(dt).all() else float("nan")
            fs = FrameSet(
                self._index,
                images,
                host,
                dev,
                devf,
                dropped,
                okd,
                spread,
                dspread,
                tuple(m for m in self.names if not okd[m]),
            )
            self._index += 1
            return fs

    def _device_time(self, k: int) -> float:
        try:
            ms = float(self.captures[k].get(cv2.CAP_PROP_POS_MSEC))
        except (cv2.error, TypeError, ValueError):
            return float("nan")
        return ms / 1000.0 if math.isfinite(ms) and ms > 0 else float("nan")

    def _device_frame(self, k: int) -> int:
        try:
            v = float(self.captures[k].get(cv2.CAP_PROP_POS_FRAMES))
        except (cv2.error, TypeError, ValueError):
            return -1
        return int(v) if math.isfinite(v) and v >= 0 else -1

    def _dropped(self, name: str, t_dev: float, t_host: float) -> int:
        prev = self._last_time.get(name)
        self._last_time[name] = (t_dev, t_host)
        if prev is None:
            return 0
        dt = t_dev - prev[0] if math.isfinite(t_dev) and math.isfinite(prev[0]) else t_host - prev[1]
        if not math.isfinite(dt):
            return 0
        fps = self.nominal_fps
        if not fps:  # no nominal rate: the median of the first intervals (assumes few drops there)
            iv = self._intervals[name]
            if len(iv) < 5:
                iv.append(dt)
                return 0
            fps = 1.0 / float(np.median(iv))
        return max(0, int(round(dt * fps)) - 1)

    # --- the end -------------------------------------------------------------------------------
    def describe(self) -> list[dict]:
        """One dict per camera: name, backend, and the read-back properties."""
        return [
            {"name": n, "backend": backend_name(c), **self.settings_read[n]} for n, c in zip(self.names, self.captures)
        ]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        for c in self.captures:
            try:
                c.release()
            except cv2.error:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __len__(self) -> int:
        return len(self.captures)


__all__ = [
    "PROPERTIES",
    "CameraError",
    "CameraSettings",
    "FrameSet",
    "MultiCamera",
    "backend_name",
    "open_camera",
    "read_properties",
]
