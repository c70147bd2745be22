"""No two modules of clover_stsmc import each other, directly or round a longer loop.

The graph is every `import` / `from ... import` in a module's source, those inside functions
included: a deferred import hides a circle from the interpreter at start, not from the next
change that moves it to the top of the file (or from a reader tracing who depends on whom)."""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import clover_stsmc

PACKAGE = "clover_stsmc"
ROOT = Path(clover_stsmc.__file__).resolve().parent


def modules() -> dict:
    """Module name -> its source file, for every module of the package."""
    out = {PACKAGE: ROOT / "__init__.py"}
    for info in pkgutil.walk_packages([str(ROOT)], PACKAGE + "."):
        rel = Path(*info.name.split(".")[1:])
        path = ROOT / rel / "__init__.py" if info.ispkg else (ROOT / rel).with_suffix(".py")
        out[info.name] = path
    return out


def _resolve(name: str, known: dict) -> str | None:
    """The package's module `name` names (a name imported from a module resolves to the module)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str, path: Path, known: dict) -> set:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            # `from . import page` imports the module page; `from .maps import load_map` the module maps.
            names = [f"{prefix}.{a.name}" for a in node.names] + [prefix]
        for n in names:
            if n == PACKAGE or n.startswith(PACKAGE + "."):
                target = _resolve(n, known)
                # A package's own __init__ is imported by every module inside it: no edge of interest.
                if target and target != module and not module.startswith(target + "."):
                    out.add(target)
    return out


def graph() -> dict:
    known = modules()
    return {m: imports_of(m, p, known) for m, p in known.items()}


def cycles(g: dict) -> list:
    """Every strongly connected component of more than one module, each as one loop through it."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                strong(w)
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
                out.append(_loop(g, sorted(comp)))

    for v in sorted(g):
        if v not in index:
            strong(v)
    return out


def _loop(g: dict, comp: list) -> list:
    """One closed path through a component, from its first module back to it (breadth first)."""
    members, start = set(comp), comp[0]
    prev, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(g[v] & members):
                if w == start:
                    path = [v]
                    while prev[path[-1]] is not None:
                        path.append(prev[path[-1]])
                    return [start] + path[::-1][1:] + [start] if len(path) > 1 else [start, v, start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return comp


def test_every_module_imports():
    for name in modules():
        if not name.endswith(".__main__"):  # it runs the command line: its imports are in the graph
            importlib.import_module(name)


def test_no_import_cycle_among_the_modules():
    found = cycles(graph())
    assert not found, "import cycles:\n" + "\n".join("  " + " -> ".join(c) for c in found)


def test_the_cycle_finder_finds_one():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_page_builds_its_estimator_without_the_node():
    g = graph()
    assert "clover_stsmc.vision.build" in g["clover_stsmc.vision.page"]
    assert "clover_stsmc.vision.build" in g["clover_stsmc.node.pose"]
