"""``calibration.toml``: the anipose / Pose2Sim / caliscope calibration file, thesis extras kept.

One table per camera with the shared keys ``name``, ``size`` [w, h], ``matrix`` (3×3),
``distortions`` [k1, k2, p1, p2, k3], ``rotation`` (Rodrigues vector, world → camera),
``translation`` (world → camera, mm) and ``fisheye``; the thesis parameters (camera constant,
principal point, pixel size, Brown k1 k2 k3 p1 p2 in mm units, affinity ``sc`` and shear ``sh``) go in a
sub-table ``[cam_N.thesis]`` that other tools ignore. When the sub-table is present it is read
exactly; otherwise the OpenCV keys are converted (see :mod:`dapuzzo_nb.camera.opencv`).
A ``[metadata]`` table carries free-form information; its ``units`` ("mm", "cm", "m") is the unit of the
OpenCV ``translation`` (the thesis keys are in mm by name).

Reading checks every field (shape, finiteness, sign) and raises :class:`CalibrationError` naming the file, the
table and the key (e.g. ``[cam_0.thesis] pixel_mm``), and checks the units against the geometry: two cameras
whose projection centres are closer than :data:`MIN_CAMERA_SEPARATION_MM` (or than their camera constant, when the
thesis sub-table gives it) cannot exist, which is what translations in metres read as millimetres look like.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import write_text_atomic

from .model import Camera
from .opencv import from_opencv, opencv_skew_residual_px, to_opencv

THESIS_KEYS = ("c_mm", "xh_mm", "yh_mm", "pixel_mm", "k1", "k2", "k3", "p1", "p2", "sc", "sh")


class CalibrationError(InputError):
    """A calibration file that cannot be read or is inconsistent; the message names the file."""


class ConversionWarning(UserWarning):
    """A conversion between camera models that is not exact; the message gives the residual in px."""


#: no two real cameras have their projection centres closer than this [mm] (lens barrels are wider; a phone's
#: dual camera is about 10 mm apart): a smaller distance means a wrong length unit
MIN_CAMERA_SEPARATION_MM = 3.0

_UNIT_TO_MM = {
    "mm": 1.0,
    "millimeter": 1.0,
    "millimetre": 1.0,
    "cm": 10.0,
    "m": 1000.0,
    "meter": 1000.0,
    "metre": 1000.0,
}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise CalibrationError(f"non-finite value {f} cannot be written")
        return repr(f)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)) + "]"
    raise CalibrationError(f"cannot write value of type {type(v).__name__} to TOML")


def _toml_string(v: str) -> str:
    out = []
    for ch in v:
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_key(k) -> str:
    k = str(k)
    if k and all(ch.isascii() and (ch.isalnum() or ch in "_-") for ch in k):
        return k
    return _toml_string(k)


def _write_table(lines: list[str], name: str, table: dict) -> None:
    lines.append(f"[{name}]")
    subtables = []
    for k, v in table.items():
        if isinstance(v, dict):
            subtables.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    lines.append("")
    for k, v in subtables:
        _write_table(lines, f"{name}.{_toml_key(k)}", v)


def write_calibration(path, cameras, metadata: dict | None = None) -> Path:
    """Write cameras to ``calibration.toml`` (anipose layout + ``thesis`` sub-tables)."""
    path = Path(path)
    cameras = list(cameras)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{path}: duplicate camera names {names}")
    lines: list[str] = []
    for i, cam in enumerate(cameras):
        ocv = to_opencv(cam)
        if cam.sh != 0.0:
            warnings.warn(
                f"camera {cam.name!r}: the shear sh={cam.sh:.3g} rad is written as the skew K[0,1]; OpenCV and "
                f"anipose ignore it (up to {opencv_skew_residual_px(cam, n=2000):.3g} px); dapuzzo_nb reads it exactly",
                ConversionWarning,
                stacklevel=2,
            )
        table = {
            "name": cam.name,
            "size": list(cam.size),
            "matrix": ocv.K.tolist(),
            "distortions": ocv.dist.tolist(),
            "rotation": ocv.rvec.tolist(),
            "translation": ocv.t.tolist(),
            "fisheye": False,
            "thesis": {
                "c_mm": cam.c_mm,
                "xh_mm": cam.xh_mm,
                "yh_mm": cam.yh_mm,
                "pixel_mm": list(cam.pixel_mm),
                "k1": cam.k1,
                "k2": cam.k2,
                "k3": cam.k3,
                "p1": cam.p1,
                "p2": cam.p2,
                "sc": cam.sc,
                "sh": cam.sh,
                "projection_centre_mm": cam.projection_centre_mm.tolist(),
                "rotation_matrix": cam.rotation.tolist(),
            },
        }
        if cam.extra:
            table["extra"] = dict(cam.extra)
        _write_table(lines, f"cam_{i}", table)
    meta = {"adjusted": False, "error": 0.0, "units": "mm", "written_by": "dapuzzo_nb"}
    meta.update(metadata or {})
    _write_table(lines, "metadata", meta)
    write_text_atomic(path, "\n".join(lines))
    return path


def read_calibration(path, *, check_units: bool = True) -> list[Camera]:
    """Read ``calibration.toml`` → list of :class:`Camera` (file order).

    Raises :class:`CalibrationError` naming the file, table and key for a missing, malformed or impossible field,
    and (``check_units``) for camera distances that make no sense in the declared unit (see the module docstring).
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"calibration file not found: {path}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not a valid TOML file ({exc})") from None
    meta = data.get("metadata", {})
    if not isinstance(meta, dict):
        raise CalibrationError(f"{path}: [metadata] must be a table")
    unit = str(meta.get("units", "mm")).lower()
    if unit not in _UNIT_TO_MM:
        raise CalibrationError(f"{path}: unknown length unit {unit!r} in [metadata] units (use mm, cm or m)")
    cams, thesis_c = [], []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        try:
            cam = _camera_from_table(key, table, _UNIT_TO_MM[unit])
        except _FieldError as exc:
            raise CalibrationError(f"{path}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:  # InputError of the camera model included
            raise CalibrationError(f"{path}: camera table [{key}] is invalid: {exc}") from None
        cams.append(cam)
        thesis_c.append(cam.c_mm if isinstance(table.get("thesis"), dict) else 0.0)
    if not cams:
        raise CalibrationError(f"{path}: no camera tables found")
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{path}: duplicate camera names {names}")
    if check_units:
        msg = unit_problem(cams, unit, thesis_c)
        if msg:
            raise CalibrationError(f"{path}: {msg}")
    return cams


def unit_problem(cameras, unit: str = "mm", camera_constants_mm=None) -> str | None:
    """A message when the cameras' projection centres are closer than any two real cameras can be (the larger of
    :data:`MIN_CAMERA_SEPARATION_MM` and the pair's camera constants ``camera_constants_mm``, when known), else
    None. Coincident centres (0 mm) are not a unit problem and pass."""
    cams = list(cameras)
    if len(cams) < 2:
        return None
    cc = list(camera_constants_mm) if camera_constants_mm is not None else [0.0] * len(cams)
    X = np.array([c.projection_centre_mm for c in cams])
    worst = None
    for i in range(len(cams)):
        for j in range(i + 1, len(cams)):
            d = float(np.linalg.norm(X[i] - X[j]))
            floor = max(MIN_CAMERA_SEPARATION_MM, cc[i], cc[j])
            if 0.0 < d < floor and (worst is None or d / floor < worst[0]):
                worst = (d / floor, i, j, d, floor)
    if worst is None:
        return None
    _, i, j, d, floor = worst
    factor = _UNIT_TO_MM[unit]
    guess = next((u for u in ("m", "cm") if _UNIT_TO_MM[u] > factor and d * _UNIT_TO_MM[u] / factor >= floor), None)
    hint = (
        f'the translations seem to be in {guess!r}, not {unit!r}: set [metadata] units = "{guess}"'
        if guess
        else "check the length unit of the translations ([metadata] units)"
    )
    return (
        f"cameras {cams[i].name!r} and {cams[j].name!r} are {d:.3g} mm apart with [metadata] units = {unit!r}, "
        f"closer than any two real cameras can be (< {floor:.3g} mm): {hint}"
    )


class _FieldError(ValueError):
    """A bad field of a camera table; the message names the table and the key."""


def _get(t: dict, where: str, key: str, default=None, required: bool = True):
    if key in t:
        return t[key]
    if required and default is None:
        raise _FieldError(f"[{where}] {key}: missing")
    return default


def _numbers(t: dict, where: str, key: str, shape, *, default=None, positive: bool = False, required: bool = True):
    """Field ``key`` of table ``where`` as a finite float array of ``shape`` (None: any length >= 1)."""
    v = _get(t, where, key, default, required)
    if v is None:
        return None
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise _FieldError(f"[{where}] {key}: expected numbers, got {v!r}") from None
    if shape is not None and a.shape != tuple(shape):
        want = "a number" if shape == () else f"{'x'.join(map(str, shape))} numbers"
        got = f"{a.size} value{'s' if a.size != 1 else ''}" if a.ndim <= 1 else f"shape {a.shape}"
        raise _FieldError(f"[{where}] {key}: expected {want}, got {v!r} ({got})")
    if not np.isfinite(a).all():
        raise _FieldError(f"[{where}] {key}: non-finite value in {v!r}")
    if positive and not (a > 0).all():
        raise _FieldError(f"[{where}] {key}: must be > 0, got {v!r}")
    return a


def _camera_from_table(key: str, t: dict, to_mm: float = 1.0) -> Camera:
    """One camera table; ``to_mm`` scales the OpenCV ``translation`` (the thesis keys are in mm by name)."""
    name = str(t.get("name", key))
    size = _numbers(t, key, "size", (2,), positive=True)
    if (size != np.round(size)).any() or (size < 2).any():
        raise _FieldError(f"[{key}] size: expected [width, height] in pixels (integers >= 2), got {t['size']!r}")
    size = (int(size[0]), int(size[1]))
    if t.get("fisheye", False):
        raise _FieldError(f"[{key}] fisheye: fisheye cameras are not supported by the thesis model")
    extra = t.get("extra", {})
    if not isinstance(extra, dict):
        raise _FieldError(f"[{key}] extra: must be a table")
    extra = dict(extra)
    th = t.get("thesis")
    if th is not None:
        if not isinstance(th, dict):
            raise _FieldError(f"[{key}] thesis: must be a table")
        w = f"{key}.thesis"
        rot_m = _numbers(th, w, "rotation_matrix", (3, 3), required=False)
        X0 = _numbers(th, w, "projection_centre_mm", (3,), required=False)
        if rot_m is None or X0 is None:
            import cv2

            Rcv = cv2.Rodrigues(_numbers(t, key, "rotation", (3,)).reshape(3, 1))[0]
            tt = _numbers(t, key, "translation", (3,)) * to_mm
            rot_m = (np.diag([1.0, -1.0, -1.0]) @ Rcv).T
            X0 = -Rcv.T @ tt
        elif np.abs(rot_m.T @ rot_m - np.eye(3)).max() > 1e-6 or np.linalg.det(rot_m) < 0:
            raise _FieldError(f"[{w}] rotation_matrix: not a rotation (orthonormal, det +1)")
        px = _numbers(th, w, "pixel_mm", (2,), positive=True)
        opt = {k: float(_numbers(th, w, k, (), default=d)) for k, d in _THESIS_DEFAULTS.items()}
        return Camera(
            name,
            size,
            float(_numbers(th, w, "c_mm", (), positive=True)),
            (float(px[0]), float(px[1])),
            np.asarray(X0, float),
            np.asarray(rot_m, float),
            **opt,
            extra=extra,
        )
    K = _numbers(t, key, "matrix", (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise _FieldError(f"[{key}] matrix: the focal lengths fx = K[0][0] and fy = K[1][1] must be > 0")
    dist = _numbers(t, key, "distortions", None, default=[0.0, 0.0, 0.0, 0.0, 0.0])
    if dist.ndim != 1 or dist.size < 4:
        raise _FieldError(
            f"[{key}] distortions: expected [k1, k2, p1, p2, k3] (4 or 5 numbers), got {t['distortions']!r}"
        )
    cam = from_opencv(
        name,
        size,
        K,
        dist,
        rvec=_numbers(t, key, "rotation", (3,)),
        t=_numbers(t, key, "translation", (3,)) * to_mm,
    )
    return cam.replace(extra=extra) if extra else cam


_THESIS_DEFAULTS = {
    "xh_mm": 0.0,
    "yh_mm": 0.0,
    "k1": 0.0,
    "k2": 0.0,
    "k3": 0.0,
    "p1": 0.0,
    "p2": 0.0,
    "sc": 1.0,
    "sh": 0.0,
}
