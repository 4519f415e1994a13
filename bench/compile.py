"""Where a cold measurement's compile time goes: every numba kernel compiled by a first ``measure_session`` on a
fresh ``NUMBA_CACHE_DIR``, top level (called from Python) with the time of its nested compiles and its own part.

    python bench/compile.py [--session DIR] [--step 1] [--helper] [--json bench/out/compile.json]

The measurement runs in a child process with an empty cache (``--helper``: with pipeline.precompile's helper
process, as users get it; default off, to see every kernel in the measuring process). Times are wall-clock
seconds of numba's ``numba:compile`` events (typing, lowering, LLVM; a cache load is not an event). The default
session is bench/process.py's head (800 × 600, seed 0).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"


class CompileRecorder:
    """A numba event listener: (depth, kernel, inclusive s, own s, finished at s) of every compile."""

    def __init__(self):
        self.rows: list[tuple[int, str, float, float, float]] = []
        self._stack: list[list] = []
        self._t0 = time.perf_counter()

    def install(self):
        from numba.core import event

        rec = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                d = ev.data["dispatcher"]
                name = f"{d.py_func.__module__}.{d.py_func.__qualname__}".replace("dapuzzo_nb.", "")
                rec._stack.append([name, time.perf_counter(), 0.0, len(rec._stack)])

            def on_end(self, ev):
                name, t0, child, depth = rec._stack.pop()
                dt = time.perf_counter() - t0
                if rec._stack:
                    rec._stack[-1][2] += dt
                rec.rows.append((depth, name, dt, dt - child, time.perf_counter() - rec._t0))

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def uninstall(self):
        from numba.core import event

        event.unregister("numba:compile", self._listener)

    def summary(self) -> dict:
        top = sorted((r for r in self.rows if r[0] == 0), key=lambda r: -r[2])
        own: dict[str, float] = {}
        for r in self.rows:
            own[r[1]] = own.get(r[1], 0.0) + r[3]
        return {
            "top_level": [{"kernel": r[1], "inclusive_s": round(r[2], 3), "done_at_s": round(r[4], 2)} for r in top],
            "own": [{"kernel": k, "own_s": round(v, 3)} for k, v in sorted(own.items(), key=lambda kv: -kv[1])],
            "top_level_total_s": round(sum(r[2] for r in top), 3),
        }


def _child(session: str, step: int) -> None:
    import warnings

    warnings.simplefilter("ignore")
    rec = CompileRecorder().install()
    from dapuzzo_nb.pipeline import measure_session

    t0 = time.perf_counter()
    m = measure_session(session, step=step, grid_results=False)
    res = rec.summary()
    res.update(points=len(m.cloud), measure_s=round(time.perf_counter() - t0, 2))
    print(json.dumps(res))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", default=None, help="session folder (default: bench/process.py's head, seed 0)")
    ap.add_argument("--step", type=int, default=1)
    ap.add_argument("--helper", action="store_true", help="with pipeline.precompile's helper process")
    ap.add_argument("--json", default=str(OUT / "compile.json"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.session, a.step)
        return 0
    session = a.session
    if session is None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from process import head_session

        session = str(head_session(OUT / "sequences", scale=1.25, seed=0))
    cache = tempfile.mkdtemp(prefix="numba_compile_")
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "DAPUZZO_BACKGROUND_COMPILE": "1" if a.helper else "0"}
    cmd = [sys.executable, __file__, "--child", "--session", session, "--step", str(a.step)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        return r.returncode
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res.update(session=session, step=a.step, helper=a.helper, load=os.getloadavg())
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1))
    print(f"{'inclusive':>10} {'done at':>8}  top-level kernel (helper {'on' if a.helper else 'off'})")
    for row in res["top_level"]:
        print(f"{row['inclusive_s']:9.2f}s {row['done_at_s']:7.1f}s  {row['kernel']}")
    print(f"{res['top_level_total_s']:9.2f}s in all; measure_session {res['measure_s']} s; own parts, largest:")
    for row in res["own"][:8]:
        print(f"{row['own_s']:9.2f}s  {row['kernel']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
