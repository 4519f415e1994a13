"""Sequence measurement on Dask: frames per second against the number of local workers, and the cost figures of
docs/scale.md.

    python bench/sequence.py --json bench/out/sequence.json [--frames 8] [--scale 0.6] [--workers 1,2]
                             [--repeats 3] [--step 2] [--compile] [--sequence DIR]

One sequence (the nodding dummy head with the projected pattern, validation triplet, rendered once into
``bench/out/sequences/``, or ``--sequence DIR``), measured by :func:`dapuzzo_nb.pipeline.sequence.measure_sequence`
into a fresh folder per run:

- ``serial``: the in-process loop (``workers=0``), the reference;
- ``local:N`` for every N of ``--workers``: a LocalCluster of N one-thread processes (``NUMBA_NUM_THREADS=1``).

Before timing, a fresh process measures one frame so that numba's cache is warm: every process (this one and the
workers) then loads the same compiled kernels, and the clouds of every run must be byte-identical (checked).
Reported per run (medians of ``--repeats``): frames per second over the frames (``timings_s["frames"]``: from the
first task submitted to the last result), the wall time with the cluster's start, seconds per frame of a task,
the first task of each worker against its later ones (loading the kernels from the cache), and the ratio
local:2 / local:1 of the frames per second (target >= 1.7 on 2 free cores). Per frame: points, image bytes read
(the PNG files of every camera), cloud bytes written. ``--compile``: the first frame in a fresh process with an
empty ``NUMBA_CACHE_DIR`` (the compile time a worker pays without a shared cache) and with the warm cache. The
load average (``os.getloadavg``) is stored before and after each run: the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dapuzzo_nb.acquisition.session import Session
from dapuzzo_nb.pipeline.clouds import cloud_path
from dapuzzo_nb.pipeline.sequence import measure_sequence
from dapuzzo_nb.synth.session import write_dummy_head_session

HERE = Path(__file__).resolve().parent

_FIRST_FRAME = """
import sys, time
t0 = time.perf_counter()
from dapuzzo_nb.pipeline import measure_session
t1 = time.perf_counter()
m = measure_session(sys.argv[1], frame=int(sys.argv[2]), step=int(sys.argv[3]))
t2 = time.perf_counter()
m = measure_session(sys.argv[1], frame=int(sys.argv[2]), step=int(sys.argv[3]))
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _first_frame(session: Path, frame: int, step: int, cache_dir: str | None) -> dict:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    r = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", _FIRST_FRAME, str(session), str(frame), str(step)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    imp, first, second = (float(x) for x in r.stdout.split()[-3:])
    return {"import_s": imp, "first_frame_s": first, "second_frame_s": second, "overhead_s": first - second}


def _run(session, out: Path, step: int, workers: int) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    before = _load()
    t0 = time.perf_counter()
    res = measure_sequence(session, out_dir=out, step=step, workers=workers, show_progress=False)
    wall = time.perf_counter() - t0
    assert not res.errors, res.errors
    per_worker: dict = {}
    for f in sorted(res.written):
        per_worker.setdefault(res.written[f]["worker"], []).append(res.written[f]["time_s"])
    n = len(res.written)
    return {
        "scheduler": res.scheduler,
        "frames": n,
        "wall_s": wall,
        "frames_s": res.timings_s["frames"],
        "fps": n / res.timings_s["frames"],
        "cluster_start_s": res.timings_s.get("cluster", 0.0),
        "task_s_median": statistics.median(v["time_s"] for v in res.written.values()),
        "first_task_s": [v[0] for v in per_worker.values()],
        "later_task_s_median": [statistics.median(v[1:]) if len(v) > 1 else None for v in per_worker.values()],
        "load_before": before,
        "load_after": _load(),
        "files": {f: cloud_path(out, f).read_bytes() for f in res.written},
        "points": {f: res.written[f]["points"] for f in res.written},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--scale", type=float, default=0.6)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also the cold compile time of a fresh process")
    ap.add_argument("--sequence", default=None, help="a session folder instead of the rendered head")
    args = ap.parse_args(argv)
    if args.sequence:
        session = Path(args.sequence)
    else:
        session = HERE / "out" / "sequences" / f"head_projection_s{args.scale:g}_f{args.frames}"
        if not session.exists():
            t0 = time.perf_counter()
            write_dummy_head_session(session, scale=args.scale, frames=args.frames, motion="nod")
            print(f"rendered {session} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    s = Session.open(session)
    frames = s.frames
    image_bytes = statistics.median(sum(s.image_path(c, f).stat().st_size for c in s.camera_names) for f in frames)
    result: dict = {
        "session": str(session),
        "cameras": len(s.camera_names),
        "image_size": list(s.camera(s.camera_names[0]).size),
        "frames": len(frames),
        "step_px": args.step,
        "cpu_count": os.cpu_count(),
        "image_bytes_per_frame": image_bytes,
    }
    if args.compile:
        with tempfile.TemporaryDirectory() as cold:
            result["cold_process"] = _first_frame(session, frames[0], args.step, cold)
    result["warm_process"] = _first_frame(session, frames[0], args.step, None)  # also warms the cache
    plan = [("serial", 0)] + [(f"local:{n}", int(n)) for n in args.workers.split(",")]
    runs: dict = {name: [] for name, _ in plan}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for name, n in plan:
                r = _run(session, Path(tmp) / f"{name.replace(':', '_')}_{rep}", args.step, n)
                files = r.pop("files")
                if reference is None:
                    reference = files
                r["identical_to_serial"] = files == reference
                runs[name].append(r)
                print(
                    f"{name:8s} rep {rep}: {r['fps']:.3f} frames/s ({r['frames_s']:.1f} s for {r['frames']} frames, "
                    f"wall {r['wall_s']:.1f} s), identical {r['identical_to_serial']}, load {r['load_before']}",
                    file=sys.stderr,
                )
        result["cloud_bytes_per_frame"] = statistics.median(len(b) for b in reference.values())
    result["points_per_frame"] = statistics.median(runs["serial"][0]["points"].values())
    summary = {}
    for name, rs in runs.items():
        summary[name] = {
            "fps_median": statistics.median(r["fps"] for r in rs),
            "fps_runs": [round(r["fps"], 4) for r in rs],
            "task_s_median": statistics.median(r["task_s_median"] for r in rs),
            "wall_s_median": statistics.median(r["wall_s"] for r in rs),
            "cluster_start_s_median": statistics.median(r["cluster_start_s"] for r in rs),
            "first_task_s": [t for r in rs for t in r["first_task_s"]],
            "later_task_s_median": [t for r in rs for t in r["later_task_s_median"]],
            "identical_to_serial": all(r["identical_to_serial"] for r in rs),
            "load_average": [r["load_before"] for r in rs],
        }
    result["runs"] = summary
    if "local:1" in summary and "local:2" in summary:
        result["ratio_2_over_1_workers"] = summary["local:2"]["fps_median"] / summary["local:1"]["fps_median"]
    result["all_identical"] = all(v["identical_to_serial"] for v in summary.values())
    text = json.dumps(result, indent=1, default=str)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0 if result["all_identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
