"""The measurement session folder (docs/formats.md) and its small JSON files.

A session is a folder::

    calibration.toml                      optional: without it the session is "unconstrained"
    images/<camera name>/<frame:06d>.png  8- or 16-bit, grey or RGB; .tif/.tiff/.jpg/.jpeg also read
    roi.json                              optional polygon region of interest in the template image
    seeds.json                            optional seed points (manual / semi-automatic / automatic)
    reference/                            optional reference data (CMM)
    truth/                                optional ground truth of the synthetic lab

:class:`Session` opens and validates it, images are loaded lazily. Pixels follow the project
convention (OpenCV: integers are pixel centres, u right, v down).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.camera import Camera, read_calibration
from dapuzzo_nb.errors import InputError

from .recorder import read_sidecar

IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".jpg", ".jpeg")
SEED_MODES = ("manual", "semi-automatic", "automatic")
CALIBRATION_FILE = "calibration.toml"
_FRAME_RE = re.compile(r"^\d+$")


# --- roi.json ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Roi:
    """Polygon region of interest: ``camera`` (template camera name), ``polygon`` (n, 2) [px] (u, v),
    n ≥ 3, implicitly closed. ``roi["camera"]`` / ``roi["polygon"]`` also work (the JSON keys)."""

    camera: str
    polygon: np.ndarray

    def __getitem__(self, key):
        if key in ("camera", "polygon"):
            return getattr(self, key)
        raise KeyError(key)

    def to_json(self) -> dict:
        return {"camera": self.camera, "polygon": self.polygon.tolist()}


def _read_json(path: Path, what: str):
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{what} file unreadable: {path} ({exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _uv(value, where: str) -> tuple[float, float]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        or not all(math.isfinite(float(x)) for x in value)
    ):
        raise InputError(f"{where}: expected a pixel [u, v] of two finite numbers, got {value!r}")
    return float(value[0]), float(value[1])


def _make_roi(camera, polygon, where: str) -> Roi:
    if not isinstance(camera, str) or not camera:
        raise InputError(f"{where}: 'camera' must be a non-empty camera name, got {camera!r}")
    if isinstance(polygon, np.ndarray):
        polygon = polygon.tolist()
    if not isinstance(polygon, (list, tuple)):
        raise InputError(f"{where}: 'polygon' must be a list of [u, v] pixels")
    pts = np.array([_uv(p, f"{where}: polygon vertex {i}") for i, p in enumerate(polygon)], float).reshape(-1, 2)
    if len(pts) < 3:
        raise InputError(f"{where}: the ROI polygon needs at least 3 vertices, got {len(pts)}")
    x, y = pts[:, 0], pts[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    if area <= 0.0:
        raise InputError(f"{where}: the ROI polygon is empty (zero area)")
    pts.setflags(write=False)
    return Roi(camera, pts)


def load_roi(path) -> Roi:
    """Read ``roi.json`` = ``{"camera": name, "polygon": [[u, v], ...]}`` (template pixels)."""
    path = Path(path)
    data = _read_json(path, "ROI")
    if not isinstance(data, dict) or "camera" not in data or "polygon" not in data:
        raise InputError(f'{path}: expected {{"camera": name, "polygon": [[u, v], ...]}}')
    return _make_roi(data["camera"], data["polygon"], str(path))


def save_roi(path, camera: str, polygon) -> Path:
    """Write ``roi.json`` for template camera ``camera`` and polygon (n, 2) [px]; validated first."""
    path = Path(path)
    roi = _make_roi(camera, polygon, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(roi.to_json(), indent=1) + "\n", encoding="utf-8")
    return path


# --- seeds.json -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Seeds:
    """Seed points: ``mode`` (manual / semi-automatic / automatic), ``template`` camera, ``ids`` (n,) int,
    ``points`` {camera: (n, 2) [px]} with NaN rows where a camera's position is not given.
    The template's positions are always given. ``seeds["mode"]`` etc. also work (the JSON keys)."""

    mode: str
    template: str
    ids: np.ndarray
    points: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, key):
        if key in ("mode", "template", "points", "ids"):
            return getattr(self, key)
        raise KeyError(key)

    def given(self, camera: str) -> np.ndarray:
        """Boolean mask (n,) of the seeds whose position in ``camera`` is given."""
        if camera not in self.points:
            return np.zeros(len(self.ids), bool)
        return np.isfinite(self.points[camera]).all(axis=1)

    def to_json(self) -> dict:
        pts = []
        for i, k in enumerate(self.ids):
            p = {"id": int(k)}
            for cam, arr in self.points.items():
                if np.isfinite(arr[i]).all():
                    p[cam] = [float(arr[i, 0]), float(arr[i, 1])]
            pts.append(p)
        return {"mode": self.mode, "template": self.template, "points": pts}


