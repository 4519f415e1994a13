"""Surface measurement of a whole sequence, frame by frame, on Dask distributed (thesis 7.7 at scale).

:func:`measure_sequence` measures every selected frame of a session with
:func:`dapuzzo_nb.pipeline.measure.measure_session` and writes one binary PLY per frame into a folder
(:mod:`dapuzzo_nb.pipeline.clouds`: ``frame_NNNNNN.ply`` and a manifest ``sequence.json``).

- Resumable: a frame whose cloud is in the folder is skipped; every cloud is written to a temporary file and
  renamed, so a killed run loses at most the frames in progress. A folder of another session, camera set or
  options is refused (the manifest).
- Bit-identical: the files hold no timestamp or host name; whichever scheduler or worker measured a frame, its
  file is the same byte for byte (each frame is measured alone, with one numba thread).
- Scale-out: by default a Dask ``LocalCluster`` of ``workers`` processes with one thread each; ``scheduler=
  "tcp://host:port"`` uses a running cluster (``dask scheduler`` / ``dask worker ADDRESS --nthreads 1``) through
  the same code path, a ``Client``. The tasks carry the session's *path*: the workers read the images themselves
  (a shared file system), only small summaries come back. ``workers=0`` or ``scheduler="serial"``: a plain loop
  in this process (the reference). A worker that dies mid-frame: the scheduler gives the frame to another worker
  (and ``retries`` more tries for an exception that is not an input error).
- Per-frame errors (a frame missing in a camera, an unreadable image, no 3-D point) are collected per frame; the
  other frames are still written (:class:`SequenceResult`).
"""

from __future__ import annotations

import hashlib
import os
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from dapuzzo_nb.acquisition.session import CALIBRATION_FILE, Session
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import OutputLock
from dapuzzo_nb.matching.dense import MatchingWarning
from dapuzzo_nb.matching.presets import DenseParams, dense_preset, resolve_wallis
from dapuzzo_nb.pipeline.clouds import MANIFEST, check_manifest, cloud_frames, cloud_path
from dapuzzo_nb.pipeline.measure import _resolve_template, measure_session
from dapuzzo_nb.pipeline.track import parse_frames
from dapuzzo_nb.progress import progress

#: seconds to wait for a scheduler that is given by address
CONNECT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class FrameSpec:
    """What a worker needs to measure one frame (small and picklable: the session's path, not its images)."""

    session: str
    out_dir: str
    template: str
    params: DenseParams
    options: tuple  # (key, value) pairs passed to measure_session
    run_id: str


@dataclass(frozen=True)
class SequenceResult:
    """What :func:`measure_sequence` did: the folder, the selected frames, per written frame its summary
    (``points``, ``time_s``, ``file``, ``worker``, ``messages``), the frames skipped (already written), per failed
    frame its message and kind ("input", "result" or "internal"), timings [s] (``total``, ``setup``, ``frames``)
    and the scheduler used ("serial", "local:N" or the address)."""

    out_dir: Path
    frames: list
    written: dict
    skipped: list
    errors: dict
    error_kinds: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)
    scheduler: str = "serial"

    def to_dict(self) -> dict:
        rows = []
        for f in self.frames:
            if f in self.written:
                rows.append({"frame": f, "status": "written", **self.written[f]})
            elif f in self.errors:
                rows.append({"frame": f, "status": "error", "kind": self.error_kinds.get(f), "error": self.errors[f]})
            else:
                rows.append({"frame": f, "status": "skipped", "file": str(cloud_path(self.out_dir, f))})
        return {
            "out": str(self.out_dir),
            "scheduler": self.scheduler,
            "frames": rows,
            "written": len(self.written),
            "skipped": len(self.skipped),
            "errors": len(self.errors),
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
        }


_cache: dict = {}


def _open_session(spec: FrameSpec) -> Session:
    """The session of this run, opened once per worker process and run."""
    if _cache.get("key") != (spec.run_id, spec.session):
        _cache["session"] = Session.open(spec.session, incomplete="keep")
        _cache["key"] = (spec.run_id, spec.session)
    return _cache["session"]


