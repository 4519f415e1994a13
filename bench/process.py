"""What users run: the whole ``dapuzzo`` processes beside the in-process library call of the same work.

    python bench/process.py --json bench/out/process.json [--repeats 3] [--scale 1.25] [--no-cold]
                            [--commands measure,compare,calibrate,track] [--second-seed 7] [--profile]

Sessions (rendered once into ``bench/out/sequences/``):

- the head: ``validation-triplet`` at scale 1.25 (three 800 × 600 cameras, two search images), seed 0, the
  projected random pattern (``projection=True``), one frame: the session of issue 17;
- a second head the code was not tuned on: seed ``--second-seed`` (another slide pattern, skin texture, noise
  and CMM), two frames of the ``turn`` motion, frame 1 measured (the head turned away from the rest pose);
- the reference field of the ``validation-triplet`` (640 × 480, noise σ 2 grey, seed 1, supersample 3) for
  ``dapuzzo calibrate --target field:reference_field.csv``;
- a short tracking sequence: 6 frames of the ``nod`` motion at scale 0.6, room light and the tracking skin.

For each command: the whole process (the ``dapuzzo`` entry point beside ``sys.executable``, else
``python -m dapuzzo_nb.cli.main``) warm (one run first fills the numba cache; then ``--repeats`` runs, the
median) and cold (one run with a fresh empty ``NUMBA_CACHE_DIR``), the peak RSS of each child (its own
``ru_maxrss`` from ``os.wait4`` in a small launcher process, not this process's peak), beside the in-process
function the CLI calls on the same inputs with the same options (a first call compiles and loads; then
``--repeats`` calls, the median; whole-process and in-process runs alternate so that a change of the
machine's load hits both):

- measure: ``dapuzzo measure SESSION --step 1 --out X.ply --quiet`` vs ``measure_session(SESSION, step=1)``;
  dense throughput = points of the cloud / wall time;
- compare: ``dapuzzo compare X.ply SESSION/reference/cmm_profiles.csv --quiet`` vs ``read_point_cloud`` +
  ``read_reference`` + ``compare_cloud_to_reference`` (the CLI's defaults);
- calibrate: ``dapuzzo calibrate FIELD --target field:reference_field.csv --out X.toml`` vs
  ``calibrate_session`` (the CLI's defaults);
- track: ``dapuzzo track SEQ --out X.parquet --quiet`` vs ``track_session(SEQ, out=X.parquet)``.

With ``--resident`` (default on; ``--no-resident`` off), each warm repeat also runs the command through a resident
process (``dapuzzo daemon start`` on a private socket, started after the first runs filled the cache; the command's
wall time is that of the ``dapuzzo`` client, the peak RSS that of the forked run, which the resident process
reports): what a user who keeps one running gets. The plain whole-process runs never use one
(``DAPUZZO_DAEMON=0``).

Targets (issue 17, on the 800 × 600 head at a pixel shift of 1): whole-process warm ≤ 1.2 × in-process,
cold ≤ warm + 20 s, peak RSS ≤ 600 MB, dense ≥ 100 k points/s warm. The load average and ``uptime`` are
recorded with every timing: the machine may be shared. ``--profile``: cProfile of one warm ``dapuzzo
measure`` process on the head (``bench/out/measure.prof``), the top functions printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"
TARGETS = {"ratio_warm_max": 1.2, "cold_minus_warm_max_s": 20.0, "peak_rss_max_mb": 600.0, "dense_min_per_s": 1e5}
DEFAULT_FREE = ("c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh")  # dapuzzo calibrate --free default


def machine_load() -> dict:
    """The load averages and the ``uptime`` line at this moment."""
    try:
        up = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        up = ""
    return {"loadavg": [round(x, 2) for x in os.getloadavg()], "uptime": up}


def dapuzzo_command() -> list[str]:
    """The ``dapuzzo`` entry point (pyproject ``[project.scripts]``) beside this interpreter, else ``-m``."""
    exe = Path(sys.executable).parent / "dapuzzo"
    return [str(exe)] if exe.is_file() and os.access(exe, os.X_OK) else [sys.executable, "-m", "dapuzzo_nb.cli.main"]


# A child's ru_maxrss starts at its parent's resident size when it is forked (Linux keeps the high-water mark across
# exec): a child of this process, which holds the in-process runs' memory, would report this process's peak. So each
# child is started by a small launcher (python -S, a few MB), which times it and reads its own peak with os.wait4.
_LAUNCHER = """
import json, os, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(p.pid, 0)
wall = time.perf_counter() - t0
with open(sys.argv[1], "w") as f:
    json.dump({"wall_s": wall, "maxrss_kb": usage.ru_maxrss, "rc": os.waitstatus_to_exitcode(status)}, f)
