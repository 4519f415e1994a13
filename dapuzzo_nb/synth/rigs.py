"""Camera rigs of the thesis as presets for the synthetic lab (section 6.1, appendix B, section 7.7.1).

Object frame of every rig: millimetres, Z up, the object (head or body) near the origin facing −Y,
the cameras on the −Y side. The distortion values are those of typical machine-vision lenses of the
focal lengths named in the thesis (a 16 mm c-mount lens shows ≈ 1.5 px radial distortion in the
corners of a 1/3" sensor); they are part of the preset so that a calibration must recover them.

- ``validation-triplet``: three progressive-scan 640×480 cameras, 7.4 µm pixels, 16 mm lenses, a system
  about 1 m wide at ≈ 1.1 m from the dummy head (section 6.1, fig. 6.1, appendix B). Ground sampling
  ≈ 0.5 mm per pixel, as the thesis's 0.5 mm point spacing (section 6.3.2).
- ``face-five``: the five-camera face rig of appendix B (cameras 1, 3, 5 raised on sockets).
- ``walking-pair``: two interlaced 768×576 CCIR cameras processed as 768×288 odd fields (section 7.7.1),
  8 mm lenses, ≈ 5 m from a walking person.
- ``baseball-triplet``: three 640×480 progressive-scan cameras in a triangle (bottom, left, right),
  8 mm lenses, ≈ 3 m from the upper body (section 7.7.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dapuzzo_nb.camera import Camera, look_at_rotation
from dapuzzo_nb.errors import InputError

RIG_NAMES = ("validation-triplet", "face-five", "walking-pair", "baseball-triplet")


@dataclass(frozen=True)
class RigSpec:
    """Description of a preset: camera names, centres [mm], a common target [mm], sensor and lens."""

    name: str
    camera_names: tuple[str, ...]
    centres_mm: tuple[tuple[float, float, float], ...]
    target_mm: tuple[float, float, float]
    size: tuple[int, int]
    pixel_mm: tuple[float, float]
    c_mm: float
    description: str


_SPECS = {
    "validation-triplet": RigSpec(
        "validation-triplet",
        ("left", "centre", "right"),
        ((-430.0, -1020.0, -20.0), (0.0, -1100.0, 110.0), (430.0, -1020.0, -20.0)),
        (0.0, 0.0, 10.0),
        (640, 480),
        (0.0074, 0.0074),
        16.0,
        "3 x DragonFly 640x480, 7.4 um pixels, 16 mm lenses, ~1 m wide (thesis 6.1, app. B)",
    ),
    "face-five": RigSpec(
        "face-five",
        ("cam1", "cam2", "cam3", "cam4", "cam5"),
        (
            (-500.0, -900.0, 60.0),
            (-260.0, -1040.0, -50.0),
            (0.0, -1090.0, 70.0),
            (260.0, -1040.0, -50.0),
            (500.0, -900.0, 60.0),
        ),
        (0.0, 0.0, 10.0),
        (640, 480),
        (0.0074, 0.0074),
        16.0,
        "5 x DragonFly 640x480, 16 mm lenses, cameras 1, 3, 5 raised (thesis app. B, fig. B.2)",
    ),
    "walking-pair": RigSpec(
        "walking-pair",
        ("left", "right"),
        ((-800.0, -5000.0, 200.0), (800.0, -5000.0, 200.0)),
        (0.0, 0.0, 0.0),
        (768, 288),
        (0.00833, 0.01667),
        8.0,
        "2 interlaced CCIR cameras 768x576, odd fields only -> 768x288 (thesis 7.7.1)",
    ),
    "baseball-triplet": RigSpec(
        "baseball-triplet",
        ("bottom", "left", "right"),
        ((0.0, -3000.0, -600.0), (-900.0, -2900.0, 350.0), (900.0, -2900.0, 350.0)),
        (0.0, 0.0, 200.0),
        (640, 480),
        (0.0074, 0.0074),
        8.0,
        "3 progressive-scan 640x480 cameras in a triangle: bottom, left, right (thesis 7.7.1)",
    ),
}


def rig_spec(name: str) -> RigSpec:
    try:
        return _SPECS[name]
    except KeyError:
        raise InputError(f"unknown rig {name!r}; known rigs: {', '.join(RIG_NAMES)}") from None


def rig(name: str, *, distortion: bool = True, seed: int = 7, scale: float = 1.0) -> list[Camera]:
    """The cameras of a preset rig.

    ``distortion``: apply lens distortion and small interior-orientation offsets (seeded, reproducible).
    ``scale``: image size factor for fast unit tests (e.g. 0.5 → 320×240 with 2× larger pixels; the
    geometry and field of view stay the same).
    """
    spec = rig_spec(name)
    rng = np.random.default_rng(seed)
    w = int(round(spec.size[0] * scale))
    h = int(round(spec.size[1] * scale))
    px = spec.pixel_mm[0] * spec.size[0] / w
    py = spec.pixel_mm[1] * spec.size[1] / h
    half_diag = 0.5 * np.hypot(spec.size[0] * spec.pixel_mm[0], spec.size[1] * spec.pixel_mm[1])
    cams = []
    for cname, centre in zip(spec.camera_names, spec.centres_mm):
        R = look_at_rotation(centre, spec.target_mm, up=(0.0, 0.0, 1.0))
        kw = {}
        if distortion:
            # ~1.5 px of radial distortion in the corner, small decentring, affinity, shear
            k1 = -(1.2 + 0.4 * rng.random()) * spec.pixel_mm[0] / half_diag**3
            kw = dict(
                xh_mm=float(rng.normal(0, 8 * spec.pixel_mm[0])),
                yh_mm=float(rng.normal(0, 8 * spec.pixel_mm[0])),
                k1=float(k1),
                k2=float(-0.05 * k1 / half_diag**2),
                k3=0.0,
                p1=float(rng.normal(0, 1.5e-5)),
                p2=float(rng.normal(0, 1.5e-5)),
                sc=float(1.0 + rng.normal(0, 2e-4)),
                sh=float(rng.normal(0, 1e-4)),
            )
        c = spec.c_mm * (1.0 + (0.002 * rng.standard_normal() if distortion else 0.0))
        cams.append(Camera(cname, (w, h), c, (px, py), np.array(centre), R, **kw))
    return cams


def projector(name: str = "validation-triplet") -> Camera:
    """Slide projector of the rig (section 5.4 / 6.1) as a pinhole 'camera' projecting a 1024×768 slide."""
    spec = rig_spec(name)
    centres = np.array(spec.centres_mm)
    centre = centres.mean(axis=0) + np.array([60.0, -80.0, -180.0])
    R = look_at_rotation(centre, spec.target_mm, up=(0.0, 0.0, 1.0))
    dist = np.linalg.norm(np.asarray(spec.target_mm) - centre)
    # slide covers ~1.6x the camera field of view at the object
    fov_w = spec.size[0] * spec.pixel_mm[0] / spec.c_mm * np.linalg.norm(centres[0] - spec.target_mm) * 1.6
    pixel = 0.01
    c = 1024 * pixel * dist / fov_w
    return Camera("projector", (1024, 768), float(c), (pixel, pixel), centre, R)
