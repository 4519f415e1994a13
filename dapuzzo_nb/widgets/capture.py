"""Capture widget (thesis B.3, figs. B.3–B.5): live preview of all cameras, the same settings for all,
grab one multi-image set, record a sequence, with frame-rate, spread and drop counters.

Thin over :mod:`dapuzzo_nb.acquisition.grab` (``MultiCamera``) and :mod:`dapuzzo_nb.acquisition.recorder`
(``record_sequence``, ``grab_one``); works on real and virtual cameras alike. Every button is a method
(:meth:`CaptureWidget.preview_once`, :meth:`grab_one`, :meth:`record`, :meth:`apply_settings`), so a
notebook runs unattended and the tests drive it headless. The live preview and the recording run in
a background thread; the widget shows every ``preview_every``-th set while recording.
"""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np

from dapuzzo_nb.acquisition.grab import CameraSettings, FrameSet, MultiCamera
from dapuzzo_nb.acquisition.recorder import RecordingStopped, RecordingSummary, grab_one, record_sequence
from dapuzzo_nb.errors import InputError

#: the settings the widget shows (B.5: exposure, shutter, gain, brightness; plus the frame rate)
SETTINGS_SHOWN = ("exposure", "gain", "brightness", "fps")


def preview_jpeg(image: np.ndarray, max_width: int = 320) -> bytes:
    """JPEG bytes of a grey or BGR image scaled to at most ``max_width`` pixels wide (for W.Image)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1.0, float(img.max())))
    h, w = img.shape[:2]
    if w > max_width:
        img = cv2.resize(img, (max_width, int(round(h * max_width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise InputError(f"preview: cannot encode an image of shape {img.shape}")
    return buf.tobytes()


class CaptureWidget:
    """Live preview + settings + grab / record of a :class:`MultiCamera` into ``session_dir``.

    calibration_cameras: written as calibration.toml with the first recording (virtual rigs know theirs).
    """

    def __init__(
        self,
        multicam: MultiCamera,
        session_dir,
        *,
        queue_size: int = 8,
        preview_every: int = 2,
        preview_width: int = 320,
        calibration_cameras=None,
    ):
        if not isinstance(multicam, MultiCamera):
            raise InputError("CaptureWidget: give a MultiCamera (dapuzzo_nb.acquisition.grab)")
        self.cams = multicam
        self.session_dir = session_dir
        self.queue_size = int(queue_size)
        self.preview_every = max(1, int(preview_every))
        self.preview_width = int(preview_width)
        self.calibration_cameras = calibration_cameras
        self.counters = {
            "sets": 0,
            "fps": float("nan"),
            "spread_ms": float("nan"),
            "dropped_camera": 0,
            "dropped_writer": 0,
            "written": 0,
            "incomplete": 0,
        }
        self.last: FrameSet | None = None
        self.summaries: list[RecordingSummary] = []
        self.messages: list[str] = []
        self._ui = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._times: list[float] = []

    # --- state updates -------------------------------------------------------------------------
    def _update(self, fs: FrameSet, rec=None) -> None:
        self.last = fs
        now = time.perf_counter()
        self._times = [t for t in self._times if now - t < 2.0] + [now]
        c = self.counters
        c["sets"] += 1
        if len(self._times) > 1:
            c["fps"] = (len(self._times) - 1) / (self._times[-1] - self._times[0])
        c["spread_ms"] = 1000.0 * fs.spread_s
        c["dropped_camera"] += sum(fs.dropped.values())
        c["incomplete"] += 0 if fs.complete else 1
        if rec is not None:
            c["dropped_writer"] = rec.sets_dropped_queue
            c["written"] = len(rec.frames)
        if self._ui is not None and (rec is None or c["sets"] % self.preview_every == 0):
            self._refresh(fs)

    def _say(self, msg: str) -> None:
        self.messages.append(msg)
        if self._ui is not None:
            self._ui["status"].value = msg

    # --- actions --------------------------------------------------------------------------------
    def apply_settings(self, **settings) -> dict:
        """Write the same settings to every camera (B.3); returns {camera: read-back values}."""
        read = self.cams.apply_settings(CameraSettings.from_dict(settings))
        refused = [f"{r['camera']}.{r['setting']}" for r in self.cams.settings_report() if not r["equal"]]
        self._say("settings applied" + (f"; kept as read back: {', '.join(refused)}" if refused else ""))
        if self._ui is not None:
            self._refresh_settings()
        return read

    def preview_once(self) -> FrameSet:
        """Grab one set for the preview (not stored)."""
        fs = self.cams.grab_set()
        self._update(fs)
        return fs

    def grab_one(self) -> RecordingSummary:
        """Grab and store one multi-image set in the session (the next free frame number)."""
        self.stop()
        s = grab_one(
            self.cams,
            self.session_dir,
            on_set=self._update,
            queue_size=self.queue_size,
            calibration_cameras=self.calibration_cameras,
        )
        self.summaries.append(s)
        self.counters["written"] = len(s.frames)
        self._say(f"stored frame {s.frames[0]:06d} in {self.session_dir}" if s.frames else "nothing stored")
        return s

    def record(self, n_sets: int | None = None, duration_s: float | None = None, *, background: bool = False):
        """Record a sequence (``n_sets`` sets or ``duration_s``); in a thread when ``background`` (then
        :meth:`stop` ends it and :meth:`wait` returns the summary)."""
        self.stop()
        self._stop.clear()
        self.counters.update(dropped_writer=0, written=0)

        def run():
            try:
                s = record_sequence(
                    self.cams,
                    self.session_dir,
                    n_sets=n_sets,
                    duration_s=duration_s,
                    stop_event=self._stop,
                    on_set=self._update,
                    queue_size=self.queue_size,
                    calibration_cameras=self.calibration_cameras,
                )
            except RecordingStopped as exc:
                s = exc.summary
                self._say(str(exc))
            else:
                self._say(
                    f"recorded {len(s.frames)} sets ({s.sets_dropped_queue} dropped by the writer, "
                    f"{sum(s.frames_dropped_camera.values())} frames dropped by the cameras), {s.frame_rate_hz:.1f} Hz"
                )
            self.summaries.append(s)
            self.counters.update(written=len(s.frames), dropped_writer=s.sets_dropped_queue)
            return s

        if not background:
            return run()
        self._thread = threading.Thread(target=run, name="capture-record", daemon=True)
        self._thread.start()
        return None

    def start_live(self) -> None:
        """Preview continuously in a background thread until :meth:`stop`."""
        self.stop()
        self._stop.clear()

        def loop():
            while not self._stop.is_set():
                try:
                    self.preview_once()
                except Exception as exc:  # noqa: BLE001 - shown to the user, the thread ends cleanly
                    self._say(f"preview stopped: {exc}")
                    return

        self._thread = threading.Thread(target=loop, name="capture-live", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    def wait(self) -> RecordingSummary | None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        return self.summaries[-1] if self.summaries else None

    def figure(self):
        """A static matplotlib figure of the last set (all cameras side by side) with the counters."""
        import matplotlib.pyplot as plt

        fs = self.last if self.last is not None else self.preview_once()
        n = len(self.cams.names)
        fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 2.8), squeeze=False)
        for ax, name in zip(axes[0], self.cams.names):
            img = fs.images.get(name)
            if img is not None:
                ax.imshow(img if img.ndim == 2 else img[..., ::-1], cmap="gray", vmin=0, vmax=255)
            ax.set_title(f"{name}  t = {fs.host_time_s.get(name, float('nan')):.3f} s", fontsize=8)
            ax.axis("off")
        c = self.counters
        fig.suptitle(
            f"set {fs.index}: spread {1000 * fs.spread_s:.2f} ms · {c['fps']:.1f} sets/s · dropped by cameras "
            f"{c['dropped_camera']} · by the writer {c['dropped_writer']}",
            fontsize=8,
        )
        fig.tight_layout()
        return fig

    # --- ipywidgets -------------------------------------------------------------------------------
    def _refresh(self, fs: FrameSet) -> None:
        ui = self._ui
        for n, img in fs.images.items():
            if img is not None:
                ui["images"][n].value = preview_jpeg(img, self.preview_width)
            t = fs.host_time_s.get(n, float("nan"))
            ui["captions"][n].value = f"{n}: t = {t:.3f} s, dropped {self.cams.dropped_total.get(n, 0)}" + (
                "" if fs.ok.get(n) else "  NOT DELIVERING"
            )
        c = self.counters
        ui["counters"].value = (
            f"{c['fps']:.1f} sets/s · spread {c['spread_ms']:.2f} ms · dropped by cameras {c['dropped_camera']} · "
            f"by the writer {c['dropped_writer']} · written {c['written']} · incomplete {c['incomplete']}"
        )

    def _refresh_settings(self) -> None:
        rows = "".join(
            f"<tr><td>{n}</td>" + "".join(f"<td>{v.get(k, float('nan')):g}</td>" for k in SETTINGS_SHOWN) + "</tr>"
            for n, v in self.cams.settings_read.items()
        )
        head = "".join(f"<th>{k}</th>" for k in SETTINGS_SHOWN)
        self._ui["readback"].value = f"<table><tr><th>camera</th>{head}</tr>{rows}</table>"

    def widget(self):
        import ipywidgets as W

        images = {n: W.Image(format="jpeg", layout=W.Layout(width=f"{self.preview_width}px")) for n in self.cams.names}
        captions = {n: W.Label(value=n) for n in self.cams.names}
        tiles = [W.VBox([images[n], captions[n]]) for n in self.cams.names]
        boxes = {
            k: W.FloatText(
                description=k,
                value=float(self.cams.settings_read[self.cams.names[0]].get(k, 0.0)),
                layout=W.Layout(width="180px"),
            )
            for k in SETTINGS_SHOWN
        }
        apply = W.Button(description="apply to all cameras")
        live = W.ToggleButton(description="live", value=False)
        snap = W.Button(description="grab one set", button_style="primary")
        n_sets = W.BoundedIntText(value=50, min=1, max=100000, description="sets", layout=W.Layout(width="160px"))
        rec = W.Button(description="record", button_style="danger")
        stop = W.Button(description="stop")
        status = W.Label(value="")
        counters = W.Label(value="")
        readback = W.HTML()
        self._ui = {
            "images": images,
            "captions": captions,
            "status": status,
            "counters": counters,
            "readback": readback,
            "boxes": boxes,
            "live": live,
        }

        def safe(fn):
            def handler(*_):
                try:
                    fn()
                except Exception as exc:  # noqa: BLE001 - shown to the user
                    self._say(f"error: {exc}")

            return handler

        apply.on_click(safe(lambda: self.apply_settings(**{k: b.value for k, b in boxes.items()})))
        snap.on_click(safe(self.grab_one))
        rec.on_click(safe(lambda: self.record(n_sets.value, background=True)))
        stop.on_click(safe(self.stop))
        live.observe(lambda ch: safe(self.start_live if ch["new"] else self.stop)(), names="value")
        self._refresh_settings()
        return W.VBox(
            [
                W.HBox(tiles),
                counters,
                W.HBox(list(boxes.values()) + [apply]),
                readback,
                W.HBox([live, snap, n_sets, rec, stop]),
                status,
            ]
        )


__all__ = ["CaptureWidget", "preview_jpeg"]
