"""numba's on-disk cache of the package's kernels, invalidated across modules.

numba keys a cached kernel on the source of its own file only. A kernel compiles in the helpers it calls from other
modules (``lsm_kernels`` calls ``lsm_core``, the grower calls both), so when only a helper's module changes — a
``git pull`` or an edit in an editable install — the cached kernel keeps the old helper's machine code, silently.
:func:`refresh` closes that gap: it keeps a digest of every module of the package and, when some changed since the
last run, deletes the cached kernels of every module that imports a changed one, directly or not (numba then
recompiles them on their next call). It runs when the package is imported; a check with nothing changed costs one
``stat`` per module and the reading of a small JSON file.

The record lives beside the cache: ``NUMBA_CACHE_DIR`` when it is set, else the package's ``__pycache__`` (numba's
in-tree cache); without a writable place nothing is checked. ``DAPUZZO_KERNEL_CACHE_CHECK=0`` turns the check off.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

RECORD = "dapuzzo_nb_kernel_sources.json"
PACKAGE = "dapuzzo_nb"
FROM_ENVIRONMENT = "environment"  # refresh(cache_dir=...): NUMBA_CACHE_DIR of this process, or in-tree when unset


def _modules(package_dir: Path) -> dict[str, Path]:
    """Dotted module name → source file of every module of the package."""
    out = {}
    for p in sorted(package_dir.rglob("*.py")):
        rel = p.relative_to(package_dir.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, known) -> set[str]:
    """The package's modules that module ``name`` imports (absolute or relative, at any level of the code)."""
    import ast  # only when a module changed: the check itself stays a few stat calls

    try:
        tree = ast.parse(path.read_bytes())
    except (OSError, SyntaxError, ValueError):
        return set()
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1] if node.level > 1 else here
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # a name of the module (or package __init__: a re-export, followed through the __init__'s own imports)
            names = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:  # a.b.c.attr: the nearest module
                n = n.rpartition(".")[0]
            if n:
                found.add(n)
    found.discard(name)
    return found


def _digest(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _cache_dirs(path: Path, cache_dir: str | None) -> list[Path]:
    """Where numba keeps the cached kernels of the module file ``path``: ``NUMBA_CACHE_DIR``'s folder for the file's
    directory when it is set (numba.core.caching's user-provided locator), else the file's ``__pycache__`` (the
    in-tree locator). Only that one: a process with its own ``NUMBA_CACHE_DIR`` must not touch the caches that other
    processes are using (a purge there made a running process recompile a kernel in another compilation context:
    bit-different results)."""
    if cache_dir:
        import hashlib

        sub = os.path.dirname(os.path.abspath(path))
        return [Path(cache_dir) / "_".join([os.path.split(sub)[-1], hashlib.sha1(sub.encode()).hexdigest()])]
    return [path.parent / "__pycache__"]


def _record_path(package_dir: Path, cache_dir: str | None) -> Path:
    return Path(cache_dir) / RECORD if cache_dir else package_dir / "__pycache__" / RECORD


def refresh(package_dir=None, cache_dir: str | None = FROM_ENVIRONMENT) -> list[str]:
    """Delete the cached kernels that a change of another module made stale; returns the modules purged.

    package_dir: the package's folder (default this package); cache_dir: numba's ``NUMBA_CACHE_DIR``, ``None`` for
    numba's in-tree ``__pycache__`` caches, default :data:`FROM_ENVIRONMENT` (this process's setting). The first
    run without a record purges the cached kernels of every module (their age is unknown), once. Errors of the file
    system (a read-only install) leave everything as it is."""
    package_dir = Path(package_dir) if package_dir is not None else Path(__file__).resolve().parent
    if cache_dir == FROM_ENVIRONMENT:
        cache_dir = os.environ.get("NUMBA_CACHE_DIR") or None
    try:
        mods = _modules(package_dir)
        stats = {n: [(st := p.stat()).st_mtime_ns, st.st_size] for n, p in mods.items()}
        rec_path = _record_path(package_dir, cache_dir)
        try:
            rec = json.loads(rec_path.read_text())
        except (OSError, ValueError):
            rec = {}
        if rec.get("stats") == stats:
            return []
        digests = {n: _digest(p) for n, p in mods.items()}
        old = rec.get("digests")
        changed = set(mods) if not isinstance(old, dict) else {n for n in mods if old.get(n) != digests[n]}
        changed |= set(old or {}) - set(mods)  # removed modules: their importers changed too
        purged = []
        if changed:
            importers: dict[str, set[str]] = {n: set() for n in mods}
            for n, p in mods.items():
                for dep in _imports(n, p, mods):
                    importers[dep].add(n)
            stale, todo = set(), [n for n in changed if n in mods]
            stale.update(todo)
            while todo:
                for m in importers.get(todo.pop(), ()):
                    if m not in stale:
                        stale.add(m)
                        todo.append(m)
            for n in sorted(stale):
                p = mods[n]
                hit = False
                for d in _cache_dirs(p, cache_dir):
                    for f in list(d.glob(f"{p.stem}.*.nbi")) + list(d.glob(f"{p.stem}.*.nbc")):
                        f.unlink(missing_ok=True)
                        hit = True
                if hit:
                    purged.append(n)
        rec_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = rec_path.with_name(f"{rec_path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"stats": stats, "digests": digests}))
        os.replace(tmp, rec_path)
        return purged
    except OSError:
        return []


def refresh_on_import() -> None:
    """:func:`refresh` unless ``DAPUZZO_KERNEL_CACHE_CHECK=0``; never raises (the package must import)."""
    if os.environ.get("DAPUZZO_KERNEL_CACHE_CHECK", "1") == "0":
        return
    try:
        refresh()
    except Exception:  # noqa: BLE001 - a failed check must not break the import; numba's own cache still works
        pass
