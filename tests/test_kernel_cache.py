"""numba's cache knows no dependencies between modules; kernel_cache.refresh drops the cached kernels that a changed
helper module made stale."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from dapuzzo_nb import kernel_cache as KC


def _write(path, text):
    path.write_text(textwrap.dedent(text))


def _run(root, code):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
    r = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(root)!r}); {code}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_a_changed_helper_module_no_longer_runs_from_its_callers_cache(tmp_path):
    pkg = tmp_path / "pkgx"
    pkg.mkdir()
    _write(pkg / "__init__.py", "")
    _write(pkg / "helper.py", "from numba import njit\n\n\n@njit(cache=True)\ndef h():\n    return 1\n")
    _write(
        pkg / "kern.py",
        "from numba import njit\n\nfrom pkgx.helper import h\n\n\n@njit(cache=True)\ndef k():\n    return h() + 10\n",
    )
    _write(pkg / "other.py", "from numba import njit\n\n\n@njit(cache=True)\ndef o():\n    return 5\n")
    assert KC.refresh(pkg, cache_dir=None) == []  # the first record: nothing cached yet
    assert _run(tmp_path, "from pkgx.kern import k; from pkgx.other import o; print(k(), o())") == "11 5"
    assert list((pkg / "__pycache__").glob("kern.*.nbi")) and list((pkg / "__pycache__").glob("other.*.nbi"))
    _write(pkg / "helper.py", "from numba import njit\n\n\n@njit(cache=True)\ndef h():\n    return 2\n")
    # numba alone: kern's cache is keyed on kern.py, which did not change, so the old helper still runs
    assert _run(tmp_path, "from pkgx.kern import k; print(k())") == "11"
    purged = KC.refresh(pkg, cache_dir=None)
    assert "pkgx.kern" in purged and "pkgx.other" not in purged
    assert list((pkg / "__pycache__").glob("other.*.nbi"))  # an unrelated module keeps its cache
    assert _run(tmp_path, "from pkgx.kern import k; print(k())") == "12"
    assert KC.refresh(pkg, cache_dir=None) == []  # nothing changed since


def test_with_numba_cache_dir_only_that_folder_is_purged(tmp_path):
    pkg = tmp_path / "pkgy"
    pkg.mkdir()
    _write(pkg / "__init__.py", "")
    _write(pkg / "a.py", "X = 1\n")
    _write(pkg / "b.py", "from . import a\n")
    cache = tmp_path / "cache"
    (pkg / "__pycache__").mkdir()
    in_tree = pkg / "__pycache__" / "b.f-3.py311.nbi"  # another process's cache (no NUMBA_CACHE_DIR)
    in_tree.write_text("")
    assert KC.refresh(pkg, cache_dir=str(cache)) == []
    assert in_tree.exists()  # a process with its own NUMBA_CACHE_DIR never touches the in-tree caches
    (d,) = [x for x in KC._cache_dirs(pkg / "b.py", str(cache)) if str(x).startswith(str(cache))]
    d.mkdir(parents=True)
    (d / "b.f-3.py311.nbi").write_text("")
    (d / "b.f-3.py311.1.nbc").write_text("")
    _write(pkg / "a.py", "X = 2\n")
    assert KC.refresh(pkg, cache_dir=str(cache)) == ["pkgy.b"]
    assert not list(d.iterdir()) and in_tree.exists()


def test_import_graph_follows_relative_imports_and_re_exports(tmp_path):
    pkg = tmp_path / "pkgz"
    (pkg / "sub").mkdir(parents=True)
    _write(pkg / "__init__.py", "")
    _write(pkg / "low.py", "Y = 1\n")
    _write(pkg / "sub" / "__init__.py", "from .impl import f\n")
    _write(pkg / "sub" / "impl.py", "from ..low import Y\n\ndef f():\n    return Y\n")
    _write(pkg / "user.py", "from pkgz.sub import f\n")
    mods = KC._modules(pkg)
    assert KC._imports("pkgz.sub.impl", mods["pkgz.sub.impl"], mods) == {"pkgz.low"}
    assert KC._imports("pkgz.sub", mods["pkgz.sub"], mods) == {"pkgz.sub.impl"}
    assert KC._imports("pkgz.user", mods["pkgz.user"], mods) == {"pkgz.sub"}  # then sub's re-export: impl → low
    KC.refresh(pkg, cache_dir=None)
    for stem, where in (("user", pkg), ("impl", pkg / "sub")):
        (where / "__pycache__").mkdir(exist_ok=True)
        (where / "__pycache__" / f"{stem}.f-1.py311.nbi").write_text("")
    _write(pkg / "low.py", "Y = 2\n")
    assert set(KC.refresh(pkg, cache_dir=None)) == {"pkgz.user", "pkgz.sub.impl"}


def test_an_explicit_in_tree_cache_ignores_the_environments_numba_cache_dir(tmp_path, monkeypatch):
    # CI sets NUMBA_CACHE_DIR for its run: cache_dir=None must still mean numba's in-tree __pycache__
    pkg = tmp_path / "pkgw"
    pkg.mkdir()
    _write(pkg / "__init__.py", "")
    _write(pkg / "a.py", "X = 1\n")
    _write(pkg / "b.py", "from . import a\n")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert KC.refresh(pkg, cache_dir=None) == []
    assert (pkg / "__pycache__" / KC.RECORD).exists() and not (tmp_path / "elsewhere").exists()
    (pkg / "__pycache__" / "b.f-3.py311.nbi").write_text("")
    _write(pkg / "a.py", "X = 2\n")
    assert KC.refresh(pkg, cache_dir=None) == ["pkgw.b"]
    # the default follows the environment: the record goes to NUMBA_CACHE_DIR
    KC.refresh(pkg)
    assert (tmp_path / "elsewhere" / KC.RECORD).exists()
