"""synth step: the synthetic lab (dummy head, rendering with exact ground truth, CMM reference, sessions).

Public API: :class:`DummyHead`, :class:`RenderSettings`, :func:`render_views`, :func:`cmm_profiles`,
:func:`write_dummy_head_session`, and the thesis rigs :func:`rig`, :func:`projector`, :data:`RIG_NAMES`.
The moving body (thesis 7.7): :class:`HumanBody`, :func:`motion_pose`, :class:`BodyRenderSettings`,
:class:`Room`, :func:`render_body`, :func:`render_interlaced`, :func:`write_body_session` and its readers.
"""

from .body import BodyPose, HumanBody
from .body_appearance import Room
from .body_motion import MOTION_NAMES, motion_pose
from .body_render import BodyRenderSettings, frame_camera, render_body, render_interlaced
from .body_session import read_body_truth, read_joints, read_tracks, write_body_session
from .cmm import cmm_profiles
from .head import DummyHead, Feature
from .render import RenderSettings, correspondences, render_views, slide_pattern, view_summary, visible_from
from .rigs import RIG_NAMES, projector, rig
from .session import read_cmm_reference, read_truth, write_dummy_head_session

__all__ = [
    "MOTION_NAMES",
    "RIG_NAMES",
    "BodyPose",
    "BodyRenderSettings",
    "HumanBody",
    "Room",
    "frame_camera",
    "motion_pose",
    "read_body_truth",
    "read_joints",
    "read_tracks",
    "render_body",
    "render_interlaced",
    "write_body_session",
    "DummyHead",
    "Feature",
    "RenderSettings",
    "cmm_profiles",
    "correspondences",
    "projector",
    "render_views",
    "read_cmm_reference",
    "read_truth",
    "rig",
    "slide_pattern",
    "view_summary",
    "visible_from",
    "write_dummy_head_session",
]
