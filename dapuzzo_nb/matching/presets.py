"""Options of the dense matching strategy and the thesis's parameter sets (tables C.1 and C.2).

:class:`DenseParams` holds the strategy's parameters under their thesis names and, nested, the
:class:`~dapuzzo_nb.matching.lsm.LSMParams` of its least squares matching. The presets are built from the
thesis tables shipped with the package (``dapuzzo_nb/data/thesis/table_C.1.csv`` and ``table_C.2.csv``, read
by :mod:`dapuzzo_nb.thesis_tables`): one source of truth. :func:`dense_preset` (table C.1 columns Max, Naoko,
Naomi, Dummy, Walking, Baseball) and :func:`lsm_preset` (the LSM rows of C.1, and of C.2 as "tracking-walking"
and "tracking-baseball") select them by name, case-insensitively.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cache

from dapuzzo_nb import thesis_tables
from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.imaging.wallis import WallisParams
from dapuzzo_nb.matching.lsm import LSMParams

#: what the dense strategy changes in the LSM defaults: the second-order shape function (no curvature bias on
#: curved surfaces, docs/lsm_quadratic.md), 10 iterations (started from a matched neighbour LSM converges in 3-5;
#: on the synthetic head the points that needed 11-20 were the blunders, docs/performance.md), and no matched
#: smoothing (measured on the head: 25 % more iterations, 1 % fewer points, mean |d| 0.0221 → 0.0213 mm)
DENSE_LSM = LSMParams(warp="quadratic", max_iterations=10, matched_smoothing=False)

#: the images the thesis's grey-level thresholds ("max sigma 0", table C.1: 20-25) were set for: 8-bit CCD images
#: (white level 255) with a noise of about 2.5 grey levels (an assumption: typical of those cameras; the synthetic
#: head, rendered like them, measures 2.2-2.5 with :func:`dapuzzo_nb.imaging.levels.noise_sigma`)
THESIS_WHITE_LEVEL = 255.0
THESIS_NOISE_GREY = 2.5
SIGMA0_SCALES = ("image", "none")


@dataclass(frozen=True)
class DenseParams:
    """Table C.1 parameters (names of the thesis; see docs/matching.md for their interpretation).

    lsm: the least squares matching of every point (:class:`LSMParams`: "used LSM par.", "epi weight in P",
    "max sigma 0", "max sigma x,y", "max x,y", "patch size x,y", shape function, interpolation, iterations).
    search_shift, no_search_shift: fractions of ``pixel_shift`` — a grown point whose LSM result moved more
    than ``no_search_shift·pixel_shift`` [px] from its neighbour's prediction is verified by a second LSM;
    more than ``search_shift·pixel_shift`` [px] is rejected (a jump). bigger_patch: retry a failed point with
    ``bigger_patch_size``. close_the_gaps: after the growing, retry unmatched grid nodes from every matched
    neighbour, across Voronoi borders. use_epipolar: the epipolar constraint (with cameras).
    epi_patch_size: ZNCC patch [px] of the epipolar search of the seeds ("lsm/2"). max_shift_small ("max x,y
    small") [px]: agreement of the verification. bigger_patch_size [px] (odd). pixel_shift [px]: grid step of
    the dense points. voronoi [px]: raster of the Voronoi regions. grid_size [px]: cell of the grid
    regularization and neighbourhood filter.

    *(ours)* sigma0_scale: how ``lsm.max_sigma0`` (grey levels) and ``lsm.epi_weight`` (against unit-weight grey
    observations) are read — "image" (default): for the thesis's images (8-bit, noise ≈ 2.5 grey), converted for
    each image set by :func:`sigma0_factor` f (bit depth and noise; the weight by f²), so that they mean the same
    on 16-bit or noisier images; "none": as given, in the images' own grey levels. restarts: rounds of new
    automatic seeds inside the parts of the ROI that the growing did not reach (0 = the thesis: the seeds only
    once); restart_min_patches: an unreached part gets new seeds when it covers at least this many patch areas
    (``patch_size²``).
    """

    lsm: LSMParams = field(default_factory=lambda: DENSE_LSM)
    search_shift: float = 1.0
    no_search_shift: float = 0.5
    bigger_patch: bool = True
    close_the_gaps: bool = True
    use_epipolar: bool = True
    epi_patch_size: int = 7
    max_shift_small: float = 0.5
    bigger_patch_size: int = 21
    pixel_shift: int = 1
    voronoi: int = 5
    grid_size: int = 15
    sigma0_scale: str = "image"
    restarts: int = 6
    restart_min_patches: float = 9.0

    def replace(self, **changes) -> DenseParams:
        """A copy with changed fields; ``lsm=dict(...)`` changes fields of the nested LSM options."""
        if isinstance(changes.get("lsm"), dict):
            changes["lsm"] = self.lsm.replace(**changes["lsm"])
        return replace(self, **changes)

    @property
    def patch_size(self) -> int:
        """The LSM patch size x [px] (``lsm.patch``)."""
        return self.lsm.patch_xy[0]

    def validated(self) -> DenseParams:
        """Raise InputError naming the parameter if a value is impossible."""
        V.integer(self.pixel_shift, "DenseParams.pixel_shift", minimum=1)
        V.integer(self.bigger_patch_size, "DenseParams.bigger_patch_size", minimum=3, odd=True)
        V.integer(self.epi_patch_size, "DenseParams.epi_patch_size", minimum=3, odd=True)
        for name in ("search_shift", "no_search_shift", "max_shift_small"):
            V.positive(getattr(self, name), f"DenseParams.{name}")
        if self.no_search_shift > self.search_shift:
            raise InputError(
                f"DenseParams.no_search_shift = {self.no_search_shift} must be <= search_shift = {self.search_shift}"
            )
        for name in ("voronoi", "grid_size"):
            V.integer(getattr(self, name), f"DenseParams.{name}", minimum=1)
        V.choice(self.sigma0_scale, "DenseParams.sigma0_scale", SIGMA0_SCALES)
        V.integer(self.restarts, "DenseParams.restarts", minimum=0)
        V.positive(self.restart_min_patches, "DenseParams.restart_min_patches")
        if not isinstance(self.lsm, LSMParams):
            raise InputError(f"DenseParams.lsm: expected LSMParams, got {type(self.lsm).__name__}")
        self.lsm.validated()
        return self

    def lsm_params(self, bigger: bool = False) -> LSMParams:
        """The LSM options of the dense points (``bigger``: the bigger-patch retry)."""
        return self.lsm.replace(patch=int(self.bigger_patch_size)) if bigger else self.lsm

    def for_images(self, template_image, search_images) -> tuple[DenseParams, float]:
        """(these options for one image set, factor): with ``sigma0_scale="image"`` ``lsm.max_sigma0`` multiplied by
        :func:`sigma0_factor` f of the images and ``lsm.epi_weight`` by f² (the epipolar pseudo-observation is
        weighted against grey-level observations of unit weight: in grey levels f times larger its weight must be f²
        times larger to mean the same), else unchanged (factor 1)."""
        if self.sigma0_scale == "none":
            return self, 1.0
        f = sigma0_factor(template_image, search_images)
        if f == 1.0:
            return self, f
        lsm = dict(max_sigma0=float(self.lsm.max_sigma0) * f, epi_weight=float(self.lsm.epi_weight) * f * f)
        return self.replace(lsm=lsm), f


def sigma0_factor(template_image, search_images) -> float:
    """Factor from the thesis's grey levels to those of this image set for σ̂0 thresholds (σ̂0 is in the template's
    grey levels): (white level of the template / 255) · max(1, ν / ν_thesis), where ν is the largest relative noise
    (noise σ / white level, :mod:`dapuzzo_nb.imaging.levels`) of the template and search images and ν_thesis =
    2.5 / 255. The same images in 16 bits (× 257) get a factor 257; 8-bit images with a noise of 5 grey levels 2;
    the synthetic head and cleaner 8-bit images 1.
    """
    from dapuzzo_nb.imaging.levels import noise_sigma, white_level

    white_t = white_level(template_image, "template_image")
    nu = noise_sigma(template_image, "template_image") / white_t
    for j, img in enumerate(search_images):
        nu = max(nu, noise_sigma(img, f"search_images[{j}]") / white_level(img, f"search_images[{j}]"))
    return (white_t / THESIS_WHITE_LEVEL) * max(1.0, nu / (THESIS_NOISE_GREY / THESIS_WHITE_LEVEL))


# ---- the thesis tables as presets -------------------------------------------------------------------
def _fraction(text: str) -> float:
    t = str(text).strip()
    if "/" in t:
        a, b = t.split("/")
        return float(a) / float(b)
    return float(t)


def _yes(text: str) -> bool:
    t = str(text).strip().lower()
    if t not in ("yes", "no"):
        raise ValueError(f"expected yes/no, got {text!r}")
    return t == "yes"


def _epi_weight(text: str) -> float:
    """ "n", "2n", "4n" (multiples of the n patch pixels) → 1, 2, 4."""
    t = str(text).strip().lower()
    if not t.endswith("n"):
        raise ValueError(f"expected a multiple of n, got {text!r}")
    return float(t[:-1] or 1.0)


def used_lsm_parameters(text: str) -> dict:
    t = str(text).strip().lower()
    if t != "all":
        raise ValueError(f"'used LSM parameters' = {text!r}: only 'all' appears in the thesis tables")
    return dict(use_affine=True, use_radiometric_shift=True, use_radiometric_scale=True)


def _table(name: str) -> dict[str, dict[str, str]]:
    """{column (lower case): {parameter: printed value}} of table C.1 or C.2."""
    return {c.lower(): col for c, col in thesis_tables.printed(name).items()}


@cache
def _c1_presets() -> dict[str, DenseParams]:
    out = {}
    for col, p in _table("C.1").items():
        patch = int(p["patch size x y [pixels]"])
        half_patch = p["epi patch size"].strip().lower()
        if half_patch != "lsm/2":
            raise ValueError(f"table C.1 {col}: epi patch size {half_patch!r}")
        lsm = DENSE_LSM.replace(
            patch=patch,
            max_sigma0=float(p["max sigma 0"]),
            max_sigma_xy=float(p["max sigma x y"]),
            max_shift_xy=float(p["max x y [pixels]"]),
            epi_weight=_epi_weight(p["epi weight in P"]),
            **used_lsm_parameters(p["used LSM par."]),
        )
        out[col] = DenseParams(
            lsm=lsm,
            search_shift=_fraction(p["search shift"]),
            no_search_shift=_fraction(p["no search shift"]),
            bigger_patch=_yes(p["bigger patch"]),
            close_the_gaps=_yes(p["close the gaps"]),
            use_epipolar=_yes(p["use epipolar constr."]),
            epi_patch_size=(patch // 2) | 1,  # "lsm/2", odd
            max_shift_small=float(p["max x y small [pixels]"]),
            bigger_patch_size=int(p["bigger p. size x y [pixels]"]),
            pixel_shift=int(float(p["pixel shift [pixels]"])),
            voronoi=int(p["voronoi x y [pixels]"]),
            grid_size=int(p["grid size x y [pixels]"]),
        ).validated()
    return out


@cache
def _lsm_presets() -> dict[str, LSMParams]:
    base = LSMParams()
    out = {}
    for col, d in _c1_presets().items():
        lsm = d.lsm
        out[col] = base.replace(
            patch=lsm.patch,
            max_sigma0=lsm.max_sigma0,
            max_sigma_xy=lsm.max_sigma_xy,
            max_shift_xy=lsm.max_shift_xy,
            epi_weight=lsm.epi_weight,
        )
    for col, p in _table("C.2").items():
        # the temporal LSM of tracking: no geometric constraint (thesis 7.1.1)
        out[f"tracking-{col}"] = base.replace(
            patch=int(p["patch size x y [pixels]"]),
            max_sigma0=float(p["max sigma 0"]),
            max_sigma_xy=float(p["max sigma x y"]),
            max_shift_xy=float(p["max x y [pixels]"]),
            epi_weight=0.0,
            **used_lsm_parameters(p["used LSM parameters"]),
        ).validated()
    return out


def dense_preset_names() -> tuple[str, ...]:
    return tuple(_c1_presets())


def lsm_preset_names() -> tuple[str, ...]:
    return tuple(_lsm_presets())


def dense_preset(name: str, **changes) -> DenseParams:
    """A table C.1 column by name (case-insensitive), optionally with changed fields (``lsm=dict(...)`` for
    the nested LSM options)."""
    key = str(name).strip().lower()
    presets = _c1_presets()
    if key not in presets:
        raise InputError(f"preset {name!r}: use one of {', '.join(presets)}")
    p = presets[key]
    return p.replace(**changes).validated() if changes else p


#: the parameter sets whose images the thesis Wallis-filtered before matching and tracking (7.7.3, fig. 7.19)
WALLIS_PRESETS = ("baseball",)


def wallis_preset(name) -> WallisParams | None:
    """The Wallis prefilter of a table C.1 / C.2 column: the defaults of :class:`WallisParams` for the columns of
    :data:`WALLIS_PRESETS`, else None (a parameter object instead of a name: None)."""
    return WallisParams() if isinstance(name, str) and name.strip().lower() in WALLIS_PRESETS else None


def resolve_wallis(wallis, preset) -> WallisParams | None:
    """The Wallis prefilter of a run: ``"preset"`` → :func:`wallis_preset` of ``preset`` (a table column name or
    a parameter object), None → none, a :class:`WallisParams` → checked."""
    if isinstance(wallis, str):
        if wallis != "preset":
            raise InputError(f"wallis = {wallis!r}: give WallisParams, None or 'preset'")
        return wallis_preset(preset)
    if wallis is None:
        return None
    if not isinstance(wallis, WallisParams):
        raise InputError(f"wallis: expected WallisParams, got {type(wallis).__name__}")
    return wallis.validated()


def lsm_preset(name: str, **changes) -> LSMParams:
    """The LSM options of a table C.1 column or of table C.2 ("tracking-walking", "tracking-baseball")."""
    key = str(name).strip().lower()
    presets = _lsm_presets()
    if key not in presets:
        raise InputError(f"LSM preset {name!r}: use one of {', '.join(presets)}")
    p = presets[key]
    return p.replace(**changes).validated() if changes else p


__all__ = [
    "DenseParams",
    "DENSE_LSM",
    "sigma0_factor",
    "wallis_preset",
    "resolve_wallis",
    "WALLIS_PRESETS",
    "THESIS_WHITE_LEVEL",
    "THESIS_NOISE_GREY",
    "dense_preset",
    "lsm_preset",
    "dense_preset_names",
    "lsm_preset_names",
]
