"""acquisition step: session folders (docs/formats.md), images, ROI and seed files, fields, video."""

from .fields import field_camera, merge_fields, split_fields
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
from .video import video_info, video_to_session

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
    "field_camera",
    "merge_fields",
    "split_fields",
    "video_info",
    "video_to_session",
]
