"""``dapuzzo daemon start|stop|status|run``: the resident process that runs ``dapuzzo`` commands warm
(:mod:`dapuzzo_nb.cli.resident`)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "daemon",
        help="a resident process that runs the dapuzzo commands of this installation warm (imports and kernels "
        "loaded once)",
    )
    p.add_argument("action", choices=("start", "stop", "status", "run"), help="run: in the foreground")
    p.add_argument("--idle-exit", type=float, default=7200.0, metavar="S", help="stop after S s without a command")
    p.add_argument("--no-warm-up", action="store_true", help="do not run measure and compare once at the start")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S", help="start: wait at most S s for it")
    p.set_defaults(func=run)


def run(args) -> int:
    from dapuzzo_nb.cli import resident_client as resident
    from dapuzzo_nb.errors import InputError

    path = resident.socket_path()
    if not args.idle_exit > 0:
        raise InputError("--idle-exit must be > 0 seconds")
    if args.action == "status":
        st = resident.control("status", path)
        if st is None:
            print(f"dapuzzo daemon: not running ({path})")
            return 1
        up = time.time() - float(st["started"])
        stale = "" if st.get("fingerprint") == resident.code_fingerprint() else " (stale: the package changed since)"
        print(f"dapuzzo daemon: running{stale}, pid {st['pid']}, up {up:.0f} s, {st['served']} commands served, {path}")
        return 0
    if args.action == "stop":
        st = resident.control("stop", path)
        print("dapuzzo daemon: stopped" if st is not None else f"dapuzzo daemon: not running ({path})")
        return 0
    st = resident.control("status", path)
    if st is not None:
        if st.get("fingerprint") == resident.code_fingerprint():
            print(f"dapuzzo daemon: already running ({path})")
            return 0
        # it runs older code: replace it
        resident.control("stop", path)
        for _ in range(100):
            if resident.control("status", path, timeout_s=0.5) is None:
                break
            time.sleep(0.1)
        print("dapuzzo daemon: the running one had older code; stopped it")
    env = dict(os.environ)
    env.update(resident.SET_BY_RESIDENT)
    env.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    env["DAPUZZO_DAEMON"] = "0"  # the resident process's own commands (its warm-up) run in it
    cmd = [sys.executable, "-m", "dapuzzo_nb.cli.resident", "--socket", str(path), "--idle-exit", str(args.idle_exit)]
    if args.no_warm_up:
        cmd.append("--no-warm-up")
    if args.action == "run":
        return subprocess.call(cmd, env=env)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    log = Path(str(path) + ".log")
    with open(log, "ab") as logf:
        proc = subprocess.Popen(
            cmd, env=env, stdin=subprocess.DEVNULL, stdout=logf, stderr=logf, start_new_session=True
        )
    t0 = time.monotonic()
    while time.monotonic() - t0 < args.timeout:
        if proc.poll() is not None:
            print(f"dapuzzo daemon: did not start (exit {proc.returncode}); see {log}", file=sys.stderr)
            return 2
        if resident.control("status", path, timeout_s=1.0) is not None:
            print(f"dapuzzo daemon: ready, pid {proc.pid}, {time.monotonic() - t0:.1f} s ({path})")
            return 0
        time.sleep(0.2)
    proc.terminate()
    print(f"dapuzzo daemon: not ready after {args.timeout:g} s; stopped it; see {log}", file=sys.stderr)
    return 2
