"""Options of the surface tracking (thesis 7.5.2, 7.5.3, table C.2) and their presets.

:class:`TrackParams` holds the tracking parameters under their thesis names and, nested, the LSM options of
the temporal and the spatial LSM. :func:`track_preset` builds the table C.2 columns ("walking", "baseball")
from ``dapuzzo_nb/data/thesis/table_C.2.csv`` (one source of truth; the spatial LSM's epipolar weight from the
table C.1 column of the same name). The interpretation of every parameter is in docs/tracking.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cache

from dapuzzo_nb import thesis_tables
from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMParams
from dapuzzo_nb.matching.presets import SIGMA0_SCALES, dense_preset, sigma0_factor, used_lsm_parameters

MODES = ("reference", "frame-to-frame")
FIRST_SEARCH = ("sparse", "all")

#: the temporal LSM of the tracker (table C.2 values; the affine model of the thesis, bilinear resampling)
TRACK_LSM = LSMParams(max_sigma0=25.0, max_sigma_xy=0.25, max_shift_xy=5.0, epi_weight=0.0)


@dataclass(frozen=True)
class TrackParams:
    """Table C.2 parameters (thesis 7.5.3) and the choices of this implementation (docs/tracking.md).

    lsm: the temporal LSM (frame i → i+1 in each camera, no geometric constraint; "used LSM parameters",
    "patch size", "max sigma 0", "max sigma x,y", "max x,y"). spatial: the spatial LSM that checks the temporal
    results (template camera → the others at frame i+1, with the epipolar constraint; affine, as the thesis).
    spatial_retry: where the spatial LSM fails or disagrees, the other shape function (second order for affine,
    and back) is tried once before the camera is rejected (the affine one is biased by the surface's curvature
    between two views, the second-order one needs more pixels per parameter; docs/tracking.md); False: one
    spatial LSM, the thesis. cc_patch: cross correlation patch size [px]. first_search /
    search / large_search: search box sizes [px] at the first tracking step / with a prediction / at the second
    try. search_step: pixel step of the correlation search
    [px]. max_diff_pct: "max diff" — the spatial and the temporal result may differ by this percentage of the
    point's image motion, or by three standard deviations of their difference, whichever is larger.
    tessel: tessel size [px] of the density check; density_threshold: "density threshold" in points per tessel
    at the pixel shift ``pixel_shift`` of the surface measurements (table 7.1: 2), used as the fraction
    density_threshold · pixel_shift² / tessel² of the tessel's full density. measure_every: surface measurement
    every N frames (the refill). mode: "reference" (the temporal LSM matches the patch of the frame where the
    trajectory started, its shape carried forward; frame-to-frame where the reference no longer matches) or
    "frame-to-frame" (the thesis: frame i against i+1). first_search: "all" (every point searched in the first
    search box, the thesis) or "sparse" (a sample of points, about one per tessel, searched in the first box, the
    others predicted from the sample's image motion and searched in the small box). min_cameras: cameras a
    3-D point needs (≥ 2 rays); 1 in 2-D mode. sigma0_scale: "image" (default) multiplies ``max_sigma0`` of both
    LSMs by :func:`~dapuzzo_nb.matching.presets.sigma0_factor` of the sequence's first images (white level and
    noise; the spatial epipolar weight by its square), so that table C.2's 25 grey levels mean the same on 16-bit or
    noisier images (:meth:`for_images`); "none": as given. second_order_strain (reference mode): where the shape
    carried from a point's reference patch is strained by more than this (the largest |σᵢ − 1| of its 2×2 affine
    part, dimensionless) the temporal LSM of that point uses the second-order shape function: the affine one is
    biased where the foreshortening changes across the patch (a surface turning against the camera), by an amount
    that grows with the patch size squared and with the turn since the reference (docs/tracking.md); default 0.1
    (10 %), a documented default (0.03 / 0.05 / 0.06 / 0.1 measured); None: the affine shape function everywhere (the
    thesis).
    """

    lsm: LSMParams = field(default_factory=lambda: TRACK_LSM)
    spatial: LSMParams = field(default_factory=lambda: TRACK_LSM.replace(epi_weight=1.0))
    cc_patch: int = 13
    first_search: int = 101
    search: int = 11
    large_search: int = 21
    search_step: int = 2
    max_diff_pct: float = 10.0
    tessel: int = 10
    density_threshold: float = 23.0
    pixel_shift: int = 2
    measure_every: int = 2
    mode: str = "reference"
    first_search_mode: str = "sparse"
    min_cameras: int = 2
    min_zncc: float = 0.5
    spatial_retry: bool = True
    sigma0_scale: str = "image"
    second_order_strain: float | None = 0.1

    def replace(self, **changes) -> TrackParams:
        """A copy with changed fields; ``lsm=dict(...)`` / ``spatial=dict(...)`` change nested LSM fields."""
        for k in ("lsm", "spatial"):
            if isinstance(changes.get(k), dict):
                changes[k] = getattr(self, k).replace(**changes[k])
        return replace(self, **changes)

    def for_images(self, template_image, search_images) -> tuple[TrackParams, float]:
        """(these options for a sequence whose first images are given, factor f): with ``sigma0_scale="image"``
        ``max_sigma0`` of the temporal and the spatial LSM multiplied by f and the spatial ``epi_weight`` by f²
        (as :meth:`DenseParams.for_images <dapuzzo_nb.matching.presets.DenseParams.for_images>`), else unchanged."""
        if self.sigma0_scale == "none":
            return self, 1.0
        f = sigma0_factor(template_image, search_images)
        if f == 1.0:
            return self, f
        return self.replace(
            lsm=dict(max_sigma0=float(self.lsm.max_sigma0) * f),
            spatial=dict(
                max_sigma0=float(self.spatial.max_sigma0) * f, epi_weight=float(self.spatial.epi_weight) * f * f
            ),
        ), f

    @property
    def second_order_lsm(self) -> LSMParams:
        """The temporal LSM with the second-order shape function (see ``second_order_strain``)."""
        return self.lsm.replace(warp="quadratic")

    @property
    def density_fraction(self) -> float:
        """The density threshold as a fraction of a tessel's full density at the measurement's pixel shift."""
        full = (self.tessel / self.pixel_shift) ** 2
        return min(1.0, self.density_threshold / full)

    def validated(self) -> TrackParams:
        for name in ("cc_patch", "first_search", "search", "large_search"):
            V.integer(getattr(self, name), f"TrackParams.{name}", minimum=3, odd=True)
        if not self.search <= self.large_search <= max(self.large_search, self.first_search):
            raise InputError(f"TrackParams: search = {self.search} must be <= large_search = {self.large_search}")
        V.integer(self.search_step, "TrackParams.search_step", minimum=1)
        V.positive(self.max_diff_pct, "TrackParams.max_diff_pct")
        V.integer(self.tessel, "TrackParams.tessel", minimum=1)
        V.positive(self.density_threshold, "TrackParams.density_threshold")
        V.integer(self.pixel_shift, "TrackParams.pixel_shift", minimum=1)
        V.integer(self.measure_every, "TrackParams.measure_every", minimum=1)
        V.choice(self.mode, "TrackParams.mode", MODES)
        V.choice(self.first_search_mode, "TrackParams.first_search_mode", FIRST_SEARCH)
        V.choice(self.sigma0_scale, "TrackParams.sigma0_scale", SIGMA0_SCALES)
        if not isinstance(self.spatial_retry, bool):
            raise InputError(f"TrackParams.spatial_retry = {self.spatial_retry!r}: must be true or false")
        V.integer(self.min_cameras, "TrackParams.min_cameras", minimum=1)
        if self.second_order_strain is not None:
            V.positive(self.second_order_strain, "TrackParams.second_order_strain")
        V.number(self.min_zncc, "TrackParams.min_zncc", minimum=-1.0, maximum=1.0, strict=False)
        for k in ("lsm", "spatial"):
            p = getattr(self, k)
            if not isinstance(p, LSMParams):
                raise InputError(f"TrackParams.{k}: expected LSMParams, got {type(p).__name__}")
            p.validated()
        return self


@cache
def _c2_presets() -> dict[str, TrackParams]:
    out = {}
    for col, p in thesis_tables.printed("C.2").items():
        lsm = TRACK_LSM.replace(
            patch=int(p["patch size x y [pixels]"]),
            max_sigma0=float(p["max sigma 0"]),
            max_sigma_xy=float(p["max sigma x y"]),
            max_shift_xy=float(p["max x y [pixels]"]),
            **used_lsm_parameters(p["used LSM parameters"]),
        )
        epi = dense_preset(col).lsm.epi_weight  # the matching column of the same name (table C.1)
        out[col.lower()] = TrackParams(
            lsm=lsm,
            spatial=lsm.replace(epi_weight=epi),
            cc_patch=int(p["cross correlation patch size [pixels]"]),
            first_search=int(p["first search size x y [pixels]"]),
            search=int(p["search size x y [pixels]"]),
            large_search=int(p["large search size x y [pixels]"]),
            search_step=int(float(p["search step x y [pixels]"])),
            max_diff_pct=float(p["max diff [%]"]),
            tessel=int(p["tessel size x y [pixels]"]),
            density_threshold=float(p["density threshold"]),
        ).validated()
    return out


def track_preset_names() -> tuple[str, ...]:
    return tuple(_c2_presets())


def track_preset(name: str, **changes) -> TrackParams:
    """A table C.2 column by name (case-insensitive), optionally with changed fields."""
    key = str(name).strip().lower()
    presets = _c2_presets()
    if key not in presets:
        raise InputError(f"tracking preset {name!r}: use one of {', '.join(presets)}")
    p = presets[key]
    return p.replace(**changes).validated() if changes else p


__all__ = ["TrackParams", "TRACK_LSM", "MODES", "track_preset", "track_preset_names"]
