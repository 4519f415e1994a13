"""Image pre-processing (thesis 4.2, 7.7.1): Wallis filter, undistortion, Förstner interest operator."""

from dapuzzo_nb.camera import undistort_image

from .interest import InterestPoints, forstner, forstner_points
from .wallis import WallisParams, local_mean_std, parse_wallis, wallis_filter

__all__ = [
    "InterestPoints",
    "WallisParams",
    "forstner",
    "forstner_points",
    "local_mean_std",
    "parse_wallis",
    "undistort_image",
    "wallis_filter",
]
