"""acquisition step: session folders (docs/formats.md), images, ROI and seed files, fields, video, the
synchronized multi-camera grab and recording, import and camcorder sync (docs/acquisition.md); the virtual cameras
on the synthetic lab are :mod:`dapuzzo_nb.synth.virtual_rig`."""

from .fields import field_camera, merge_fields, split_fields
from .grab import CameraError, CameraSettings, FrameSet, MultiCamera, open_camera
from .importing import import_sources
from .recorder import RecordingStopped, RecordingSummary, grab_one, read_sidecar, read_timestamps, record_sequence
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
from .sync import common_instants, estimate_lags
from .video import video_info, video_to_session

__all__ = [
    "CameraError",
    "CameraSettings",
    "FrameSet",
    "MultiCamera",
    "RecordingStopped",
    "RecordingSummary",
    "common_instants",
    "estimate_lags",
    "grab_one",
    "import_sources",
    "open_camera",
    "read_sidecar",
    "read_timestamps",
    "record_sequence",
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
