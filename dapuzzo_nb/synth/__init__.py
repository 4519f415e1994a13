"""synth step: the synthetic lab (dummy head, rendering with exact ground truth, CMM reference, sessions).

Public API: :class:`DummyHead`, :class:`RenderSettings`, :func:`render_views`, :func:`cmm_profiles`,
:func:`write_dummy_head_session`, and the thesis rigs :func:`rig`, :func:`projector`, :data:`RIG_NAMES`.
"""

from .cmm import cmm_profiles
from .head import DummyHead, Feature
from .render import RenderSettings, correspondences, render_views, slide_pattern, view_summary, visible_from
from .rigs import RIG_NAMES, projector, rig
from .session import read_cmm_reference, read_truth, write_dummy_head_session

__all__ = [
    "RIG_NAMES",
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
