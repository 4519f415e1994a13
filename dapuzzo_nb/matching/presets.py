"""Parameter sets of the dense matching strategy (thesis table C.1, section 4.2.3.2 as rebuilt in docs/matching.md).

:class:`DenseParams` holds every parameter of table C.1 under its thesis name; :data:`DENSE_PRESETS`
are the six columns (Max, Naoko, Naomi, Dummy, Walking, Baseball), selectable by name
(:func:`dense_preset`, case-insensitive).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMParams


@dataclass(frozen=True)
class DenseParams:
    """Table C.1 parameters (names of the thesis; see docs/matching.md for their interpretation).

    search_shift, no_search_shift: fractions of ``pixel_shift`` — a grown point whose LSM result moved
    more than ``no_search_shift·pixel_shift`` [px] from its neighbour's prediction is verified by a
    second LSM; more than ``search_shift·pixel_shift`` [px] is rejected (a jump). bigger_patch: retry
    a failed point with ``bigger_patch_size``. close_the_gaps: after the growing, retry unmatched
    grid nodes from every matched neighbour, across Voronoi borders. use_affine / use_radiometric:
    "used LSM par." ("all" = both). use_epipolar, epi_weight ("epi weight in P" as a multiple of the
    n patch pixels), epi_patch_size (ZNCC patch [px] of the epipolar search of the seeds, "lsm/2").
    max_sigma0 [grey], max_sigma_xy [px], max_shift_xy ("max x,y") [px], max_shift_small ("max x,y
    small") [px]: quality control. patch_size, bigger_patch_size [px] (odd). pixel_shift [px]: grid
    step of the dense points. voronoi [px]: raster of the Voronoi regions. grid_size [px]: cell of
    the grid regularization and neighbourhood filter.
    max_iterations: LSM iterations per point (default 10: started from a matched neighbour, LSM converges in
    3-5; on the synthetic head the points that needed 11-20 were the blunders, docs/performance.md).
    warp: shape function of the dense LSM, "affine" (the thesis, Gruen 1985) or "quadratic" (second order,
    default: removes the curvature bias of affine LSM on curved surfaces, docs/lsm_quadratic.md).
    """

    search_shift: float = 1.0
    no_search_shift: float = 0.5
    bigger_patch: bool = True
    close_the_gaps: bool = True
    use_affine: bool = True
    use_radiometric: bool = True
    use_epipolar: bool = True
    epi_weight: float = 4.0
    epi_patch_size: int = 7
    max_sigma0: float = 20.0
    max_sigma_xy: float = 0.15
    max_shift_xy: float = 1.0
    max_shift_small: float = 0.5
    patch_size: int = 13
    bigger_patch_size: int = 21
    pixel_shift: int = 1
    voronoi: int = 5
    grid_size: int = 15
    interpolation: str = "bilinear"
    max_iterations: int = 10
    warp: str = "quadratic"

    def replace(self, **changes) -> DenseParams:
        return replace(self, **changes)

    def validated(self) -> DenseParams:
        """Raise InputError naming the parameter if a value is impossible."""
        if int(self.pixel_shift) != self.pixel_shift or self.pixel_shift < 1:
            raise InputError(f"DenseParams.pixel_shift = {self.pixel_shift}: must be an integer >= 1 [px]")
        for name in ("patch_size", "bigger_patch_size", "epi_patch_size"):
            v = getattr(self, name)
            if int(v) != v or v < 3 or int(v) % 2 == 0:
                raise InputError(f"DenseParams.{name} = {v}: must be an odd integer >= 3 [px]")
        for name in (
            "search_shift",
            "no_search_shift",
            "max_sigma0",
            "max_sigma_xy",
            "max_shift_xy",
            "max_shift_small",
        ):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"DenseParams.{name} = {v}: must be a finite number > 0")
        if self.no_search_shift > self.search_shift:
            raise InputError(
                f"DenseParams.no_search_shift = {self.no_search_shift} must be <= search_shift = {self.search_shift}"
            )
        for name in ("voronoi", "grid_size"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise InputError(f"DenseParams.{name} = {v}: must be an integer >= 1 [px]")
        if self.warp not in ("affine", "quadratic"):
            raise InputError(f"DenseParams.warp = {self.warp!r}: must be 'affine' or 'quadratic'")
        if not (np.isfinite(self.epi_weight) and self.epi_weight >= 0):
            raise InputError(f"DenseParams.epi_weight = {self.epi_weight}: must be finite and >= 0")
        self.lsm_params().validated()
        return self

    def lsm_params(self, bigger: bool = False) -> LSMParams:
        """The LSM options of the dense points (``bigger``: the bigger-patch retry)."""
        return LSMParams(
            patch=int(self.bigger_patch_size if bigger else self.patch_size),
            use_affine=bool(self.use_affine),
            use_radiometric_shift=bool(self.use_radiometric),
            use_radiometric_scale=bool(self.use_radiometric),
            max_sigma0=float(self.max_sigma0),
            max_sigma_xy=float(self.max_sigma_xy),
            max_shift_xy=float(self.max_shift_xy),
            epi_weight=float(self.epi_weight) if self.use_epipolar else 0.0,
            max_iterations=int(self.max_iterations),
        )


def _c1(search, no_search, epi_weight, sigma0, sigma_xy, max_xy, max_small, bigger, shift) -> DenseParams:
    return DenseParams(
        search_shift=search,
        no_search_shift=no_search,
        epi_weight=epi_weight,
        max_sigma0=sigma0,
        max_sigma_xy=sigma_xy,
        max_shift_xy=max_xy,
        max_shift_small=max_small,
        bigger_patch_size=bigger,
        pixel_shift=shift,
    )


#: the six columns of table C.1 (bigger patch, close the gaps, all LSM parameters, epipolar
#: constraint, epi patch size lsm/2 → 7, patch 13, voronoi 5, grid size 15 in every column)
DENSE_PRESETS: dict[str, DenseParams] = {
    "max": _c1(1 / 4, 1 / 8, 4.0, 20.0, 0.18, 2.0, 1.0, 21, 10),
    "naoko": _c1(1 / 2, 1 / 4, 4.0, 20.0, 0.18, 2.0, 1.0, 17, 2),
    "naomi": _c1(1 / 2, 1 / 4, 4.0, 25.0, 0.20, 1.5, 0.7, 21, 3),
    "dummy": _c1(1.0, 1 / 2, 4.0, 20.0, 0.15, 1.0, 0.5, 21, 1),
    "walking": _c1(1 / 2, 1 / 4, 1.0, 25.0, 0.18, 2.0, 1.0, 19, 2),
    "baseball": _c1(1 / 2, 1 / 4, 2.0, 25.0, 0.18, 2.0, 1.0, 21, 2),
}


def dense_preset(name: str, **changes) -> DenseParams:
    """A table C.1 column by name (case-insensitive), optionally with changed fields."""
    key = str(name).strip().lower()
    if key not in DENSE_PRESETS:
        raise InputError(f"preset {name!r}: use one of {', '.join(DENSE_PRESETS)}")
    p = DENSE_PRESETS[key]
    return p.replace(**changes).validated() if changes else p


__all__ = ["DenseParams", "DENSE_PRESETS", "dense_preset"]