def _make_seeds(mode, template, ids, points: dict, where: str) -> Seeds:
    if mode not in SEED_MODES:
        raise InputError(f"{where}: 'mode' must be one of {', '.join(SEED_MODES)}, got {mode!r}")
    if not isinstance(template, str) or not template:
        raise InputError(f"{where}: 'template' must be a camera name, got {template!r}")
    ids = np.asarray(ids, dtype=np.int64)
    if len(set(ids.tolist())) != len(ids):
        raise InputError(f"{where}: seed ids must be unique")
    if template not in points or len(ids) == 0:
        raise InputError(f"{where}: no seed points in the template camera {template!r}")
    n = len(ids)
    out = {}
    for cam, arr in points.items():
        a = np.asarray(arr, float).reshape(-1, 2)
        if len(a) != n:
            raise InputError(f"{where}: camera {cam!r} has {len(a)} seed positions for {n} seeds")
        if np.isinf(a).any() or (np.isnan(a).any(axis=1) != np.isnan(a).all(axis=1)).any():
            raise InputError(f"{where}: camera {cam!r} has a partly given or infinite seed position")
        a.setflags(write=False)
        out[cam] = a
    if not np.isfinite(out[template]).all():
        missing = ids[~np.isfinite(out[template]).all(axis=1)].tolist()
        raise InputError(f"{where}: seeds {missing[:5]} lack a position in the template camera {template!r}")
    ids.setflags(write=False)
    return Seeds(mode, template, ids, out)


def load_seeds(path) -> Seeds:
    """Read ``seeds.json`` = ``{"mode": ..., "template": name, "points": [{"id": k, "<camera>": [u, v], ...}]}``."""
    path = Path(path)
    data = _read_json(path, "seeds")
    if not isinstance(data, dict) or not {"mode", "template", "points"} <= set(data):
        raise InputError(f'{path}: expected {{"mode", "template", "points"}} keys')
    raw = data["points"]
    if not isinstance(raw, list):
        raise InputError(f'{path}: \'points\' must be a list of {{"id": k, "<camera>": [u, v]}}')
    cams: list[str] = []
    for p in raw:
        if not isinstance(p, dict) or "id" not in p:
            raise InputError(f"{path}: every seed needs an integer 'id', got {p!r}")
        cams += [k for k in p if k != "id" and k not in cams]
    ids = []
    pts = {c: np.full((len(raw), 2), np.nan) for c in cams}
    for i, p in enumerate(raw):
        k = p["id"]
        if not isinstance(k, int) or isinstance(k, bool):
            raise InputError(f"{path}: seed id must be an integer, got {k!r}")
        ids.append(k)
        for c in cams:
            if c in p and p[c] is not None:
                pts[c][i] = _uv(p[c], f"{path}: seed {k} camera {c!r}")
    return _make_seeds(data["mode"], data["template"], ids, pts, str(path))


def save_seeds(path, template: str, points_by_camera: dict, *, mode: str = "manual", ids=None) -> Path:
    """Write ``seeds.json``. ``points_by_camera``: {camera: (n, 2) [px]}, NaN rows = not given;
    the template camera's n positions must all be given. ``ids`` default 0..n−1."""
    path = Path(path)
    if template not in points_by_camera:
        raise InputError(f"{path}: no seed points in the template camera {template!r}")
    n = len(np.asarray(points_by_camera[template], float).reshape(-1, 2))
    seeds = _make_seeds(mode, template, np.arange(n) if ids is None else ids, points_by_camera, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(seeds.to_json(), indent=1) + "\n", encoding="utf-8")
    return path


