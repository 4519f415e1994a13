"""pipeline.precompile: on a cold numba cache a helper process compiles the measurement's non-LSM kernels; the
measurement then loads them from the cache instead of compiling them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

from dapuzzo_nb.pipeline import precompile as P


def _env(cache, **extra):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_DISABLE_JIT",)}
    env.update(NUMBA_CACHE_DIR=str(cache), DAPUZZO_KERNEL_CACHE_CHECK="0", **extra)
    return env


def test_a_measurement_loads_the_helpers_kernels_from_the_cache(tmp_path):
    from dapuzzo_nb.synth.session import write_dummy_head_session

    session = write_dummy_head_session(tmp_path / "s", scale=0.3, frames=1, seed=2)
    cache = tmp_path / "cache"
    code = "from dapuzzo_nb.pipeline.precompile import main; raise SystemExit(main([]))"
    r = subprocess.run([sys.executable, "-c", code], env=_env(cache), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    probe = textwrap.dedent(
        f"""
        import json, warnings
        warnings.simplefilter("ignore")
        from dapuzzo_nb.pipeline import measure_session, precompile as P
        m = measure_session({str(session)!r}, step=2)
        stats = {{d.py_func.__qualname__: [len(d.stats.cache_hits), len(d.stats.cache_misses)]
                  for d in P._helper_kernels()}}
        print(json.dumps({{"points": len(m.cloud), "stats": stats}}))
        """
    )
    r = subprocess.run(
        [sys.executable, "-c", probe],
        env=_env(cache, DAPUZZO_BACKGROUND_COMPILE="0"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["points"] > 1000
    used = {k: v for k, v in got["stats"].items() if sum(v)}
    # the measurement used these kernels and loaded every one of them from the helper's cache: nothing compiled
    assert {"_many_range", "_path_range", "_intersect_kernel", "_nb_filter", "_grid_pass", "heap_push"} <= set(used)
    assert {"_gap_heap", "_nan_array"} <= set(used)
    assert all(hits >= 1 and misses == 0 for hits, misses in used.values()), used


def test_start_only_on_a_cold_cache_with_a_free_cpu_and_one_helper_per_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(P, "_settled", False)
    monkeypatch.setattr(P, "_available_cpus", lambda: 2)
    monkeypatch.setattr(P, "_lock_path", lambda d: tmp_path / P.LOCK)
    launched = []

    class FakePopen:
        pid = 424242

        def __init__(self, cmd, **kw):
            launched.append((cmd, kw["env"]))

    monkeypatch.setattr(P.subprocess, "Popen", FakePopen)
    monkeypatch.setattr(P, "kernel_cached", lambda d: True)
    assert P.start() is None  # everything cached
    assert P._settled  # remembered: no more index reads in this process
    monkeypatch.setattr(P, "_settled", False)  # as a fresh process would be
    monkeypatch.setattr(P, "kernel_cached", lambda d: None)
    assert P.start() is None  # cannot tell (no cache): nothing started
    monkeypatch.setattr(P, "kernel_cached", lambda d: False)
    monkeypatch.setenv("DAPUZZO_BACKGROUND_COMPILE", "0")
    assert P.start() is None
    monkeypatch.delenv("DAPUZZO_BACKGROUND_COMPILE")
    (tmp_path / P.LOCK).write_text(str(os.getppid()))  # another live process holds the lock
    assert P.start() is None and not launched
    (tmp_path / P.LOCK).write_text("999999999")  # a dead one: taken over
    assert isinstance(P.start(), FakePopen)
    assert (tmp_path / P.LOCK).read_text() == "424242"
    cmd, env = launched[0]
    assert cmd[0] == sys.executable and env["DAPUZZO_BACKGROUND_COMPILE"] == "0"
    assert P.start() is None and len(launched) == 1  # once per process


def test_one_cpu_starts_nothing(monkeypatch):
    monkeypatch.setattr(P, "_settled", False)
    monkeypatch.setattr(P, "_available_cpus", lambda: 1)
    monkeypatch.setattr(P, "kernel_cached", lambda d: False)
    assert P.start() is None


def test_the_helper_removes_its_lock(tmp_path, monkeypatch):
    lock = tmp_path / P.LOCK
    lock.write_text("1")
    monkeypatch.setattr(P, "compile_helper_kernels", lambda: None)
    assert P.main(["--lock", str(lock)]) == 0
    assert not lock.exists()


def test_a_cold_start_shows_the_compiling_stage_before_the_seeds(head_sequence, monkeypatch):
    from dapuzzo_nb.pipeline import measure as M

    session, _ = head_sequence
    calls = []
    monkeypatch.setattr(M.precompile, "start", lambda: object())  # as on a cold cache
    monkeypatch.setattr(M.precompile, "compile_seed_lsm", lambda params: calls.append(params.lsm.kind))
    stages = []
    M.measure_session(session, frame=0, step=4, progress=lambda s, f: stages.append(s))
    assert calls and stages.index("compiling") < stages.index("seeds") < stages.index("growing")
    stages.clear()
    monkeypatch.setattr(M.precompile, "start", lambda: None)  # warm: no such stage
    M.measure_session(session, frame=0, step=4, progress=lambda s, f: stages.append(s))
    assert "compiling" not in stages and "seeds" in stages
