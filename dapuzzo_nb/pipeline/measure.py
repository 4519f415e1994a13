"""Surface measurement of one frame of a session (thesis chapters 4-5; docs/formats.md for the session folder).

:func:`measure_session` resolves the user's choices (template camera, ROI, seeds: the session's files,
"auto", other files), reads the images and cameras, runs the dense matching
(:func:`dapuzzo_nb.matching.match_dense`) and the forward intersection
(:func:`dapuzzo_nb.surface.cloud_from_dense`). While the growing runs, the newly matched grid nodes go to a
partial-results log (:class:`dapuzzo_nb.fileio.ChunkLog`) at a bounded rate, so a killed run keeps what it
matched.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dapuzzo_nb.acquisition.session import Roi, Seeds, Session, load_roi, load_seeds
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import ChunkLog, read_chunk_log
from dapuzzo_nb.imaging.wallis import WallisParams
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.dense import DenseResult, match_dense
from dapuzzo_nb.matching.presets import DenseParams, dense_preset, resolve_wallis
from dapuzzo_nb.pipeline import precompile
from dapuzzo_nb.surface import Intersection, PointCloud, cloud_from_dense


@dataclass(frozen=True)
class SessionMeasurement:
    """Result of :func:`measure_session`: dense matches, the cloud and intersection (None without
    calibration), the cameras (template first), the frame, the template image (grey), the number of grid nodes
    taken from the partial results of an interrupted run (``resume``); messages: what the user should know (the
    matching's and the intersection's: a step that discarded more than a small share, naming its rule; a camera
    that contributes to no point); wallis: the Wallis prefilter applied to the images (None: none)."""

    dense: DenseResult
    cloud: PointCloud | None
    intersection: Intersection | None
    cameras: tuple
    frame: int
    template_image: np.ndarray
    resumed_nodes: int = 0
    messages: tuple[str, ...] = ()
    wallis: WallisParams | None = None


def default_template(session: Session) -> str:
    """The central camera (the thesis's template): with a calibration, the camera whose projection centre is
    nearest to the others (smallest sum of baselines; for a row of cameras the middle one, whatever their order in
    the files), ties and uncalibrated sessions by the middle of the session's camera order."""
    names = list(session.camera_names)
    if not names:
        raise InputError(f"{session.path}: no cameras")
    middle = (len(names) - 1) // 2
    if len(names) < 3 or not session.calibrated:
        return names[middle]
    centres = np.array([session.camera(n).projection_centre_mm for n in names], float)
    spread = np.linalg.norm(centres[:, None] - centres[None], axis=2).sum(axis=1)
    best = np.flatnonzero(spread <= spread.min() * (1 + 1e-6))
    return names[int(best[np.argmin(np.abs(best - middle))])]


class PartialMatches:
    """The growing's newly matched nodes into a :class:`~dapuzzo_nb.fileio.ChunkLog`, at most every ``flush_s``
    seconds (and at the end): one row per node, (flat node index, depth [mm], k × N_OUT LSM output).

    ``resume=True`` continues an existing log of the same run (same header); ``already`` are the nodes it holds
    (they are not written again)."""

    #: rows per chunk of one flush
    BLOCK_ROWS = 16384

    def __init__(self, path, header: dict, k: int, flush_s: float = 5.0, *, resume: bool = False, already=None):
        self.log = ChunkLog(path, header, 2 + k * K.N_OUT, resume=resume)
        self.flush_s = float(flush_s)
        self._last = time.monotonic()
        self._written = None
        self._already = None if already is None else np.asarray(already, np.int64)

    def update(self, grid, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.flush_s:
            return
        self._last = now
        matched = grid.status.ravel() == 0
        if self._written is None:
            self._written = np.zeros_like(matched)
            if self._already is not None:
                self._written[self._already[self._already < len(matched)]] = True
        new = np.flatnonzero(matched & ~self._written)
        if len(new) == 0:
            return
        self._written[new] = True
        k = grid.out.shape[2]
        flat_out = grid.out.reshape(-1, k * K.N_OUT)
        depth = grid.depth_mm.ravel()
        # in blocks: the first flush can hold most of the grid, and its rows would be a second copy of it at once
        for lo in range(0, len(new), self.BLOCK_ROWS):
            part = new[lo : lo + self.BLOCK_ROWS]
            rows = np.empty((len(part), 2 + k * K.N_OUT))
            rows[:, 0] = part
            rows[:, 1] = depth[part]
            rows[:, 2:] = flat_out[part]
            self.log.append(rows, sync=False)
        self.log.sync()

    def close(self):
        self.log.close()


def partial_header(session, frame: int, template: str, others, params, wallis=None) -> dict:
    """The header of a partial-results log: what must be the same for a run to continue another's matches."""
    return {
        "session": str(Path(session.path).resolve()),
        "frame": int(frame),
        "template": template,
        "search": list(others),
        "params": repr(params),
        "wallis": None if wallis is None else wallis.to_dict(),
    }


def read_partial_matches(path, header: dict, k: int):
    """(nodes (m,), out (m, k, N_OUT), depth (m,)) of a partial-results log written by :class:`PartialMatches`
    for the run described by ``header``; InputError naming the field when the log belongs to another run."""
    old, rows = read_chunk_log(path)
    for key in ("session", "frame", "template", "search", "params", "wallis", "n_columns"):
        want = header.get(key, 2 + k * K.N_OUT) if key == "n_columns" else header.get(key)
        if old.get(key) != want:
            raise InputError(
                f"{path}: the partial results of another run ({key} {old.get(key)!r}, this run {want!r}); delete the "
                "file or start again without resuming"
            )
    nodes = rows[:, 0].astype(np.int64)
    nodes, first = np.unique(nodes, return_index=True)
    rows = rows[first]
    return nodes, rows[:, 2:].reshape(len(rows), k, K.N_OUT), rows[:, 1].copy()


def _resolve_template(session, template, roi, seeds) -> str:
    if template is None:  # the camera the session's seeds.json / roi.json were drawn in, else the central one
        if isinstance(seeds, str) and seeds == "session" and session.seeds() is not None:
            template = session.seeds().template
        elif isinstance(roi, str) and roi == "session" and session.roi() is not None:
            template = session.roi().camera
        template = template or default_template(session)
    if template not in session.camera_names:
        raise InputError(f"template {template!r}: not a camera of {session.path} ({', '.join(session.camera_names)})")
    return template


def _resolve_roi(session, roi, template):
    if isinstance(roi, str) and roi == "session":
        polygon = session.roi()
    elif roi is None or (isinstance(roi, str) and roi == "auto"):
        polygon = None
    elif isinstance(roi, (str, Path)):
        polygon = load_roi(roi)
    else:
        polygon = np.asarray(roi, float)
    if isinstance(polygon, Roi):
        if polygon.camera != template:
            raise InputError(f"roi.json: drawn in camera {polygon.camera!r}, but the template is {template!r}")
        polygon = polygon.polygon
    return polygon


def _resolve_seeds(session, seeds, template, others):
    sd = None
    if isinstance(seeds, str) and seeds == "session":
        sd = session.seeds()
    elif isinstance(seeds, Seeds):
        sd = seeds
    elif isinstance(seeds, (str, Path)) and str(seeds) != "auto":
        sd = load_seeds(seeds)
    if sd is None:
        return None, None, None
    if sd.template != template:
        raise InputError(f"seeds.json: template {sd.template!r} differs from the template camera {template!r}")
    unknown = [c for c in sd.points if c not in session.camera_names]
    if unknown:
        raise InputError(f"seeds.json: cameras {unknown} are not in {session.path}")
    seed_tp = np.asarray(sd.points[template], float)
    given = np.stack(
        [np.asarray(sd.points[n], float) if n in sd.points else np.full((len(sd), 2), np.nan) for n in others]
    )
    return seed_tp, given, sd.mode


def measure_session(
    session,
    *,
    frame: int | None = None,
    template: str | None = None,
    params: DenseParams | str = "dummy",
    step: int | None = None,
    roi="session",
    seeds="session",
    min_images: int | None = 1,
    variance: str = "pooled",
    blunders="relative",
    depth_range_mm=None,
    disparity_range_px=None,
    callback=None,
    partial_path=None,
    partial_flush_s: float = 5.0,
    resume: bool = False,
    progress=None,
    wallis: WallisParams | str | None = "preset",
    grid_results: bool = True,
) -> SessionMeasurement:
    """Dense surface measurement of one frame of a session folder (docs/formats.md).

    roi: "session" (roi.json if present, else automatic), "auto", a path to a roi.json, or a polygon (n, 2).
    seeds: "session" (seeds.json if present, else automatic), "auto", or a path to a seeds.json.
    template: default the camera of the session's seeds.json / roi.json, else :func:`default_template`.
    step: pixel shift [px] overriding the preset's. callback(fraction, grid): progress of the growing (0..1) and
    the grid as it stands (see :func:`dapuzzo_nb.matching.growing.grow`).
    partial_path: a partial-results log that receives the matched nodes while the growing runs, at most every
    ``partial_flush_s`` seconds (:class:`PartialMatches`); with ``resume`` an existing log of the same run (an
    interrupted one) is read back, its nodes are given to the growing as already matched and the log continues.
    progress(stage, fraction): "images", "compiling" (only on a cold numba cache: the seeds' LSM kernel compiles
    first while a helper process compiles the others, :mod:`dapuzzo_nb.pipeline.precompile`), "seeds", "growing",
    "filters", "intersection" (fraction 0..1).
    wallis: the Wallis prefilter of the images (:class:`~dapuzzo_nb.imaging.wallis.WallisParams`), None for none,
    "preset": the preset's (:func:`~dapuzzo_nb.matching.presets.wallis_preset`: on for "baseball", as the thesis).
    grid_results: False drops the grid's per-node LSM results (``dense.grid.out``) once the matched points are
    taken, before the intersection (:meth:`~dapuzzo_nb.matching.dense.DenseResult.without_grid_results`; the
    statuses and the matched points' diagnostics stay): about 200 MB less at 800 × 600 px and a pixel shift of 1
    with two search images, what ``dapuzzo measure`` does.
    Without calibration the matching runs unconstrained and ``cloud`` is None. depth_range_mm (near, far) [units
    of the calibration] or disparity_range_px (min, max): where the seeds are searched (default: the whole image
    overlap, :func:`~dapuzzo_nb.matching.match_dense`). blunders: the blunder rule of the forward intersection
    (:func:`~dapuzzo_nb.surface.cloud_from_dense`): "relative" (scale-free, default), "thesis" (σ > 1.5 mm: the
    dummy-head tables) or a ``BlunderRule``. The grey threshold ``max sigma 0`` is converted to the images' bit
    depth and noise (``DenseParams.sigma0_scale``).
    """
    report = progress if progress is not None else (lambda stage, fraction: None)
    if not isinstance(session, Session):
        session = Session.open(session)
    wallis = resolve_wallis(wallis, params)
    if isinstance(params, str):
        params = dense_preset(params)
    if step is not None:
        params = params.replace(pixel_shift=int(step))
    params = params.validated()
    names = list(session.camera_names)
    if len(names) < 2:
        raise InputError(f"{session.path}: {len(names)} camera(s); dense matching needs at least two")
    if frame is None:
        frame = session.frames[0]
    if frame not in session.frames:
        fr = session.frames
        raise InputError(f"{session.path}: frame {frame} not found (frames {fr[0]}..{fr[-1]}, {len(fr)} in all)")
    template = _resolve_template(session, template, roi, seeds)
    others = [n for n in names if n != template]
    tmpl = session.image(template, frame)
    search = [session.image(n, frame) for n in others]
    if wallis is not None:
        tmpl = wallis.apply(tmpl, f"{template} frame {frame}")
        search = [wallis.apply(img, f"{n} frame {frame}") for n, img in zip(others, search)]
    cams = (session.camera(template), *[session.camera(n) for n in others]) if session.calibrated else None
    polygon = _resolve_roi(session, roi, template)
    seed_tp, given, mode = _resolve_seeds(session, seeds, template, others)
    report("images", 1.0)
    writer = prematched = None
    if partial_path is not None:
        header = partial_header(session, frame, template, others, params, wallis)
        if resume and Path(partial_path).exists():
            prematched = read_partial_matches(partial_path, header, len(others))
        writer = PartialMatches(
            partial_path,
            header,
            len(others),
            flush_s=partial_flush_s,
            resume=prematched is not None,
            already=None if prematched is None else prematched[0],
        )
    if precompile.start() is not None:  # a cold numba cache: a second process compiles the non-LSM kernels meanwhile
        report("compiling", 0.0)
        precompile.compile_seed_lsm(params)
    report("seeds", 0.0)

    def grow_callback(fraction, grid):
        if writer is not None:
            writer.update(grid)
        report("growing", fraction)
        if callback is not None:
            callback(fraction, grid)

    try:
        dense = match_dense(
            tmpl,
            search,
            template_camera=cams[0] if cams else None,
            search_cameras=list(cams[1:]) if cams else None,
            params=params,
            seeds=seed_tp,
            seeds_given=given,
            seed_mode=mode,
            roi_polygon=polygon,
            min_images=min_images,
            depth_range_mm=depth_range_mm,
            disparity_range_px=disparity_range_px,
            callback=grow_callback,
            names=(template, others),
            prematched=prematched,
        )
        if writer is not None:
            writer.update(dense.grid, force=True)
    finally:
        if writer is not None:
            writer.close()
    if not grid_results:
        dense = dense.without_grid_results()
    report("filters", 1.0)
    cloud = inter = None
    messages = list(dense.messages)
    if cams is not None and dense.n_points:
        report("intersection", 0.0)
        colour_img = session.image(template, frame, grey=False, dtype=None)
        cloud, inter = cloud_from_dense(
            dense, cams[0], cams[1:], template_image=colour_img, variance=variance, blunders=blunders
        )
        messages += [m for m in inter.messages if m not in messages]
        report("intersection", 1.0)
    return SessionMeasurement(
        dense,
        cloud,
        inter,
        tuple(cams) if cams else (),
        int(frame),
        tmpl,
        resumed_nodes=0 if prematched is None else len(prematched[0]),
        messages=tuple(messages),
        wallis=wallis,
    )


__all__ = [
    "SessionMeasurement",
    "PartialMatches",
    "measure_session",
    "default_template",
    "partial_header",
    "read_partial_matches",
]
