"""A resident ``dapuzzo`` process: the imports and the numba kernels loaded once, each command run in a fork of it.

A ``dapuzzo`` command pays, before and after its work, for the interpreter, the imports (numpy, scipy, numba,
OpenCV, the package: about 0.9 s), loading its numba kernels from the cache (about 0.3 s; a fresh cache compiles
them) and the first calls' dispatch. On an 800 × 600 triplet that is a third of a ``dapuzzo measure``
(docs/performance.md). ``dapuzzo daemon start`` starts a process that has done all of that once (it imports the
subcommands and runs ``measure`` and ``compare`` on a tiny generated session); while it runs, every ``dapuzzo``
command of the same installation is handed to it over a Unix socket and runs in a ``fork`` of it, with the
command's own standard input, output and error (the file descriptors are passed over the socket), working folder,
environment and umask. The exit code, messages, outputs and files are those of the same command run on its own;
Ctrl-C and ``kill`` of the command reach the forked run. Like mypy's ``dmypy``: opt-in, per user and per
installation (the socket's name comes from the Python prefix, the package folder and its version).

The command runs on its own instead (silently; ``DAPUZZO_DAEMON=require`` makes it an error) when:

- no resident process answers on the socket;
- the package's code changed since the resident process started (its ``.py`` files' sizes and times): that process
  then stops, so the next ``dapuzzo daemon start`` loads the new code;
- the environment differs in what the resident process read at its start: ``NUMBA_*`` (except
  ``NUMBA_NUM_THREADS`` up to the resident process's own), the BLAS / OpenMP thread counts, ``PYTHONPATH``,
  ``NUMPY_MADVISE_HUGEPAGE``.

The resident process uses numba's ``workqueue`` threading layer: GNU OpenMP (numba's default here) cannot run in a
fork of a process that used it. ``DAPUZZO_DAEMON=0`` never uses a resident process. The resident process stops
after ``--idle-exit`` seconds without a command (default 2 hours), on ``dapuzzo daemon stop`` or on SIGTERM.

The client side (what ``dapuzzo`` runs first) is :mod:`dapuzzo_nb.cli.resident_client`.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

from dapuzzo_nb.cli import main as cli_main
from dapuzzo_nb.cli.resident_client import (  # noqa: F401 - import_time_env and socket_path: this module's API too
    MAX_MESSAGE,
    code_fingerprint,
    import_time_env,
    peer_uid,
    send_line,
    socket_path,
)


# --------------------------------------------------------------------------------------------------- server
class Resident:
    """The resident process: accepts commands on ``path`` and runs each in a fork of itself."""

    def __init__(self, path: Path, idle_exit_s: float):
        self.path = Path(path)
        self.idle_exit_s = float(idle_exit_s)
        self.fingerprint = code_fingerprint()
        self.env = import_time_env(os.environ)
        import numba

        self.max_threads = int(numba.config.NUMBA_NUM_THREADS)
        self.children: set[int] = set()
        self.served = 0
        self.started = time.time()
        self.last = time.monotonic()
        self.stop = False

    def refusal(self, req) -> str | None:
        theirs = import_time_env(req.get("env") or {})
        if theirs != self.env:
            mine = self.env
            keys = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            return f"the resident process was started with another environment ({', '.join(keys)})"
        n = req.get("env", {}).get("NUMBA_NUM_THREADS")
        if n is not None and (not n.strip().isdigit() or not 1 <= int(n) <= self.max_threads):
            return f"NUMBA_NUM_THREADS={n} is not within 1..{self.max_threads} of the resident process"
        if code_fingerprint() != self.fingerprint:
            self.stop = True
            return "the package's code changed since the resident process started (it stops now)"
        return None

    def serve(self, listener) -> None:
        import select

        listener.settimeout(None)
        while not self.stop:
            self._reap()
            ready, _, _ = select.select([listener], [], [], 1.0)
            if not ready:
                if not self.children and time.monotonic() - self.last > self.idle_exit_s:
                    break
                continue
            conn, _ = listener.accept()
            self.last = time.monotonic()
            try:
                self._handle(conn, listener)
            except Exception as exc:  # noqa: BLE001 - one bad request never stops the resident process
                print(f"dapuzzo daemon: request failed: {exc!r}", file=sys.stderr, flush=True)
                conn.close()

    def _reap(self) -> None:
        for pid in list(self.children):
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done = pid
            if done:
                self.children.discard(pid)

    def _handle(self, conn, listener) -> None:
        if peer_uid(conn) != os.getuid():  # the socket is the owner's only (0600); refuse anyone else all the same
            conn.close()
            return
        conn.settimeout(10.0)
        msg, fds, _, _ = socket.recv_fds(conn, MAX_MESSAGE, 3)
        buf = msg
        while not buf.endswith(b"\n") and msg:
            msg = conn.recv(MAX_MESSAGE)
            buf += msg
        req = json.loads(buf.decode("utf-8"))
        command = req.get("control")
        if command is not None:
            for fd in fds:
                os.close(fd)
            if command == "stop":
                self.stop = True
            send_line(
                conn,
                dict(
                    pid=os.getpid(),
                    served=self.served,
                    started=self.started,
                    running=len(self.children),
                    fingerprint=self.fingerprint,
                ),
            )
            conn.close()
            return
        why = self.refusal(req)
        if why is not None or len(fds) != 3:
            for fd in fds:
                os.close(fd)
            send_line(conn, {"refused": why or "the command's standard streams did not arrive"})
            conn.close()
            return
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        pid = os.fork()
        if pid == 0:
            listener.close()
            _run_child(conn, req, fds)  # never returns
        self.children.add(pid)
        self.served += 1
        for fd in fds:
            os.close(fd)
        conn.close()


def _run_child(conn, req, fds) -> None:
    """In the fork: take over the client's streams, folder, environment and umask; run the command; report."""
    rc = 70
    try:
        for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
            signal.signal(s, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for target, fd in zip((0, 1, 2), fds):
            os.dup2(fd, target)
            os.close(fd)
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        os.umask(int(req["umask"]))
        import io

        enc = os.environ.get("PYTHONIOENCODING", "utf-8").split(":")[0] or "utf-8"
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False), encoding=enc)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), encoding=enc, line_buffering=os.isatty(1))
        sys.stderr = io.TextIOWrapper(
            io.FileIO(2, "w", closefd=False), encoding=enc, errors="backslashreplace", line_buffering=True
        )
        import numba

        numba.set_num_threads(int(os.environ.get("NUMBA_NUM_THREADS", numba.config.NUMBA_NUM_THREADS)))
        send_line(conn, {"pid": os.getpid()})
        sys.argv = ["dapuzzo", *req["argv"]]
        rc = cli_main.main(req["argv"])
    except BaseException:  # noqa: BLE001 - whatever happens, the client gets an exit code
        import traceback

        traceback.print_exc()
        rc = 70
    finally:
        import resource

        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        try:
            ru = resource.getrusage(resource.RUSAGE_SELF)
            send_line(conn, {"rc": int(rc), "maxrss_kb": int(ru.ru_maxrss), "cpu_s": ru.ru_utime + ru.ru_stime})
        except OSError:
            pass
        os._exit(int(rc) & 0xFF)


