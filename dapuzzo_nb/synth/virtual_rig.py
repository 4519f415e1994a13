"""Virtual cameras on the synthetic lab: a thesis rig watching the dummy head move, in real time.

A :class:`VirtualRig` renders the head (:mod:`dapuzzo_nb.synth`) at ``key_poses`` poses of one
periodic motion cycle (a turn and a nod of the head, the mouth opening and closing) once, at a
reduced image size; after that every camera delivers frames in real time: frame ``i`` of camera
``k`` is exposed from ``t0 + phase_k + i / fps`` (+ jitter) for ``exposure`` ms on the rig's clock,
its image is the cycle at that instant (linear blend of the two nearest key poses), scaled by the
exposure and the gain, shifted by the brightness, with fresh sensor noise, 8-bit.

Each camera is a :class:`VirtualCapture` with the ``cv2.VideoCapture`` methods (``grab``,
``retrieve``, ``read``, ``get``, ``set``, ``isOpened``, ``release``), so :class:`~.grab.MultiCamera`
runs it on the same code path as real cameras:

- ``grab()`` returns the newest completed frame (a one-frame buffer, as ``CAP_PROP_BUFFERSIZE`` = 1),
  waiting for the next one if none completed since the last grab; frames completed but not grabbed
  are lost (dropped), as with a real camera read too slowly;
- ``get(CAP_PROP_POS_MSEC)`` is the exposure start of the last grabbed frame [ms of the rig's clock,
  ``time.perf_counter`` by default, like V4L2's monotonic buffer times] and ``get(CAP_PROP_POS_FRAMES)``
  its index: the ground truth of the timing (:meth:`VirtualCapture.exposure_start`);
- settings: ``CAP_PROP_EXPOSURE`` [ms] (brightness ∝ exposure / 10 ms), ``CAP_PROP_GAIN`` [dB],
  ``CAP_PROP_BRIGHTNESS`` [grey levels added], ``CAP_PROP_FPS`` [Hz]; the frame size is fixed and
  white balance is not supported (``set`` returns False), as on a grey machine-vision camera.

``sync="bus"``: all cameras expose together (the Dragonfly's IEEE-1394 bus sync, B.2, within
``jitter_s``); ``sync="free"``: free-running cameras with phases ``phase_s`` (default: spread evenly
over one frame period). Faults for the tests: ``fail_after={camera: n}`` (``grab`` returns False
after n frames: the camera was unplugged), ``stall_after={camera: n}`` (``grab`` blocks).
"""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.progress import progress as progress_bar

from . import rigs
from .head import DummyHead
from .render import RenderSettings, render_views

SYNC_MODES = ("bus", "free")
_KEY_FRAMES: dict = {}  # (rig, scale, key poses, projection, seed) -> rendered key poses (shared by rigs alike)


def cycle_pose(phase: float) -> dict:
    """Head motion at ``phase`` ∈ [0, 1) of the cycle: yaw 4° sin 2πp, pitch 2° sin 4πp about the head
    centre, mouth 0.3 (1 − cos 2πp). Returns {"rotation": 3×3, "mouth_open": float}."""
    yaw = math.radians(4.0) * math.sin(2 * math.pi * phase)
    pitch = math.radians(2.0) * math.sin(4 * math.pi * phase)
    cz, sz, cx, sx = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return {"rotation": Rz @ Rx, "mouth_open": 0.3 * (1 - math.cos(2 * math.pi * phase))}