# --- images -----------------------------------------------------------------------------------------
def read_image(path, grey: bool = True, dtype=np.float64) -> np.ndarray:
    """Read an image file: (h, w) grey or (h, w, 3) RGB; grey levels as stored (0–255 or 0–65535).

    ``dtype=None`` keeps the file's integer type. Colour is converted to grey by OpenCV's
    luminance weights (0.299 R + 0.587 G + 0.114 B); an alpha channel is dropped. The file is read as bytes
    by Python and decoded by OpenCV from memory, so any path the file system allows works (OpenCV's own path
    handling fails on names that are not valid UTF-8).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image file not found: {path}")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"image file unreadable: {path} ({exc.strerror or exc})") from None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None or img.size == 0:
        raise InputError(f"image file unreadable or corrupt: {path}")
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: only 8- and 16-bit images are supported, got {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[..., :3]
        elif img.shape[2] == 1:
            img = img[..., 0]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if grey else img[..., ::-1]
    elif not grey:
        img = np.repeat(img[..., None], 3, axis=2)
    img = np.ascontiguousarray(img)
    return img if dtype is None else img.astype(dtype)


def write_image(session_dir, camera_name: str, frame: int, image) -> Path:
    """Write ``images/<camera>/<frame:06d>.png`` (uint8 or uint16, grey (h, w) or RGB (h, w, 3))."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"write_image: image must be uint8 or uint16, got {img.dtype}")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise InputError(f"write_image: expected (h, w) or (h, w, 3), got {img.shape}")
    if int(frame) != frame or frame < 0:
        raise InputError(f"write_image: frame must be a non-negative integer, got {frame!r}")
    path = Path(session_dir) / "images" / camera_name / f"{int(frame):06d}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img[..., ::-1] if img.ndim == 3 else img):
        raise InputError(f"could not write image {path}")
    return path


