"""Surface tracking of a session's sequence (thesis 7.1-7.4, fig. 7.6): the session-level loop.

:func:`track_session` starts from a measured cloud of the first frame (given, or measured here with the
defaults of ``dapuzzo measure``), tracks every point through the frames (:func:`dapuzzo_nb.tracking.tracker
.track_step`), measures the surface again every ``measure_every`` frames and imports new points where the
tracked density fell (:mod:`dapuzzo_nb.tracking.density`), and writes every frame to a crash-safe log beside
the output (``<out>.partial``, with the tracker's state in ``<out>.state.npz``), which ``resume=True`` continues.
At the end the log becomes the trajectory table (:func:`dapuzzo_nb.tracking.storage.finalize`).

Memory: the images of two frames (the thesis's ring buffer of three multi-image sets; the prediction needs the
positions of the last two frames, not their images), the tracked points' state (with their reference patches)
and the latest surface measurement: nothing grows with the sequence's length.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dapuzzo_nb import status as S
from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.camera.intersection import forward_intersection
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import OutputLock, atomic_write, iter_chunk_log, same_file, truncate_chunk_log
from dapuzzo_nb.imaging.wallis import WallisParams
from dapuzzo_nb.matching.lsm import INTERPOLATIONS, prepare_image
from dapuzzo_nb.matching.presets import dense_preset, resolve_wallis
from dapuzzo_nb.pipeline.clouds import MANIFEST, cloud_path, read_manifest
from dapuzzo_nb.pipeline.measure import default_template, measure_session
from dapuzzo_nb.surface import PointCloud, read_point_cloud
from dapuzzo_nb.tracking.density import refill_candidates
from dapuzzo_nb.tracking.kernels import PatchPool, extract_patches, patch_half
from dapuzzo_nb.tracking.options import TrackParams, track_preset
from dapuzzo_nb.tracking.storage import TrajectoryLog, finalize, remove_partial
from dapuzzo_nb.tracking.tracker import TrackState, new_state, track_step


@dataclass(frozen=True)
class TrackSummary:
    """What :func:`track_session` did: the output, the table 7.3 columns (frames, trajectories, trajectories per
    frame, mean length [frames]), how trajectories ended (status name → count), refills, timings [s], messages."""

    out: Path
    frames: int
    trajectories: int
    point_frames: int
    per_frame: float
    mean_length: float
    ends: dict
    refilled: int
    timings_s: dict = field(default_factory=dict)
    messages: tuple = ()

    def to_dict(self) -> dict:
        return {
            "out": str(self.out),
            "frames": self.frames,
            "trajectories": self.trajectories,
            "point_frames": self.point_frames,
            "trajectories_per_frame": self.per_frame,
            "mean_length_frames": self.mean_length,
            "ends": self.ends,
            "refilled": self.refilled,
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
            "messages": list(self.messages),
        }


def parse_frames(spec, frames) -> list[int]:
    """The session frames selected by ``spec``: None (all), "A:B" (A to B inclusive; either may be empty) or a
    (A, B) pair."""
    frames = list(frames)
    if spec is None:
        return frames
    if isinstance(spec, str):
        if ":" not in spec:
            raise InputError(f"frames {spec!r}: expected A:B (first and last frame, inclusive)")
        a, b = spec.split(":", 1)
        try:
            lo = int(a) if a.strip() else frames[0]
            hi = int(b) if b.strip() else frames[-1]
        except ValueError:
            raise InputError(f"frames {spec!r}: A and B must be frame numbers") from None
    else:
        lo, hi = spec
    sel = [f for f in frames if lo <= f <= hi]
    if not sel:
        raise InputError(f"frames {spec!r}: no frame of the session in that range ({frames[0]}..{frames[-1]})")
    return sel


def cloud_observations(cloud: PointCloud, names, cameras=None, max_residual_px: float = 1.0, only_known: bool = False):
    """Image positions (n, k, 2) of a measured cloud's points in the session's cameras ``names`` (NaN where a
    camera did not see a point) and the template → camera affines (n, k, 4) (identity where unknown).

    With the session's cameras the cloud is checked against them: its stored image positions must be the
    projections of its points within a median of ``max_residual_px`` (a cloud of another session is refused).
    only_known: ignore the cloud's cameras that are not in ``names`` (2-D mode in one of them)."""
    if cloud.image_points is None or not cloud.camera_names:
        raise InputError("cloud: it has no image coordinates (u_<camera>, v_<camera>): use a `dapuzzo measure` PLY")
    unknown = [c for c in cloud.camera_names if c not in names]
    if unknown and not only_known:
        raise InputError(f"cloud: cameras {unknown} are not cameras of the session ({', '.join(names)})")
    n = len(cloud)
    k = len(names)
    uv = np.full((n, k, 2), np.nan)
    aff = np.tile([1.0, 0.0, 0.0, 1.0], (n, k, 1))
    for j, c in enumerate(cloud.camera_names):
        if c not in names:
            continue
        q = names.index(c)
        uv[:, q] = cloud.image_points[:, j]
        keys = [f"{p}_{c}" for p in ("a1", "a2", "b1", "b2")]
        if all(kk in cloud.diagnostics for kk in keys):
            a = np.column_stack([np.asarray(cloud.diagnostics[kk], float) for kk in keys])
            ok = np.isfinite(a).all(axis=1)
            aff[ok, q] = a[ok]
    if cameras is not None:
        res = []
        for q, cam in enumerate(cameras):
            seen = np.isfinite(uv[:, q]).all(axis=1)
            if seen.any():
                res.append(np.linalg.norm(cam.project(cloud.xyz[seen]) - uv[seen, q], axis=1))
        med = float(np.median(np.concatenate(res))) if res else np.inf
        if not med <= max_residual_px:
            raise InputError(
                f"cloud: its image coordinates do not fit this session's cameras (median reprojection error "
                f"{med:.1f} px): a cloud of another session or calibration?"
            )
    return uv, aff