class VirtualRig:
    """A thesis rig of virtual cameras; ``rig.captures()`` for :class:`~.grab.MultiCamera`.

    rig: a :data:`dapuzzo_nb.synth.RIG_NAMES` preset; scale: image size factor (0.25: 160×120 for the
    640×480 rigs); fps [Hz]; period_s: duration of the motion cycle; key_poses: renders per cycle;
    projection: random-pattern projection (thesis 5.4); sync / phase_s / jitter_s: see the module
    docstring; noise_grey: sensor noise σ; clock: the time source (``time.perf_counter``).
    """

    def __init__(
        self,
        rig: str = "validation-triplet",
        *,
        scale: float = 0.25,
        fps: float = 15.0,
        period_s: float = 4.0,
        key_poses: int = 8,
        projection: bool = True,
        sync: str = "bus",
        phase_s=None,
        jitter_s: float = 20e-6,
        noise_grey: float = 2.0,
        seed: int = 0,
        fail_after: dict | None = None,
        stall_after: dict | None = None,
        clock=time.perf_counter,
    ):
        if sync not in SYNC_MODES:
            raise InputError(f"VirtualRig: sync must be one of {SYNC_MODES}, got {sync!r}")
        if not (fps > 0 and period_s > 0 and int(key_poses) >= 2 and 0 < scale <= 1 and jitter_s >= 0):
            raise InputError(
                f"VirtualRig: need fps > 0, period_s > 0, key_poses >= 2, 0 < scale <= 1, jitter_s >= 0; fps={fps}, "
                f"period_s={period_s}, key_poses={key_poses}, scale={scale}, jitter_s={jitter_s}"
            )
        self.rig_name = rig
        self.cameras = rigs.rig(rig, scale=scale)
        self.names = [c.name for c in self.cameras]
        self.projector = rigs.projector(rig) if projection else None
        self.scale = float(scale)
        self.fps = float(fps)
        self.period_s = float(period_s)
        self.key_poses = int(key_poses)
        self.sync = sync
        self.jitter_s = float(jitter_s)
        self.noise_grey = float(noise_grey)
        self.seed = int(seed)
        n = len(self.cameras)
        if phase_s is None:
            phase_s = [0.0] * n if sync == "bus" else [k / (n * self.fps) for k in range(n)]
        phase_s = [float(p) for p in phase_s]
        if len(phase_s) != n:
            raise InputError(f"VirtualRig: {len(phase_s)} phases for {n} cameras")
        if sync == "bus" and any(p != 0 for p in phase_s):
            raise InputError("VirtualRig: bus-synchronised cameras have no phases; use sync='free'")
        self.phase_s = phase_s
        for what, d in (("fail_after", fail_after), ("stall_after", stall_after)):
            for k in d or {}:
                if k not in self.names:
                    raise InputError(f"VirtualRig: {what} names camera {k!r}, not in {self.names}")
        self.fail_after = dict(fail_after or {})
        self.stall_after = dict(stall_after or {})
        self.clock = clock
        self.t0 = clock()
        self._frames = None  # (K, n, h, w) float32 radiance-like grey at exposure 10 ms, gain 0 dB
        self._render_lock = threading.Lock()

    # --- the key poses -----------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> None:
        """Render the key poses (once; done at the first retrieve otherwise)."""
        with self._render_lock:
            if self._frames is not None:
                return
            key = (self.rig_name, self.scale, self.key_poses, self.projector is not None, self.seed)
            if key in _KEY_FRAMES:
                self._frames = _KEY_FRAMES[key]
                self.t0 = self.clock()
                return
            settings = RenderSettings(supersampling=1, noise_sigma_grey=0.0, quantize=False)
            head = DummyHead()
            h, w = self.cameras[0].size[1], self.cameras[0].size[0]
            frames = np.empty((self.key_poses, len(self.cameras), h, w), np.float32)
            poses = range(self.key_poses)
            if progress:
                poses = progress_bar(poses, total=self.key_poses, desc="virtual rig: rendering key poses")
            for j in poses:
                pose = cycle_pose(j / self.key_poses)
                hd = head.replace(mouth_open=pose["mouth_open"]).with_pose(pose["rotation"], (0.0, 0.0, 0.0))
                views = render_views(self.cameras, hd, settings, projector=self.projector, seed=self.seed)
                for k, (img, _truth) in enumerate(views):
                    frames[j, k] = img
            frames.setflags(write=False)
            _KEY_FRAMES[key] = self._frames = frames
            self.t0 = self.clock()  # the cameras start when they can deliver

    def clean_image(self, camera: int, t_s: float) -> np.ndarray:
        """Noise-free grey image (h, w) float32 of camera index ``camera`` at rig time ``t_s`` (10 ms, 0 dB)."""
        if self._frames is None:
            self.prepare()
        x = (t_s / self.period_s % 1.0) * self.key_poses
        j0 = int(math.floor(x)) % self.key_poses
        j1 = (j0 + 1) % self.key_poses
        f = np.float32(x - math.floor(x))
        return (1 - f) * self._frames[j0, camera] + f * self._frames[j1, camera]

    # --- timing ------------------------------------------------------------------------------------
    def now(self) -> float:
        return self.clock() - self.t0

    def capture(self, camera) -> VirtualCapture:
        k = self.names.index(camera) if isinstance(camera, str) else int(camera)
        if not 0 <= k < len(self.cameras):
            raise InputError(f"VirtualRig: no camera {camera!r}; cameras: {self.names}")
        return VirtualCapture(self, k)

    def captures(self) -> list:
        return [self.capture(k) for k in range(len(self.cameras))]