def measure_frame(spec: FrameSpec, frame: int, *, session: Session | None = None, threads: int | None = 1) -> dict:
    """Measure one frame and write its cloud (atomically); the task a worker runs. Returns a small summary:
    {"frame", "points", "time_s", "file", "worker", "numba_threads", "messages"} or, for an input error of this
    frame (a missing or unreadable image, no 3-D point), {"frame", "error", "kind"}. threads: numba threads for
    this task (set in the worker's thread: numba's thread count is per thread), None: leave as is."""
    t0 = time.perf_counter()
    if threads is not None:
        import numba

        numba.set_num_threads(int(threads))
    try:
        if session is None:
            session = _open_session(spec)
        missing = session.incomplete_frames.get(int(frame))
        if missing:
            raise InputError(
                f"{session.path}: frame {frame} is missing in camera(s) {', '.join(missing)} "
                f"(images/{missing[0]}/{int(frame):06d}.png)"
            )
        with warnings.catch_warnings():  # they are in m.messages, returned with the summary (no worker prints)
            warnings.simplefilter("ignore", MatchingWarning)
            m = measure_session(
                session, frame=int(frame), template=spec.template, params=spec.params, **dict(spec.options)
            )
    except (InputError, OSError) as e:
        return {"frame": int(frame), "error": str(e), "kind": "input"}
    if m.cloud is None or len(m.cloud) == 0:
        return {
            "frame": int(frame),
            "error": f"{spec.session}: frame {frame}: no 3-D point ({m.dense.n_points} grid nodes matched)",
            "kind": "result",
        }
    from dapuzzo_nb.surface import write_point_cloud

    path = write_point_cloud(cloud_path(spec.out_dir, frame), m.cloud)
    return {
        "frame": int(frame),
        "points": len(m.cloud),
        "time_s": time.perf_counter() - t0,
        "file": str(path),
        "worker": f"pid {os.getpid()}",
        "numba_threads": _numba_threads(),
        "messages": list(m.messages),
    }


def _numba_threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _manifest(session: Session, template: str, params: DenseParams, options: dict) -> dict:
    """What makes two runs' clouds the same: the session, its cameras, the files the measurement reads besides
    the images (calibration, roi.json, seeds.json: digests) and the options."""
    files = {"calibration": session.path / CALIBRATION_FILE, "roi": session.roi_path, "seeds": session.seeds_path}
    for key in ("roi", "seeds"):
        v = options.get(key)
        if isinstance(v, (str, Path)) and str(v) not in ("session", "auto"):
            files[key] = Path(v)
    return {
        "session": str(session.path.resolve()),
        "cameras": list(session.camera_names),
        "template": template,
        "params": repr(params),
        "options": repr(
            sorted((k, v if isinstance(v, (str, int, float, type(None))) else repr(v)) for k, v in options.items())
        ),
        "files": {k: _digest(Path(p)) for k, p in files.items()},
    }


def _select(session: Session, frames, every: int) -> list[int]:
    every = int(every)
    if every < 1:
        raise InputError(f"every {every}: must be >= 1")
    all_frames = sorted(set(session.frames) | set(session.incomplete_frames))
    return parse_frames(frames, all_frames)[::every]


def measure_sequence(
    session,
    *,
    out_dir,
    frames=None,
    every: int = 1,
    params: DenseParams | str = "dummy",
    step: int | None = None,
    template: str | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = True,
    retries: int = 2,
    callback=None,
    show_progress: bool = True,
    **options,
) -> SequenceResult:
    """Measure the frames ``frames`` ("A:B" inclusive, None: all; every ``every``-th of them) of a calibrated
    session and write one cloud per frame into ``out_dir`` (see the module docstring).

    params / step / template as :func:`~dapuzzo_nb.pipeline.measure.measure_session` (template resolved once,
    for every frame); ``options``: its other keywords (roi, seeds, min_images, variance, blunders,
    depth_range_mm, disparity_range_px, wallis). scheduler: None (a LocalCluster of ``workers`` processes, default 2),
    "serial" (in this process; also ``workers=0``) or a scheduler address ("tcp://host:8786"). resume: skip the
    frames already in ``out_dir`` (False: measure and replace them). retries: more tries of a frame whose task
    raised something other than an input error. callback(frame, summary) after each frame (summary as
    :func:`measure_frame` returns it).
    """
    t_start = time.perf_counter()
    allowed = {"roi", "seeds", "min_images", "variance", "blunders", "depth_range_mm", "disparity_range_px", "wallis"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise TypeError(f"measure_sequence: unknown options {unknown}")
    options["wallis"] = resolve_wallis(options.get("wallis", "preset"), params)  # a preset's by its name
    if not isinstance(session, Session):
        session = Session.open(session, incomplete="keep")
    if not session.calibrated:
        raise InputError(f"{session.path}: not calibrated (no {CALIBRATION_FILE}): a sequence of clouds needs one")
    if isinstance(params, str):
        params = dense_preset(params)
    if step is not None:
        params = params.replace(pixel_shift=int(step))
    params = params.validated()
    template = _resolve_template(session, template, options.get("roi", "session"), options.get("seeds", "session"))
    sel = _select(session, frames, every)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"out {out_dir}: a file, not a folder")
    if out_dir.resolve().is_relative_to(session.path.resolve() / "images"):
        raise InputError(f"out {out_dir}: inside the session's images (inputs are never overwritten)")
    out_dir.mkdir(parents=True, exist_ok=True)
    with OutputLock(out_dir / MANIFEST):  # one run at a time on a folder
        check_manifest(out_dir, _manifest(session, template, params, options))
        return _measure(
            session,
            out_dir,
            sel,
            template,
            params,
            options,
            scheduler,
            workers,
            resume,
            retries,
            callback,
            show_progress,
            t_start,
        )