"""


def run_child(argv, *, env: dict | None = None, log: Path | None = None) -> dict:
    """Run one child process; wall time [s], its own peak RSS [MB], exit code, the load before it."""
    before = machine_load()
    with tempfile.TemporaryDirectory() as tmp:
        res_path = Path(tmp) / "child.json"
        with open(log if log is not None else os.devnull, "w") as out:
            subprocess.run(
                [sys.executable, "-S", "-c", _LAUNCHER, str(res_path), *map(str, argv)],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                check=True,
            )
        r = json.loads(res_path.read_text())
    if r["rc"] != 0:
        tail = log.read_text(errors="replace")[-2000:] if log is not None and log.is_file() else ""
        raise RuntimeError(f"{' '.join(map(str, argv))}: exit {r['rc']}\n{tail}")
    return {"wall_s": r["wall_s"], "rss_mb": r["maxrss_kb"] / 1024.0, "rc": r["rc"], "load": before}


def time_call(fn) -> dict:
    before = machine_load()
    t0 = time.perf_counter()
    value = fn()
    return {"wall_s": time.perf_counter() - t0, "value": value, "load": before}


def _remove(paths) -> None:
    for p in paths:
        p = Path(p)
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def run_resident(argv, socket_path: Path, log: Path) -> dict:
    """One command through the resident process on ``socket_path``: the client's wall time, the forked run's peak
    RSS [MB] (reported by the resident process)."""
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        env = {
            **os.environ,
            "DAPUZZO_DAEMON": "require",
            "DAPUZZO_DAEMON_SOCKET": str(socket_path),
            "DAPUZZO_DAEMON_STATS": str(stats),
        }
        r = run_child(argv, env=env, log=log)
        st = json.loads(stats.read_text())
    r["rss_mb"] = st["maxrss_kb"] / 1024.0
    return r


def time_pair(
    argv, in_process, outputs, *, repeats: int = 3, cold: bool = True, work: Path, resident: Path | None = None
) -> dict:
    """The whole process (warm runs, a cold one), the same through the resident process on the socket ``resident``
    (None: not), and the in-process call, alternating; the figures as a dict.

    argv: the command line; in_process(): the same work in this process, returns the count of its result (points,
    point-frames) or None; outputs: the files a run writes (removed before each run)."""
    logs = work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    name = "_".join(Path(str(a)).name for a in argv[1:3] if not str(a).startswith("-"))  # command_input
    _remove(outputs)
    first = run_child(argv, log=logs / f"{name}_first.log")  # fills the numba cache (or loads it)
    first_call = time_call(in_process)  # compiles / loads in this process
    warm, inproc, res_runs = [], [], []
    for i in range(repeats):
        _remove(outputs)
        warm.append(run_child(argv, log=logs / f"{name}_warm{i}.log"))
        if resident is not None:
            _remove(outputs)
            res_runs.append(run_resident(argv, resident, logs / f"{name}_resident{i}.log"))
        inproc.append(time_call(in_process))
    cold_run = cold_alone = None
    if cold:
        # as users get it (pipeline.precompile's helper process where it applies), then with the helper off
        for helper in ("1", "0") if argv[1] == "measure" else ("1",):
            _remove(outputs)
            cache = Path(tempfile.mkdtemp(prefix="numba_cold_"))
            env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "DAPUZZO_BACKGROUND_COMPILE": helper}
            try:
                r = run_child(argv, env=env, log=logs / f"{name}_cold{'' if helper == '1' else '_alone'}.log")
            finally:
                _wait_for_helper(cache)
                shutil.rmtree(cache, ignore_errors=True)
            if helper == "1":
                cold_run = r
            else:
                cold_alone = r
    w = statistics.median(r["wall_s"] for r in warm)
    ip = statistics.median(r["wall_s"] for r in inproc)
    res = {
        "argv": [Path(str(argv[0])).name, *map(str, argv[1:])],
        "whole_warm_s": round(w, 3),
        "whole_warm_runs_s": [round(r["wall_s"], 3) for r in warm],
        "whole_first_s": round(first["wall_s"], 3),
        "in_process_s": round(ip, 3),
        "in_process_runs_s": [round(r["wall_s"], 3) for r in inproc],
        "in_process_first_s": round(first_call["wall_s"], 3),
        "ratio_whole_over_in_process": round(w / ip, 3) if ip > 0 else math.inf,
        "peak_rss_mb": round(max(r["rss_mb"] for r in [first, *warm, *([cold_run] if cold_run else [])]), 1),
        "peak_rss_warm_mb": round(statistics.median(r["rss_mb"] for r in warm), 1),
        "count": inproc[-1]["value"],
        "loads": [r["load"] for r in [first, *warm, *inproc, *([cold_run] if cold_run else [])]],
    }
    if res_runs:
        rw = statistics.median(r["wall_s"] for r in res_runs)
        res["resident_warm_s"] = round(rw, 3)
        res["resident_runs_s"] = [round(r["wall_s"], 3) for r in res_runs]
        res["ratio_resident_over_in_process"] = round(rw / ip, 3) if ip > 0 else math.inf
        res["peak_rss_resident_mb"] = round(max(r["rss_mb"] for r in res_runs), 1)
    if cold_run is not None:
        res["whole_cold_s"] = round(cold_run["wall_s"], 3)
        res["cold_minus_warm_s"] = round(cold_run["wall_s"] - w, 3)
        res["peak_rss_cold_mb"] = round(cold_run["rss_mb"], 1)
    if cold_alone is not None:
        res["whole_cold_without_helper_s"] = round(cold_alone["wall_s"], 3)
        res["cold_minus_warm_without_helper_s"] = round(cold_alone["wall_s"] - w, 3)
    return res


def _wait_for_helper(cache: Path, timeout_s: float = 120.0):
    """Wait until the compile helper of a cold run (pipeline.precompile, its lock file in the cache) is done, so
    that it does not load the next run."""
    from dapuzzo_nb.pipeline.precompile import LOCK

    t0 = time.monotonic()
    while any(cache.rglob(LOCK)) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.5)


# ---------------------------------------------------------------------------------------------- the sessions


def _cached(folder: Path, make) -> Path:
    """``make(tmp)`` renders into a temporary folder beside ``folder``, renamed when complete."""
    if (folder / ".complete").is_file():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=folder.name + ".tmp"))
    shutil.rmtree(tmp)
    make(tmp)
    (tmp / ".complete").write_text("")
    if folder.exists():
        shutil.rmtree(folder)
    os.rename(tmp, folder)
    return folder


def head_session(
    root: Path, *, scale: float = 1.25, seed: int = 0, frames: int = 1, motion: str = "nod", tracking: bool = False
) -> Path:
    """A dummy-head session of the validation triplet (scale 1.25: 800 × 600); ``tracking``: room light and the
    tracking skin (a sequence), else the projected pattern (measuring)."""
    from dapuzzo_nb.synth.render import tracking_skin
    from dapuzzo_nb.synth.session import write_dummy_head_session

    kind = "skin" if tracking else "proj"
    folder = Path(root) / f"head_validation-triplet_s{scale:g}_seed{seed}_{motion}{frames}f_{kind}"

    def make(tmp):
        write_dummy_head_session(
            tmp,
            rig="validation-triplet",
            seed=seed,
            projection=not tracking,
            scale=scale,
            settings=tracking_skin(scale) if tracking else None,
            frames=frames,
            motion=motion,
        )

    return _cached(folder, make)


def field_session(root: Path, *, scale: float = 1.0, seed: int = 1) -> Path:
    """The reference field of the validation triplet (noise σ 2 grey, supersample 3)."""
    from dapuzzo_nb.synth.rigs import rig
    from dapuzzo_nb.synth.targets import write_field_session

    folder = Path(root) / f"field_validation-triplet_s{scale:g}_seed{seed}"
    return _cached(
        folder,
        lambda tmp: write_field_session(
            tmp, rig("validation-triplet", scale=scale), noise_sigma=2.0, seed=seed, supersample=3
        ),
    )


# ------------------------------------------------------------------------------------------------ the commands


def bench_measure(session: Path, work: Path, *, step: int = 1, frame: int | None = None, **kw) -> dict:
    from dapuzzo_nb.pipeline import measure_session

    out = work / f"{session.name}_step{step}.ply"
    argv = [*dapuzzo_command(), "measure", session, "--step", step, "--out", out, "--quiet"]
    argv += ["--frame", frame] if frame is not None else []
    outputs = [out, out.with_suffix(".vtp"), out.parent / (out.name + ".partial")]

    def in_process():
        return len(measure_session(session, step=step, frame=frame).cloud)

    res = time_pair(argv, in_process, outputs, work=work, **kw)
    from dapuzzo_nb.surface import read_point_cloud

    res["points"] = res["count"]
    res["cloud_points_cli"] = len(read_point_cloud(out))
    res["points_per_s_whole"] = round(res["points"] / res["whole_warm_s"])
    res["points_per_s_in_process"] = round(res["points"] / res["in_process_s"])
    res["cloud"] = str(out)
    return res


def bench_compare(cloud: Path, reference: Path, work: Path, **kw) -> dict:
    from dapuzzo_nb.compare.pipeline import compare_cloud_to_reference
    from dapuzzo_nb.compare.reference import read_reference
    from dapuzzo_nb.surface.io import read_point_cloud

    argv = [*dapuzzo_command(), "compare", cloud, reference, "--quiet"]

    def in_process():
        c = read_point_cloud(cloud)
        ref, _ = read_reference(reference)
        res = compare_cloud_to_reference(
            c.xyz, ref, method="3nn", curvature_radius_mm=5.0, icp_options={"max_iterations": 100}
        )
        return int(res.n_used)

    res = time_pair(argv, in_process, [], work=work, **kw)
    res["reference_points_used"] = res["count"]
    return res


def bench_calibrate(field: Path, work: Path, **kw) -> dict:
    from dapuzzo_nb.calibration.chessboard import ChessboardOptions
    from dapuzzo_nb.calibration.session import calibrate_session

    out = work / f"{field.name}.toml"
    argv = [*dapuzzo_command(), "calibrate", field, "--target", "field:reference_field.csv", "--out", out]

    def in_process():
        res = calibrate_session(field, "field:reference_field.csv", free=DEFAULT_FREE, chessboard=ChessboardOptions())
        return round(float(res.sigma0_px), 5)

    return time_pair(argv, in_process, [out], work=work, **kw)


def bench_track(seq: Path, work: Path, **kw) -> dict:
    from dapuzzo_nb.pipeline.track import track_session

    out = work / f"{seq.name}.parquet"
    side = [out.parent / (out.name + s) for s in (".partial", ".state.npz", ".lock")]
    argv = [*dapuzzo_command(), "track", seq, "--out", out, "--quiet"]
    inproc_out = work / f"{seq.name}_in_process.parquet"

    def in_process():
        _remove([inproc_out, *[inproc_out.parent / (inproc_out.name + s) for s in (".partial", ".state.npz")]])
        return int(track_session(seq, out=inproc_out).point_frames)

    res = time_pair(argv, in_process, [out, *side], work=work, **kw)
    res["point_frames"] = res["count"]
    res["point_frames_per_s_whole"] = round(res["count"] / res["whole_warm_s"])
    res["point_frames_per_s_in_process"] = round(res["count"] / res["in_process_s"])
    return res


def start_resident(work: Path) -> Path:
    """``dapuzzo daemon start`` on a private socket under ``work`` (its warm-up fills or loads the numba cache)."""
    sock = work / "resident.sock"
    env = {**os.environ, "DAPUZZO_DAEMON_SOCKET": str(sock), "DAPUZZO_DAEMON": "0"}
    subprocess.run([*dapuzzo_command(), "daemon", "start"], env=env, check=True, capture_output=True, timeout=900)
    return sock


def stop_resident(sock: Path) -> None:
    env = {**os.environ, "DAPUZZO_DAEMON_SOCKET": str(sock), "DAPUZZO_DAEMON": "0"}
    subprocess.run([*dapuzzo_command(), "daemon", "stop"], env=env, capture_output=True, timeout=60)


def judge(res: dict, *, dense: bool) -> dict:
    """Pass/fail of the issue-17 targets for one row (None where the figure was not measured)."""
    out = {
        "ratio_ok": res["ratio_whole_over_in_process"] <= TARGETS["ratio_warm_max"],
        "rss_ok": res["peak_rss_mb"] <= TARGETS["peak_rss_max_mb"],
        "cold_ok": res["cold_minus_warm_s"] <= TARGETS["cold_minus_warm_max_s"] if "cold_minus_warm_s" in res else None,
    }
    if "ratio_resident_over_in_process" in res:
        out["ratio_resident_ok"] = res["ratio_resident_over_in_process"] <= TARGETS["ratio_warm_max"]
    if dense:
        out["dense_ok"] = res["points_per_s_whole"] >= TARGETS["dense_min_per_s"]
    return out


def profile_measure(session: Path, work: Path, *, step: int = 1, top: int = 30) -> str:
    """cProfile of one ``dapuzzo measure`` process (warm cache); the top functions by cumulative time."""
    import pstats

    out = work / f"{session.name}_profiled.ply"
    prof = OUT / "measure.prof"
    _remove([out, out.with_suffix(".vtp")])
    argv = [sys.executable, "-m", "cProfile", "-o", prof, "-m", "dapuzzo_nb.cli.main"]
    argv += ["measure", session, "--step", step, "--out", out, "--quiet"]
    # the console script ends with os._exit, which would skip cProfile's writing of the profile
    r = run_child(argv, env={**os.environ, "DAPUZZO_CLEAN_EXIT": "1"}, log=work / "logs" / "profile.log")
    import io

    s = io.StringIO()
    pstats.Stats(str(prof), stream=s).sort_stats("cumulative").print_stats(top)
    return f"profiled run {r['wall_s']:.2f} s (load {r['load']['loadavg']})\n{s.getvalue()}"


ROW_COLUMNS = [
    "command",
    "session",
    "whole_warm_s",
    "in_process_s",
    "ratio_whole_over_in_process",
    "resident_warm_s",
    "ratio_resident_over_in_process",
    "whole_cold_s",
    "cold_minus_warm_s",
    "cold_minus_warm_without_helper_s",
    "peak_rss_mb",
    "count",
    "per_s_whole",
    "per_s_in_process",
]


def table(rows: list[dict]):
    import pandas as pd

    flat = []
    for r in rows:
        d = {k: r.get(k) for k in ROW_COLUMNS}
        d["error"] = "yes (see JSON)" if r.get("error") else ""
        d["per_s_whole"] = r.get("points_per_s_whole", r.get("point_frames_per_s_whole"))
        d["per_s_in_process"] = r.get("points_per_s_in_process", r.get("point_frames_per_s_in_process"))
        d.update(r.get("targets", {}))
        flat.append(d)
    return pd.DataFrame(flat)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default=str(OUT / "process.json"), help="output JSON (default bench/out/process.json)")
    ap.add_argument("--repeats", type=int, default=3, help="warm runs of each (median; default 3)")
    ap.add_argument("--scale", type=float, default=1.25, help="head image scale (1.25: 800 x 600)")
    ap.add_argument("--step", type=int, default=1, help="pixel shift of dapuzzo measure (default 1)")
    ap.add_argument("--second-seed", type=int, default=7, help="seed of the second head (turn motion, frame 1)")
    ap.add_argument("--no-second", action="store_true", help="skip the second head")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold runs (a fresh numba cache each)")
    ap.add_argument("--commands", default="measure,compare,calibrate,track")
    ap.add_argument("--track-frames", type=int, default=6)
    ap.add_argument("--track-scale", type=float, default=0.6)
    ap.add_argument("--profile", action="store_true", help="also cProfile one dapuzzo measure process")
    ap.add_argument("--no-resident", action="store_true", help="skip the runs through a resident process")
    args = ap.parse_args(argv)
    os.environ["DAPUZZO_DAEMON"] = "0"  # the plain whole-process runs run on their own
    commands = [c.strip() for c in args.commands.split(",") if c.strip()]
    warnings.filterwarnings("ignore", message="seeds: |filters: |intersection: ")  # the in-process runs' notes
    root = OUT / "sequences"
    work = OUT / "process_work"
    work.mkdir(parents=True, exist_ok=True)
    kw = {"repeats": args.repeats, "cold": not args.no_cold}
    resident = None if args.no_resident else start_resident(work)
    kw["resident"] = resident
    meta = {"start": machine_load(), "python": sys.executable, "command": dapuzzo_command(), "cpus": os.cpu_count()}
    rows = []
    heads = [("head seed 0 (issue 17)", head_session(root, scale=args.scale, seed=0), None)]
    if not args.no_second:
        s2 = head_session(root, scale=args.scale, seed=args.second_seed, frames=2, motion="turn")
        heads.append((f"head seed {args.second_seed}, turn frame 1 (not tuned on)", s2, 1))
    for label, ses, frame in heads:
        if "measure" in commands or "compare" in commands:
            print(f"measure: {label} ({ses.name})", flush=True)
            m = bench_measure(ses, work, step=args.step, frame=frame, **kw)
            m.update(command="measure", session=label, targets=judge(m, dense=True))
            rows.append(m)
            if "compare" in commands:
                print(f"compare: {label}", flush=True)
                try:
                    c = bench_compare(Path(m["cloud"]), ses / "reference" / "cmm_profiles.csv", work, **kw)
                    c.update(targets=judge(c, dense=False))
                except RuntimeError as exc:  # the command refused this input: a finding, reported as such
                    c = {"error": " ".join(str(exc).split())[-600:]}
                    print(f"compare failed: {c['error']}", flush=True)
                c.update(command="compare", session=label)
                rows.append(c)
    if "calibrate" in commands:
        print("calibrate: reference field", flush=True)
        c = bench_calibrate(field_session(root), work, **kw)
        c.update(
            command="calibrate", session="reference field, validation-triplet 640x480", targets=judge(c, dense=False)
        )
        rows.append(c)
    if "track" in commands:
        seq = head_session(root, scale=args.track_scale, seed=0, frames=args.track_frames, motion="nod", tracking=True)
        print(f"track: {seq.name}", flush=True)
        t = bench_track(seq, work, **kw)
        t.update(command="track", session=f"nod {args.track_frames} frames, scale {args.track_scale:g}")
        t["targets"] = judge(t, dense=False)
        rows.append(t)
    if resident is not None:
        stop_resident(resident)
    meta["end"] = machine_load()
    profile = profile_measure(heads[0][1], work, step=args.step) if args.profile else None
    import pandas as pd

    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(table(rows).to_string(index=False))
    print(f"targets: {TARGETS}")
    print(f"load at start {meta['start']['uptime']}\nload at end   {meta['end']['uptime']}")
    if profile:
        print(profile)
    doc = {"meta": meta, "targets": TARGETS, "rows": rows, "profile": profile}
    jp = Path(args.json)
    jp.parent.mkdir(parents=True, exist_ok=True)
    tmp = jp.with_name(jp.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str) + "\n")
    os.replace(tmp, jp)
    print(f"wrote {jp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