class VirtualCapture:
    """One virtual camera of a :class:`VirtualRig`, with the ``cv2.VideoCapture`` interface."""

    def __init__(self, rig: VirtualRig, index: int):
        self.rig = rig
        self.index = index
        self.name = rig.names[index]
        self.exposure_ms = 10.0
        self.gain_db = 0.0
        self.brightness = 0.0
        self.fps = rig.fps
        self._opened = True
        self._released = threading.Event()
        self._last = -1  # index of the last grabbed frame
        self._grabbed = 0
        self._pending = None
        self._epoch = (0, 0.0)  # (frame index, rig time of its exposure start without jitter): rate changes
        w, h = rig.cameras[index].size
        self.size = (w, h)

    # frame i starts at phase + epoch time + (i - epoch index) / fps (+ jitter), completes after the exposure
    def _completed_index(self, t: float) -> int:
        i0, t_i0 = self._epoch
        dt = t - self.rig.phase_s[self.index] - t_i0 - self.exposure_ms / 1000.0
        return i0 + int(math.floor(dt * self.fps + 1e-9))

    def exposure_start(self, i: int) -> float:
        """Rig time [s] at which frame ``i`` starts its exposure (the ground truth of the timing)."""
        r = self.rig
        i0, t_i0 = self._epoch
        t = r.phase_s[self.index] + t_i0 + (i - i0) / self.fps
        if r.jitter_s > 0:
            rr = np.random.default_rng([r.seed, self.index, int(i), 0x717])
            t += float(rr.uniform(-r.jitter_s, r.jitter_s))
        return t

    def isOpened(self) -> bool:  # noqa: N802 - the cv2.VideoCapture name
        if self._opened and self.rig._frames is None:
            self.rig.prepare()  # a camera is open once it can deliver
        return self._opened

    def getBackendName(self) -> str:  # noqa: N802
        return "VIRTUAL"

    def grab(self) -> bool:
        if not self._opened:
            return False
        r = self.rig
        if r._frames is None:
            r.prepare()
        stall = r.stall_after.get(self.name)
        if stall is not None and self._grabbed >= stall:
            self._released.wait()  # a camera that hangs until it is released (the grabber's timeout must catch it)
            return False
        fail = r.fail_after.get(self.name)
        if fail is not None and self._grabbed >= fail:
            return False
        now = r.now()
        i = self._completed_index(now)
        if i <= self._last:  # nothing new: wait until the next frame completes
            i = self._last + 1
            wait = self.exposure_start(i) + self.exposure_ms / 1000.0 - r.now()
            if wait > 0:
                time.sleep(wait)
        self._last = i
        self._grabbed += 1
        self._pending = i
        return True

    def retrieve(self, image=None, flag: int = 0):
        if self._pending is None:
            return False, None
        r = self.rig
        i = self._pending
        t_mid = self.exposure_start(i) + 0.5 * self.exposure_ms / 1000.0
        img = r.clean_image(self.index, t_mid)
        g = (self.exposure_ms / 10.0) * 10.0 ** (self.gain_db / 20.0)
        rng = np.random.default_rng([r.seed, self.index, int(i), 0x0B5])
        noisy = g * img + self.brightness + rng.normal(0.0, r.noise_grey, img.shape).astype(np.float32)
        return True, np.clip(np.rint(noisy), 0, 255).astype(np.uint8)

    def read(self, image=None):
        if not self.grab():
            return False, None
        return self.retrieve()

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:  # on the rig's clock (like V4L2's monotonic buffer time): > 0
            return 1000.0 * (self.rig.t0 + self.exposure_start(self._last)) if self._last >= 0 else 0.0
        if prop == cv2.CAP_PROP_POS_FRAMES:
            return float(self._last)
        values = {
            cv2.CAP_PROP_FRAME_WIDTH: float(self.size[0]),
            cv2.CAP_PROP_FRAME_HEIGHT: float(self.size[1]),
            cv2.CAP_PROP_FPS: self.fps,
            cv2.CAP_PROP_EXPOSURE: self.exposure_ms,
            cv2.CAP_PROP_GAIN: self.gain_db,
            cv2.CAP_PROP_BRIGHTNESS: self.brightness,
            cv2.CAP_PROP_AUTO_EXPOSURE: 1.0,  # manual
            cv2.CAP_PROP_BUFFERSIZE: 1.0,
        }
        return values.get(prop, -1.0)

    def set(self, prop: int, value: float) -> bool:
        value = float(value)
        if not math.isfinite(value):
            return False
        if prop == cv2.CAP_PROP_EXPOSURE and value > 0:
            self.exposure_ms = min(value, 1000.0 / self.fps)  # cannot expose longer than a frame
            return True
        if prop == cv2.CAP_PROP_GAIN:
            self.gain_db = min(max(value, 0.0), 24.0)
            return True
        if prop == cv2.CAP_PROP_BRIGHTNESS:
            self.brightness = min(max(value, -64.0), 64.0)
            return True
        if prop == cv2.CAP_PROP_FPS and value > 0:
            # a new rate from the next frame on: the frame index and the clock stay continuous
            i = max(self._last, self._completed_index(self.rig.now())) + 1
            i0, t_i0 = self._epoch
            self._epoch = (i, t_i0 + (i - i0) / self.fps)
            self.fps = value
            return True
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            return value == self.size[0 if prop == cv2.CAP_PROP_FRAME_WIDTH else 1]
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            return value == 1.0
        return False

    def release(self) -> None:
        self._opened = False
        self._released.set()


__all__ = ["SYNC_MODES", "VirtualCapture", "VirtualRig", "cycle_pose"]