def _measure(
    session,
    out_dir,
    sel,
    template,
    params,
    options,
    scheduler,
    workers,
    resume,
    retries,
    callback,
    show_progress,
    t_start,
) -> SequenceResult:
    done = set(cloud_frames(out_dir)) if resume else set()
    skipped = [f for f in sel if f in done]
    todo = [f for f in sel if f not in done]
    spec = FrameSpec(
        str(session.path.resolve()),
        str(out_dir.resolve()),
        template,
        params,
        tuple(sorted(options.items())),
        uuid.uuid4().hex,
    )
    serial = scheduler == "serial" or workers == 0
    written: dict = {}
    errors: dict = {}
    kinds: dict = {}
    internal: list = []

    def collect(summary: dict) -> None:
        f = summary["frame"]
        if "error" in summary:
            errors[f], kinds[f] = summary["error"], summary["kind"]
        else:
            written[f] = {k: v for k, v in summary.items() if k != "frame"}
        if callback is not None:
            callback(f, summary)

    timings = {"setup": time.perf_counter() - t_start}
    bar = progress(total=len(todo), desc="measure frames", disable=not show_progress or not todo)
    try:
        if serial or not todo:
            name = "serial"
            t0 = time.perf_counter()
            for f in todo:
                collect(measure_frame(spec, f, session=session, threads=None))
                bar.update(1)
        else:
            with _client(scheduler, workers) as (client, name):
                timings["cluster"] = time.perf_counter() - t_start - timings["setup"]
                t0 = time.perf_counter()
                _run_on(client, spec, todo, retries, collect, bar, internal)
        timings["frames"] = time.perf_counter() - t0
    finally:
        bar.close()
    timings["total"] = time.perf_counter() - t_start
    if internal:
        frames_s = ", ".join(str(f) for f, _ in internal)
        raise RuntimeError(f"measure_sequence: frames {frames_s} failed (a bug): {internal[0][1]!r}") from internal[0][
            1
        ]
    return SequenceResult(out_dir, sel, written, skipped, errors, kinds, timings, name)


def _run_on(client, spec: FrameSpec, todo, retries: int, collect, bar, internal: list) -> None:
    from distributed import as_completed

    futures = {
        client.submit(
            measure_frame, spec, f, key=f"dapuzzo-frame-{f:06d}-{spec.run_id}", retries=retries, pure=False
        ): f
        for f in todo
    }
    for fut in as_completed(futures):
        f = futures[fut]
        try:
            collect(fut.result())
        except Exception as e:  # a bug in the task or a worker killed too often: the other frames go on
            internal.append((f, e))
        bar.update(1)
        fut.release()


class _client:
    """A Dask ``Client``: on a new LocalCluster (``address`` None) of ``workers`` one-thread processes with
    ``NUMBA_NUM_THREADS=1``, or connected to ``address`` within :data:`CONNECT_TIMEOUT_S` (else InputError)."""

    def __init__(self, address, workers):
        self.address, self.workers = address, workers
        self.cluster = self.client = None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.address is None:
            n = 2 if self.workers is None else int(self.workers)
            if n < 1:
                raise InputError(f"workers {n}: must be >= 1 (0: serial, in this process)")
            self.cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
            )
            self.client = Client(self.cluster)
            return self.client, f"local:{n}"
        address = str(self.address)
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(
                f"scheduler {address}: no answer within {CONNECT_TIMEOUT_S:g} s ({type(e).__name__}: {e}); start one "
                "with `dask scheduler` or use --scheduler serial"
            ) from None
        return self.client, address

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False


__all__ = ["CONNECT_TIMEOUT_S", "FrameSpec", "SequenceResult", "measure_frame", "measure_sequence"]