def _image_size(path: Path) -> tuple[int, int]:
    """(w, h) from the file header (Pillow, lazy) without decoding; InputError if unreadable."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise InputError(f"image file unreadable or corrupt: {path} ({exc})") from None


# --- the session --------------------------------------------------------------------------------------
class Session:
    """An opened session folder; see the module docstring and docs/formats.md.

    Attributes: ``path``; ``cameras`` (list of :class:`Camera` in calibration order, empty when not
    calibrated); ``calibrated``; ``camera_names``; ``frames`` (sorted ints common to all cameras);
    ``reference_dir`` / ``truth_dir`` (Path or None); ``incomplete_frames``: frame → the cameras that lack it
    (empty unless opened with ``incomplete="keep"``).
    """

    def __init__(self, path, cameras, camera_names, frames, files, *, ignored_folders=(), incomplete_frames=None):
        self.path = Path(path)
        self.cameras: list[Camera] = list(cameras)
        self.calibrated = bool(self.cameras)
        self.camera_names: list[str] = list(camera_names)
        self.frames: list[int] = list(frames)
        self._files: dict[tuple[str, int], Path] = dict(files)
        self.ignored_folders = tuple(ignored_folders)
        self.incomplete_frames: dict[int, tuple[str, ...]] = dict(incomplete_frames or {})

    # --- opening -------------------------------------------------------------------------------
    @classmethod
    def open(cls, path, *, check_sizes: str = "first", incomplete: str = "error") -> Session:
        """Open and validate a session folder.

        check_sizes: "first" (default) compares the first frame of every camera with the calibration
        image size, "all" every image header, "none" nothing at open (sizes are still checked on load).
        Raises InputError naming the folder/file for a missing folder, a camera folder missing,
        misnamed or duplicated frame files, frames missing in some cameras, image sizes different
        from the calibration, unreadable images.
        incomplete: "error" (default) refuses frames missing in some cameras; "keep" opens the session with the
        frames common to all cameras and lists the others in ``incomplete_frames`` (a sequence measurement
        reports them per frame).
        """
        if check_sizes not in ("first", "all", "none"):
            raise InputError(f"check_sizes must be 'first', 'all' or 'none', got {check_sizes!r}")
        if incomplete not in ("error", "keep"):
            raise InputError(f"incomplete must be 'error' or 'keep', got {incomplete!r}")
        root = Path(path)
        if not root.is_dir():
            raise InputError(f"session folder not found: {root}")
        images = root / "images"
        if not images.is_dir():
            raise InputError(f"session {root}: no images/ folder")
        calib = root / CALIBRATION_FILE
        cameras = read_calibration(calib) if calib.exists() else []
        folders = sorted(p.name for p in images.iterdir() if p.is_dir() and not p.name.startswith("."))
        if cameras:
            names = [c.name for c in cameras]
            for n in names:
                if not (images / n).is_dir():
                    raise InputError(f"session {root}: camera {n!r} of {calib.name} has no image folder {images / n}")
            ignored = [f for f in folders if f not in names]
        else:
            names, ignored = folders, []
            if not names:
                raise InputError(f"session {root}: no camera folders in {images}")
        files: dict[tuple[str, int], Path] = {}
        per_cam: dict[str, set[int]] = {}
        for n in names:
            frames = set()
            for f in sorted((images / n).iterdir()):
                if f.name.startswith(".") or not f.is_file() or f.suffix.lower() not in IMAGE_EXTENSIONS:
                    continue
                if not _FRAME_RE.match(f.stem):
                    raise InputError(f"image file {f}: name must be the frame number, e.g. 000001{f.suffix}")
                k = int(f.stem)
                if k in frames:
                    raise InputError(
                        f"image folder {images / n}: frame {k} given twice ({files[(n, k)].name}, {f.name})"
                    )
                frames.add(k)
                files[(n, k)] = f
            if not frames:
                raise InputError(f"image folder {images / n}: no images (.png, .tif, .jpg)")
            per_cam[n] = frames
        all_frames = set().union(*per_cam.values())
        lacking: dict[int, tuple[str, ...]] = {}
        for n in names:
            missing = sorted(all_frames - per_cam[n])
            if missing and incomplete == "keep":
                for k in missing:
                    lacking[k] = (*lacking.get(k, ()), n)
            elif missing:
                shown = ", ".join(f"{k:06d}" for k in missing[:5]) + (" ..." if len(missing) > 5 else "")
                raise InputError(
                    f"image folder {images / n}: frames missing that other cameras have: {shown} ({len(missing)} "
                    "in all)"
                )
        frames = sorted(all_frames - set(lacking))
        if not frames:
            raise InputError(f"session {root}: no frame is in every camera's image folder")
        s = cls(root, cameras, names, frames, files, ignored_folders=ignored, incomplete_frames=lacking)
        if check_sizes != "none":
            todo = frames[:1] if check_sizes == "first" else frames
            for n in names:
                for k in todo:
                    size = _image_size(files[(n, k)])
                    s._check_size(n, files[(n, k)], size)
        return s

    # --- access --------------------------------------------------------------------------------
    def camera(self, name: str) -> Camera:
        """The calibrated :class:`Camera` named ``name``."""
        if not self.calibrated:
            raise InputError(f"session {self.path}: not calibrated (no {CALIBRATION_FILE})")
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"session {self.path}: no camera {name!r}; cameras: {', '.join(self.camera_names)}")

    def image_path(self, camera_name: str, frame: int) -> Path:
        if camera_name not in self.camera_names:
            raise InputError(f"session {self.path}: no camera {camera_name!r}; cameras: {', '.join(self.camera_names)}")
        try:
            return self._files[(camera_name, int(frame))]
        except KeyError:
            raise InputError(f"session {self.path}: no frame {frame} for camera {camera_name!r}") from None

    def image(self, camera_name: str, frame: int, grey: bool = True, dtype=np.float64) -> np.ndarray:
        """Load one image (lazily, from disk each call): (h, w) grey or (h, w, 3) RGB, grey levels as stored."""
        path = self.image_path(camera_name, frame)
        img = read_image(path, grey=grey, dtype=dtype)
        self._check_size(camera_name, path, (img.shape[1], img.shape[0]))
        return img

    def _check_size(self, camera_name: str, path: Path, size_wh) -> None:
        if not self.calibrated:
            return
        cam = self.camera(camera_name)
        if tuple(size_wh) != tuple(cam.size):
            raise InputError(
                f"image file {path}: size {size_wh[0]}x{size_wh[1]} differs from the calibration of camera "
                f"{camera_name!r} ({cam.size[0]}x{cam.size[1]})"
            )

    @property
    def roi_path(self) -> Path:
        return self.path / "roi.json"

    @property
    def seeds_path(self) -> Path:
        return self.path / "seeds.json"

    def roi(self) -> Roi | None:
        """The parsed ``roi.json`` (camera checked against the session) or None when absent."""
        if not self.roi_path.exists():
            return None
        roi = load_roi(self.roi_path)
        if roi.camera not in self.camera_names:
            raise InputError(
                f"{self.roi_path}: camera {roi.camera!r} is not in the session ({', '.join(self.camera_names)})"
            )
        return roi

    def seeds(self) -> Seeds | None:
        """The parsed ``seeds.json`` (cameras checked against the session) or None when absent."""
        if not self.seeds_path.exists():
            return None
        seeds = load_seeds(self.seeds_path)
        unknown = [c for c in seeds.points if c not in self.camera_names]
        if unknown:
            raise InputError(
                f"{self.seeds_path}: cameras {unknown} are not in the session ({', '.join(self.camera_names)})"
            )
        return seeds

    @property
    def reference_dir(self) -> Path | None:
        p = self.path / "reference"
        return p if p.is_dir() else None

    @property
    def truth_dir(self) -> Path | None:
        p = self.path / "truth"
        return p if p.is_dir() else None

    @property
    def frame_rate_hz(self) -> float | None:
        """The sequence's frame rate from ``calibration.toml`` ``[metadata] frame_rate_hz`` (docs/formats.md), None
        when the session does not give one. Not a positive number: InputError naming the file and field."""
        import tomllib

        path = self.path / CALIBRATION_FILE
        rate = None
        if path.is_file():
            try:
                meta = tomllib.loads(path.read_text(encoding="utf-8")).get("metadata", {})
            except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
                meta = {}  # read_calibration reports a broken file where the cameras are needed
            rate = meta.get("frame_rate_hz") if isinstance(meta, dict) else None
        if rate is None:
            return self._imported_frame_rate_hz()
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
            raise InputError(f"{path}: [metadata] frame_rate_hz = {rate!r}: must be a positive number of frames per s")
        return float(rate)

    def _imported_frame_rate_hz(self) -> float | None:
        """The frame rate of the videos ``dapuzzo import`` read into this session (``acquisition.json``: the
        containers' fps, doubled for ``--fields both``), when every imported camera has the same; else None."""
        rates = set()
        for run in read_sidecar(self.path).get("runs", []):
            if not isinstance(run, dict) or run.get("kind") != "video":
                continue
            per_field = 2.0 if run.get("fields") == "both" else 1.0
            for cam in run.get("cameras", []):
                fps = cam.get("fps") if isinstance(cam, dict) else None
                if isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0:
                    rates.add(round(float(fps) * per_field, 6))
        return rates.pop() if len(rates) == 1 else None

    def describe(self) -> str:
        """A text summary (``dapuzzo info``): cameras, frames, calibration, optional files."""
        lines = [f"session {self.path}"]
        if self.calibrated:
            lines.append(f"calibration: {CALIBRATION_FILE}, {len(self.cameras)} cameras")
        else:
            lines.append("calibration: none (unconstrained mode: no epipolar geometry, no 3-D)")
        n = len(self.frames)
        span = f"{self.frames[0]:06d} … {self.frames[-1]:06d}" if n > 1 else f"{self.frames[0]:06d}"
        gaps = (self.frames[-1] - self.frames[0] + 1) - n
        lines.append(f"frames: {n} ({span}{f', {gaps} gaps' if gaps else ''})")
        for name in self.camera_names:
            ext = sorted({self._files[(name, k)].suffix.lower() for k in self.frames})
            if self.calibrated:
                c = self.camera(name)
                lines.append(
                    f"  {name}: {c.size[0]}x{c.size[1]} px, c = {c.c_mm:.3f} mm, pixel {c.pixel_mm[0] * 1000:.2f}x"
                    f"{c.pixel_mm[1] * 1000:.2f} um, centre "
                    f"({', '.join(f'{v:.1f}' for v in c.projection_centre_mm)}) mm, "
                    f"images {'/'.join(ext)}"
                )
            else:
                lines.append(f"  {name}: images {'/'.join(ext)}")
        if self.ignored_folders:
            lines.append(f"ignored image folders (not in the calibration): {', '.join(self.ignored_folders)}")
        roi = self.roi()
        lines.append(f"roi.json: {len(roi.polygon)}-vertex polygon in {roi.camera!r}" if roi else "roi.json: none")
        seeds = self.seeds()
        lines.append(
            f"seeds.json: {len(seeds)} {seeds.mode} seeds, template {seeds.template!r}" if seeds else "seeds.json: none"
        )
        for label, d in (("reference/", self.reference_dir), ("truth/", self.truth_dir)):
            lines.append(f"{label} {sum(1 for p in d.rglob('*') if p.is_file())} files" if d else f"{label} none")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (
            f"Session({str(self.path)!r}, cameras={self.camera_names}, frames={len(self.frames)}, "
            f"calibrated={self.calibrated})"
        )
