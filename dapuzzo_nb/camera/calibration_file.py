"""``calibration.toml``: the anipose / Pose2Sim / caliscope calibration file, thesis extras kept.

One table per camera with the shared keys ``name``, ``size`` [w, h], ``matrix`` (3×3),
``distortions`` [k1, k2, p1, p2, k3], ``rotation`` (Rodrigues vector, world → camera),
``translation`` (world → camera, mm) and ``fisheye``; the thesis parameters (camera constant,
principal point, pixel size, Brown k1 k2 k3 p1 p2 in mm units, affinity ``sc`` and shear ``sh``) go in a
sub-table ``[cam_N.thesis]`` that other tools ignore. When the sub-table is present it is read
exactly; otherwise the OpenCV keys are converted (see :mod:`dapuzzo_nb.camera.opencv`).
A ``[metadata]`` table carries free-form information.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError

from .model import Camera
from .opencv import from_opencv, opencv_skew_residual_px, to_opencv

THESIS_KEYS = ("c_mm", "xh_mm", "yh_mm", "pixel_mm", "k1", "k2", "k3", "p1", "p2", "sc", "sh")


class CalibrationError(InputError):
    """A calibration file that cannot be read or is inconsistent; the message names the file."""


class ConversionWarning(UserWarning):
    """A conversion between camera models that is not exact; the message gives the residual in px."""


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
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def read_calibration(path) -> list[Camera]:
    """Read ``calibration.toml`` → list of :class:`Camera` (file order)."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"calibration file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not a valid TOML file ({exc})") from None
    unit = str(data.get("metadata", {}).get("units", "mm")).lower()
    if unit not in _UNIT_TO_MM:
        raise CalibrationError(f"{path}: unknown length unit {unit!r} in [metadata] units (use mm, cm or m)")
    cams = []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        try:
            cams.append(_camera_from_table(key, table, _UNIT_TO_MM[unit]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: camera table [{key}] is invalid: {exc}") from None
    if not cams:
        raise CalibrationError(f"{path}: no camera tables found")
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{path}: duplicate camera names {names}")
    return cams


def _camera_from_table(key: str, t: dict, to_mm: float = 1.0) -> Camera:
    """One camera table; ``to_mm`` scales the OpenCV ``translation`` (the thesis keys are in mm by name)."""
    name = str(t.get("name", key))
    size = t["size"]
    if t.get("fisheye", False):
        raise ValueError("fisheye cameras are not supported by the thesis model")
    extra = dict(t.get("extra", {}))
    th = t.get("thesis")
    if th is not None:
        rot_m = th.get("rotation_matrix")
        X0 = th.get("projection_centre_mm")
        if rot_m is None or X0 is None:
            import cv2

            Rcv = cv2.Rodrigues(np.asarray(t["rotation"], float).reshape(3, 1))[0]
            tt = np.asarray(t["translation"], float) * to_mm
            rot_m = (np.diag([1.0, -1.0, -1.0]) @ Rcv).T
            X0 = -Rcv.T @ tt
        return Camera(
            name,
            size,
            float(th["c_mm"]),
            tuple(th["pixel_mm"]),
            np.asarray(X0, float),
            np.asarray(rot_m, float),
            xh_mm=float(th.get("xh_mm", 0.0)),
            yh_mm=float(th.get("yh_mm", 0.0)),
            k1=float(th.get("k1", 0.0)),
            k2=float(th.get("k2", 0.0)),
            k3=float(th.get("k3", 0.0)),
            p1=float(th.get("p1", 0.0)),
            p2=float(th.get("p2", 0.0)),
            sc=float(th.get("sc", 1.0)),
            sh=float(th.get("sh", 0.0)),
            extra=extra,
        )
    cam = from_opencv(
        name,
        size,
        t["matrix"],
        t.get("distortions", [0, 0, 0, 0, 0]),
        rvec=t["rotation"],
        t=np.asarray(t["translation"], float) * to_mm,
    )
    return cam.replace(extra=extra) if extra else cam
