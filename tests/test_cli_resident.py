"""The resident process (``dapuzzo daemon``, dapuzzo_nb.cli.resident): a command run in it gives the exit code,
messages and files of the same command run on its own; signals reach it; it refuses what it cannot serve."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

CLI = [sys.executable, "-m", "dapuzzo_nb.cli.main"]


def _env(sock, mode="require", **extra):
    env = dict(os.environ, DAPUZZO_DAEMON_SOCKET=str(sock), DAPUZZO_DAEMON=mode)
    env.update(extra)
    return env


def _run(args, env, **kw):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, env=env, timeout=600, **kw)


@pytest.fixture(scope="module")
def resident(tmp_path_factory):
    """A resident process with its warm-up (measure and compare on a tiny session: numba's threads are running when
    it forks), on a private socket; stopped at the end."""
    sock = tmp_path_factory.mktemp("resident") / "d.sock"
    r = _run(["daemon", "start", "--idle-exit", "900"], _env(sock, "0"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ready" in r.stdout
    yield sock
    _run(["daemon", "stop"], _env(sock, "0"))


def test_a_command_in_the_resident_process_writes_what_it_writes_on_its_own(resident, head_sequence, tmp_path):
    session, _ = head_sequence
    out_r, out_l = tmp_path / "r.ply", tmp_path / "l.ply"
    stats = tmp_path / "stats.json"
    r = _run(["measure", str(session), "--step", "2", "--out", str(out_r)], _env(resident, DAPUZZO_DAEMON_STATS=stats))
    loc = _run(["measure", str(session), "--step", "2", "--out", str(out_l)], _env(resident, "0"))
    assert r.returncode == loc.returncode == 0, r.stderr
    assert out_r.read_bytes() == out_l.read_bytes()
    assert (tmp_path / "r.vtp").read_bytes() == (tmp_path / "l.vtp").read_bytes()
    assert r.stdout.replace("r.ply", "X").replace("r.vtp", "Y") == loc.stdout.replace("l.ply", "X").replace(
        "l.vtp", "Y"
    )
    st = json.loads(stats.read_text())  # the forked run's own figures
    assert st["rc"] == 0 and st["maxrss_kb"] > 10_000 and st["cpu_s"] > 0


def test_json_to_stdout_and_bad_input_as_on_its_own(resident, head_sequence, tmp_path):
    session, _ = head_sequence
    r = _run(["measure", str(session), "--step", "3", "--out", str(tmp_path / "c.ply"), "--json", "-"], _env(resident))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["matched_points"] > 100
    bad = _run(["measure", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.ply")], _env(resident))
    loc = _run(["measure", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.ply")], _env(resident, "0"))
    assert bad.returncode == loc.returncode == 2
    assert bad.stderr == loc.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert "Traceback" not in bad.stderr


def test_ctrl_c_reaches_the_forked_run(resident, tmp_path):
    p = subprocess.Popen(
        [*CLI, "synth", "dummy-head", str(tmp_path / "big"), "--scale", "1.5", "--frames", "40"],
        env=_env(resident),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(2.0)
    assert p.poll() is None, p.communicate()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err


def test_another_environment_or_thread_count_is_not_served(resident, head_sequence, tmp_path):
    session, _ = head_sequence
    r = _run(["info", str(session)], _env(resident, NUMBA_BOUNDSCHECK="1"))
    assert r.returncode == 2 and "NUMBA_BOUNDSCHECK" in r.stderr
    r = _run(["info", str(session)], _env(resident, NUMBA_NUM_THREADS="999"))
    assert r.returncode == 2 and "NUMBA_NUM_THREADS" in r.stderr
    # "auto" runs such a command here instead, with the same result
    auto = _run(["info", str(session)], _env(resident, "auto", NUMBA_BOUNDSCHECK="1"))
    served = _run(["info", str(session)], _env(resident, NUMBA_NUM_THREADS="1"))
    assert auto.returncode == served.returncode == 0
    assert auto.stdout == served.stdout and auto.stdout.strip()


def test_changed_code_stops_the_resident_process(tmp_path):
    from dapuzzo_nb.cli import resident as R

    res = R.Resident(tmp_path / "x.sock", 60.0)
    req = {"env": dict(os.environ)}
    assert res.refusal(req) is None
    res.fingerprint = "older code"
    assert "code changed" in res.refusal(req) and res.stop


def test_status_stop_and_no_resident_process(tmp_path):
    sock = tmp_path / "none.sock"
    st = _run(["daemon", "status"], _env(sock, "0"))
    assert st.returncode == 1 and "not running" in st.stdout
    r = _run(["info", str(tmp_path)], _env(sock, "require"))
    assert r.returncode == 2 and "DAPUZZO_DAEMON=require" in r.stderr


def test_the_resident_process_lifecycle(tmp_path):
    sock = tmp_path / "d.sock"
    env = _env(sock, "0")
    assert _run(["daemon", "start", "--no-warm-up"], env).returncode == 0
    try:
        again = _run(["daemon", "start", "--no-warm-up"], env)
        assert again.returncode == 0 and "already running" in again.stdout
        st = _run(["daemon", "status"], env)
        assert st.returncode == 0 and "0 commands served" in st.stdout
        assert _run(["info", str(tmp_path)], _env(sock)).returncode == 2  # not a session: served, exit 2
        assert "1 commands served" in _run(["daemon", "status"], env).stdout
    finally:
        assert "stopped" in _run(["daemon", "stop"], env).stdout
    for _ in range(50):
        if not sock.exists():
            break
        time.sleep(0.1)
    assert not sock.exists()
    assert _run(["daemon", "status"], env).returncode == 1


def test_start_replaces_a_resident_process_that_runs_older_code(tmp_path):
    from dapuzzo_nb.cli import resident_client as RC

    sock = tmp_path / "d.sock"
    env = _env(sock, "0")
    assert _run(["daemon", "start", "--no-warm-up"], env).returncode == 0
    try:
        pid = RC.control("status", sock)["pid"]
        orig = RC.code_fingerprint
        try:
            RC.code_fingerprint = lambda: "newer code"  # this process sees other code than the resident one
            from dapuzzo_nb.cli import daemon as D

            class A:
                action, idle_exit, no_warm_up, timeout = "start", 60.0, True, 120.0

            os.environ["DAPUZZO_DAEMON_SOCKET"] = str(sock)
            try:
                assert D.run(A()) == 0
            finally:
                del os.environ["DAPUZZO_DAEMON_SOCKET"]
        finally:
            RC.code_fingerprint = orig
        new = RC.control("status", sock)
        assert new is not None and new["pid"] != pid
    finally:
        _run(["daemon", "stop"], env)


def test_the_client_checks_who_listens(tmp_path, monkeypatch):
    from dapuzzo_nb.cli import resident_client as RC

    sock = tmp_path / "d.sock"
    env = _env(sock, "0")
    assert _run(["daemon", "start", "--no-warm-up"], env).returncode == 0
    try:
        monkeypatch.setenv("DAPUZZO_DAEMON_SOCKET", str(sock))
        monkeypatch.setenv("DAPUZZO_DAEMON", "require")
        monkeypatch.setattr(RC, "peer_uid", lambda s: os.getuid() + 1)  # as if another user's process listened
        assert RC.forward(["info", str(tmp_path)]) == 2
        monkeypatch.setenv("DAPUZZO_DAEMON", "auto")
        assert RC.forward(["info", str(tmp_path)]) is None  # runs here instead
    finally:
        _run(["daemon", "stop"], env)