def _state_path(out: Path) -> Path:
    return out.with_name(out.name + ".state.npz")


def _log_path(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


def _save_state(path: Path, st: TrackState, extra: dict) -> None:
    arrays = {f: getattr(st, f) for f in TrackState.ARRAYS}
    with atomic_write(path, "wb") as f:
        np.savez(f, frame=st.frame, **arrays, **{k: np.asarray(v) for k, v in extra.items()})


def track_session(
    session,
    *,
    out,
    template: str | None = None,
    frames=None,
    params: TrackParams | str = "walking",
    cloud=None,
    measure_every: int | None = None,
    mode: str | None = None,
    step: int | None = None,
    measure_preset: str = "dummy",
    frame_rate_hz: float | None = None,
    resume: bool = False,
    callback=None,
    wallis: WallisParams | str | None = "preset",
    clouds=None,
) -> TrackSummary:
    """Track the surface through the session's frames and write the trajectory table ``out`` (.parquet / .csv).

    template: the template camera (default: the cloud's, else the central camera, ``default_template``).
    frames: "A:B" (inclusive) or None (all). params: :class:`TrackParams` or a table C.2 preset name;
    measure_every, mode, step (the pixel shift of the surface measurements) override its fields. cloud: the
    first frame's measured cloud (a :class:`PointCloud` or a ``dapuzzo measure`` PLY/CSV with image coordinates),
    None: measured here with ``measure_preset``. A session with one camera (or without calibration) is tracked in
    2-D (image space of the template camera, thesis 7.8). callback(fraction): progress. resume: continue an
    interrupted run of the same output. wallis: the Wallis prefilter of every image, tracked and measured
    (:class:`~dapuzzo_nb.imaging.wallis.WallisParams`), None for none, "preset": the preset's (on for "baseball",
    the thesis's baseball sequence, 7.7.3). frame_rate_hz: adds the time and per-second columns (default the
    session's ``[metadata] frame_rate_hz``, none without it). clouds: a folder of per-frame clouds of this session
    (:func:`dapuzzo_nb.pipeline.sequence.measure_sequence`, ``dapuzzo measure --frames``): the density refill reads
    a frame's cloud there when present instead of measuring it (the same observations,
    :func:`cloud_observations`), else measures.
    """
    t_start = time.perf_counter()
    timings = {"measure": 0.0, "track": 0.0, "write": 0.0}
    messages: list[str] = []
    if not isinstance(session, Session):
        session = Session.open(session)
    if frame_rate_hz is None:
        frame_rate_hz = session.frame_rate_hz  # calibration.toml [metadata] frame_rate_hz, if the session gives it
    wallis = resolve_wallis(wallis, params)
    if isinstance(params, str):
        params = track_preset(params)
    changes = {k: v for k, v in (("measure_every", measure_every), ("mode", mode), ("pixel_shift", step)) if v}
    params = (params.replace(**changes) if changes else params).validated()
    out = Path(out)
    inputs = [session.path / "calibration.toml", *([cloud] if isinstance(cloud, (str, Path)) else [])]
    if any(same_file(out, p) for p in inputs) or out.resolve().is_relative_to((session.path / "images").resolve()):
        raise InputError(f"out {out} is an input of the run (inputs are never overwritten)")
    if out.suffix.lower() not in (".parquet", ".csv"):
        raise InputError(f"out {out}: use a .parquet or .csv file name")
    names = list(session.camera_names)
    sel = parse_frames(frames, session.frames)
    if len(sel) < 2:
        raise InputError(f"{session.path}: {len(sel)} frame selected; tracking needs at least two")
    if isinstance(cloud, (str, Path)):
        cloud = read_point_cloud(cloud)
    if template is None:
        template = cloud.camera_names[0] if cloud is not None and cloud.camera_names else default_template(session)
    if template not in names:
        raise InputError(f"template {template!r}: not a camera of {session.path} ({', '.join(names)})")
    three_d = session.calibrated and len(names) >= 2
    if not three_d:
        if len(names) > 1:
            messages.append(f"no calibration: tracking in 2-D in the template camera {template!r} only")
        names = [template]
        params = params.replace(min_cameras=1)
    cams = [session.camera(n) for n in names] if three_d else None
    t_idx = names.index(template)
    interp = params.lsm.interpolation

    def raw_image(name, frame):
        try:
            img = session.image(name, frame)
        except FileNotFoundError as e:
            raise InputError(f"{session.path}: frame {frame} is missing in a camera ({e})") from None
        return img if wallis is None else wallis.apply(img, f"{name} frame {frame}")

    def load(frame):
        return [prepare_image(raw_image(n, frame), interp, f"{n} frame {frame}") for n in names]

    # σ̂0 thresholds in the grey levels of this sequence (bit depth, noise), from its first images
    raw0 = [raw_image(n, sel[0]) for n in names]
    params, grey_factor = params.for_images(raw0[t_idx], [im for c, im in enumerate(raw0) if c != t_idx])
    if grey_factor != 1.0:
        messages.append(f"grey levels: the LSM's max sigma 0 x {grey_factor:.3g} (white level and noise of the images)")
    del raw0
    # the refill measurements: the measurement defaults without restarts (a refill only fills sparse tessels of a
    # surface the tracked points already cover; the first frame's measurement keeps them)
    dense_params = dense_preset(measure_preset, pixel_shift=params.pixel_shift)
    refill_params = dense_params.replace(restarts=0)

    clouds = _clouds_folder(clouds, session, names, repr(refill_params), messages, wallis)

    def measure(frame, refill=False):
        t0 = time.perf_counter()
        if refill and clouds is not None and cloud_path(clouds, frame).exists():
            try:
                return cloud_observations(
                    read_point_cloud(cloud_path(clouds, frame)), names, cams, only_known=not three_d
                )
            finally:
                timings["measure"] += time.perf_counter() - t0
        try:
            m = measure_session(
                session,
                frame=frame,
                template=template,
                params=refill_params if refill else dense_params,
                wallis=wallis,
            )
        except InputError as e:
            if not refill:
                raise
            messages.append(f"frame {frame}: no surface measurement for the refill ({e})")
            return None
        finally:
            timings["measure"] += time.perf_counter() - t0
        if m.cloud is None or len(m.cloud) == 0:
            return None
        return cloud_observations(m.cloud, names, cams)

    log_path, state_path = _log_path(out), _state_path(out)
    header = {
        "session": str(session.path),
        "cameras": names,
        "template": template,
        "three_d": three_d,
        "frames": [int(sel[0]), int(sel[-1])],
        "params": repr(params),
        "wallis": None if wallis is None else wallis.to_dict(),
    }
    lock = OutputLock(out)
    lock.__enter__()
    try:
        refilled = 0
        if resume and log_path.exists() and state_path.exists():
            old, _ = iter_chunk_log(log_path)  # the header only (the rows are not read)
            if {k: old.get(k) for k in header} != header:
                raise InputError(f"{log_path}: partial results of another run (other session, cameras or options)")
            z = np.load(state_path)
            n_chunks = int(z["chunks"])
            truncate_chunk_log(log_path, n_chunks)
            st = _restore(z, raw_image, names, params, interp)
            next_id = int(z["next_id"])
            refilled = int(z["refilled"])
            messages.append(f"resumed after frame {st.frame}")
            log = TrajectoryLog(log_path, names, three_d, header, resume=True)
            pos = sel.index(st.frame)
            images = load(st.frame)
        else:
            remove_partial(log_path, state_path)
            f0 = sel[0]
            images = load(f0)
            if cloud is None:
                obs = measure(f0)
                if obs is None:
                    raise InputError(f"{session.path}: frame {f0}: the surface measurement found no point to track")
                uv0, aff0 = obs
                xyz0 = cov0 = None
            elif three_d:
                uv0, aff0 = cloud_observations(cloud, names, cams)
                xyz0, cov0 = cloud.xyz, cloud.cov
            else:
                uv0, aff0 = cloud_observations(cloud, names, only_known=True)
                xyz0 = cov0 = None
            if not three_d and uv0.shape[1] != 1:
                uv0, aff0 = uv0[:, [0]], aff0[:, [0]]
            keep = np.isfinite(uv0[:, t_idx]).all(axis=1)
            uv0, aff0 = uv0[keep], aff0[keep]
            n0 = len(uv0)
            st = new_state(f0, np.arange(n0), uv0, np.full_like(uv0, np.nan), aff0, images, params, origin=0)
            next_id = n0
            log = TrajectoryLog(log_path, names, three_d, header)
            if three_d:
                if xyz0 is None:
                    xyz0, cov0 = _intersect(cams, st)
                else:
                    xyz0, cov0 = xyz0[keep], (cov0[keep] if cov0 is not None else np.full((n0, 3, 3), np.nan))
            log.write_frame(f0, st.point_id, st.origin, st.uv, st.sigma_uv, xyz0, cov0)
            pos = 0
            _save_state(state_path, st, {"chunks": 1, "next_id": next_id, "refilled": refilled})
        chunks = int(np.load(state_path)["chunks"])
        ends: dict = {}
        blind: set = set()
        for q in range(pos, len(sel) - 1):
            f_next = sel[q + 1]
            t0 = time.perf_counter()
            images_next = load(f_next)
            res = track_step(st, images, images_next, cams, params, template=t_idx)
            timings["track"] += time.perf_counter() - t0
            st = res.state
            st.frame = f_next
            for code in res.ended_status:
                name = S.status_name(code)
                ends[name] = ends.get(name, 0) + 1
            xyz, cov = res.xyz, res.cov
            if (q + 1) % params.measure_every == 0 and q + 1 < len(sel) - 1:
                obs = measure(f_next, refill=True)
                if obs is not None:
                    size = session.camera(template).size if three_d else np.shape(images_next[t_idx])[::-1]
                    st, xyz, cov, added = _refill(st, obs, xyz, cov, next_id, images_next, cams, params, t_idx, size)
                    next_id += added
                    refilled += len(st) - len(res.state)
            t0 = time.perf_counter()
            log.write_frame(
                f_next, st.point_id, st.origin, st.uv, st.sigma_uv, xyz, cov, res.ended_id, res.ended_status
            )
            chunks += 1
            _save_state(state_path, st, {"chunks": chunks, "next_id": next_id, "refilled": refilled})
            timings["write"] += time.perf_counter() - t0
            images = images_next
            if callback is not None:
                callback((q + 1) / (len(sel) - 1))
            if len(st) == 0:
                messages.append(f"every trajectory ended at frame {f_next}")
                break
            for c, name in enumerate(names):
                if c != t_idx and name not in blind and not np.isfinite(st.uv[:, c, 0]).any():
                    blind.add(name)
                    messages.append(f"camera {name!r} sees no tracked point from frame {f_next} on")
        if len(st):
            ends[S.status_name(S.TRACK_END_OF_SEQUENCE)] = len(st)  # still tracked at the last frame
        log.close()
        t0 = time.perf_counter()
        metadata = {
            "session": str(session.path),
            "template": template,
            "parameters": repr(params),
            "wallis": None if wallis is None else wallis.to_dict(),
            "software": _version(),
        }
        summary = finalize(log_path, out, frame_rate_hz=frame_rate_hz, metadata=metadata)
        timings["write"] += time.perf_counter() - t0
        remove_partial(log_path, state_path)
    finally:
        lock.__exit__(None, None, None)
    timings["total"] = time.perf_counter() - t_start
    return TrackSummary(
        out,
        summary["frames"],
        summary["trajectories"],
        summary["point_frames"],
        summary["per_frame"],
        summary["mean_length"],
        ends,
        refilled,
        timings,
        tuple(messages),
    )


def _clouds_folder(clouds, session, names, refill_params: str, messages: list, wallis=None):
    """The clouds folder for the refill (None when not given), checked against this session (its manifest)."""
    if clouds is None:
        return None
    clouds = Path(clouds)
    if not clouds.is_dir():
        raise InputError(f"clouds {clouds}: not a folder")
    m = read_manifest(clouds)
    if m is None:
        raise InputError(f"clouds {clouds}: no {MANIFEST}; give a folder written by `dapuzzo measure --frames`")
    if m.get("session") != str(session.path.resolve()) or m.get("cameras") != list(session.camera_names):
        raise InputError(
            f"{clouds / MANIFEST}: clouds of another session or camera set ({m.get('session')}, cameras "
            f"{m.get('cameras')}; this run {session.path.resolve()}, cameras {list(session.camera_names)})"
        )
    if not set(names) <= set(m.get("cameras", ())) or m.get("params") != refill_params:
        messages.append(f"clouds {clouds}: measured with other options than the refill's (its params differ)")
    if repr(("wallis", None if wallis is None else repr(wallis))) not in str(m.get("options", "")):
        messages.append(f"clouds {clouds}: measured with another Wallis prefilter than this run's ({wallis!r})")
    return clouds


def _refill(st: TrackState, obs, xyz, cov, next_id: int, images, cams, params: TrackParams, t_idx: int, size):
    """The density check of fig. 7.6 at the state's frame: new trajectories (origin 1) from the surface
    measurement ``obs`` = (uv (m, k, 2), affines (m, k, 4)) in the tessels below the density threshold.
    Returns (state, xyz, cov, ids used)."""
    muv, maff = obs
    if cams is None:
        muv, maff = muv[:, [t_idx]], maff[:, [t_idx]]
    cand = refill_candidates(
        st.uv[:, t_idx], muv[:, t_idx], size, params.tessel, params.density_fraction, params.pixel_shift
    )
    if len(cand) == 0:
        return st, xyz, cov, 0
    add = new_state(
        st.frame,
        np.arange(next_id, next_id + len(cand)),
        muv[cand],
        np.full_like(muv[cand], np.nan),
        maff[cand],
        images,
        params,
        origin=1,
        pool=st.pool,
    )
    keep = np.isfinite(add.uv[:, t_idx]).all(axis=1)
    if cams is not None and keep.any():
        xa, ca = _intersect(cams, add.subset(keep))
        good = np.zeros(len(add), bool)
        good[np.nonzero(keep)[0][np.isfinite(xa).all(axis=1)]] = True
        ok = good[keep]
        xyz = np.concatenate([xyz, xa[ok]]) if xyz is not None else xa[ok]
        cov = np.concatenate([cov, ca[ok]]) if cov is not None else ca[ok]
        keep = good
    st.pool.release(add.slot[~keep])
    return TrackState.concat(st, add.subset(keep)), xyz, cov, len(cand)


def _intersect(cams, st: TrackState):
    """3-D positions and covariances of a state's points from their current image positions."""
    sig = np.where(np.isfinite(st.sigma_uv), st.sigma_uv, 0.05)
    inter = forward_intersection(cams, st.uv, sig, variance="pooled", blunder_mm=None)
    return inter.xyz, inter.cov


def _restore(z, raw_image, names, params, interp) -> TrackState:
    """The tracker's state from a saved state file: arrays as saved, the reference patches extracted again from
    the images of their reference frames."""
    arrays = {f: z[f] for f in TrackState.ARRAYS}
    frame = int(z["frame"])
    n, k = arrays["uv"].shape[:2]
    px, py = params.lsm.patch_xy
    half = patch_half(px // 2, py // 2)
    pool = PatchPool.for_lsm(k, params.lsm)
    arrays["slot"] = pool.alloc(n)
    for c, name in enumerate(names):
        for f in np.unique(arrays["ref_frame"][:, c]):
            sel = np.nonzero(arrays["ref_frame"][:, c] == f)[0]
            img = prepare_image(raw_image(name, int(f)), interp, f"{name} frame {f}")
            p, _ = extract_patches(img, arrays["ref_uv"][sel, c], half, INTERPOLATIONS[interp])
            pool.store(c, arrays["slot"][sel], p)
    return TrackState(frame=frame, pool=pool, **arrays)


def _version() -> str:
    from dapuzzo_nb import __version__

    return __version__


__all__ = ["TrackSummary", "track_session", "parse_frames", "cloud_observations"]
