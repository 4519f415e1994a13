"""The house's layers (docs/architecture.md): imports run down the layers, never up, and no import cycle between
modules — function-level imports included, so that no cycle hides behind one."""

from __future__ import annotations

import ast
from pathlib import Path

import dapuzzo_nb

ROOT = Path(dapuzzo_nb.__file__).resolve().parent

#: rank of every package / top-level module; a module may import only modules of its own or a lower rank
LAYERS = {
    0: ("errors", "validation", "status", "fileio", "threads", "progress", "thesis_tables", "data", "kernel_cache"),
    1: ("camera",),
    2: ("calibration", "imaging", "acquisition"),
    3: ("matching",),
    4: ("surface",),
    5: ("compare", "tracking"),
    6: ("viz",),
    7: ("synth",),
    8: ("pipeline",),
    9: ("widgets", "batch"),
    10: ("cli",),
}
RANK = {name: rank for rank, names in LAYERS.items() for name in names}


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = ("dapuzzo_nb", *f.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _imports(mod: str, path: Path, known: set[str]) -> set[str]:
    """The dapuzzo_nb modules ``mod`` imports (anywhere in the file), resolved to modules that exist."""
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            target = ".".join([*base, node.module] if node.module else base)
            # `from pkg import module` imports the module where one of that name exists
            targets = [f"{target}.{a.name}" if f"{target}.{a.name}" in known else target for a in node.names]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t.startswith("dapuzzo_nb") and t != mod:
                found.add(t)
    return found


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_package_has_a_layer():
    names = {_layer(m) for m in _modules()} - {""}
    assert names <= set(RANK), f"packages without a layer: {sorted(names - set(RANK))}"


def test_imports_run_down_the_layers():
    mods = _modules()
    up = []
    for mod, path in mods.items():
        if not _layer(mod):
            continue
        for t in _imports(mod, path, set(mods)):
            if _layer(t) and RANK[_layer(t)] > RANK[_layer(mod)]:
                up.append(f"{mod} -> {t}")
    assert not up, "imports up the layers:\n" + "\n".join(sorted(up))


def test_no_import_cycle_between_modules():
    mods = _modules()
    # the package's __init__ re-exports its modules: an edge module -> its own package __init__ is not a cycle
    graph = {m: {t for t in _imports(m, p, set(mods)) if not m.startswith(t + ".")} for m, p in mods.items()}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"