def warm_up() -> float:
    """Import the subcommands and run ``measure`` and ``compare`` once on a tiny generated session (their kernels
    loaded from numba's cache, or compiled into it). Returns the seconds it took."""
    import contextlib
    import io
    import tempfile
    import warnings

    t0 = time.perf_counter()
    cli_main.build_parser()  # every subcommand's module
    with tempfile.TemporaryDirectory(prefix="dapuzzo-warm-") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from dapuzzo_nb.synth.session import write_dummy_head_session

        sess = write_dummy_head_session(Path(tmp) / "session", scale=0.35, seed=0)
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            ply = str(Path(tmp) / "warm.ply")
            cli_main.main(["measure", str(sess), "--step", "2", "--out", ply, "--quiet"])
            ref = sess / "reference" / "cmm_profiles.csv"
            if ref.exists():
                cli_main.main(["compare", ply, str(ref), "--quiet", "--json", str(Path(tmp) / "c.json")])
    return time.perf_counter() - t0


def run_resident(path: Path, idle_exit_s: float, do_warm_up: bool) -> int:
    """The resident process's main: bind the socket (refusing one that answers), warm up, serve."""
    path = Path(path)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if path.exists():
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
            print(f"dapuzzo daemon: one already runs on {path}", file=sys.stderr)
            return 2
        except OSError:
            path.unlink()  # a socket left by a process that is gone
        finally:
            probe.close()
    warm_s = warm_up() if do_warm_up else 0.0
    res = Resident(path, idle_exit_s)
    # the forks share this process's memory copy-on-write: with its objects frozen, the garbage collector of a fork
    # never walks (and so copies) the pages of the modules and kernels loaded here
    import gc

    gc.collect()
    gc.freeze()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    tmp = path.with_name(path.name + f".{os.getpid()}")
    listener.bind(str(tmp))
    os.chmod(tmp, 0o600)
    listener.listen(16)
    os.replace(tmp, path)  # ready only once warm
    print(f"dapuzzo daemon: ready, pid {os.getpid()}, warm-up {warm_s:.1f} s", file=sys.stderr, flush=True)
    signal.signal(signal.SIGTERM, lambda s, f: setattr(res, "stop", True))
    try:
        res.serve(listener)
    finally:
        listener.close()
        try:
            if path.exists() and os.stat(path).st_ino == os.fstat(listener.fileno()).st_ino:
                path.unlink()
        except (OSError, ValueError):
            with __import__("contextlib").suppress(OSError):
                path.unlink()
    return 0


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m dapuzzo_nb.cli.resident")
    ap.add_argument("--socket", required=True)
    ap.add_argument("--idle-exit", type=float, default=7200.0)
    ap.add_argument("--no-warm-up", action="store_true")
    a = ap.parse_args()
    sys.exit(run_resident(Path(a.socket), a.idle_exit, not a.no_warm_up))
