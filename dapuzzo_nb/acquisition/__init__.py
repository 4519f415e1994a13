"""acquisition step: session folders (docs/formats.md), images, ROI and seed files."""

from .session import (
    IMAGE_EXTENSIONS,
    SEED_MODES,
    Roi,
    Seeds,
    Session,
    load_roi,
    load_seeds,
    read_image,
    save_roi,
    save_seeds,
    write_image,
)

__all__ = [
    "IMAGE_EXTENSIONS",
    "SEED_MODES",
    "Roi",
    "Seeds",
    "Session",
    "load_roi",
    "load_seeds",
    "read_image",
    "save_roi",
    "save_seeds",
    "write_image",
]
