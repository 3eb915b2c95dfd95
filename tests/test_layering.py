"""The layering contract: data flows one way, gaussians -> sim / render -> pipeline.

* ``gaussians`` (assets: clouds, avatars, motions, particles) imports none of the other packages;
* ``sim`` (the MPM solver) and ``render`` (the rasterizer) import only ``gaussians``;
* ``pipeline`` (config, scenes, runs, tools) may import them all;
* no module imports another package's private module (a name part starting with ``_``);
* no import circle inside a package (function-level imports count: they are circles all the same).

Checked on the source with ``ast``, so it costs no import and fails on the line that breaks it.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gaussians", "sim", "render", "pipeline")
ALLOWED = {"gaussians": set(), "sim": {"gaussians"}, "render": {"gaussians"}, "pipeline": {"gaussians", "sim", "render"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import in the file, relative imports resolved."""
    mod = _module_name(path)
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            out.append((base, node.lineno))
            out += [(f"{base}.{a.name}", node.lineno) for a in node.names]  # ``from pkg import module``
    return out


def _graph():
    modules = {_module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    edges = {m: set() for m in modules}
    where = {}
    for mod, path in modules.items():
        for name, line in _imports(path):
            if name in modules and name != mod:
                edges[mod].add(name)
                where[(mod, name)] = f"{path.relative_to(REPO)}:{line}"
            elif name.split(".")[0] in PACKAGES:
                where.setdefault((mod, name), f"{path.relative_to(REPO)}:{line}")
    return modules, edges, where


def test_packages_import_only_downward():
    modules, _, where = _graph()
    bad = []
    for (mod, name), at in where.items():
        src, dst = mod.split(".")[0], name.split(".")[0]
        if dst != src and dst in PACKAGES and dst not in ALLOWED[src]:
            bad.append(f"{at}: {mod} imports {name} ({src} may import {sorted(ALLOWED[src]) or 'no other package'})")
    assert not bad, "\n".join(sorted(bad))


def test_no_module_imports_another_packages_private_module():
    _, _, where = _graph()
    bad = [f"{at}: {mod} imports {name}" for (mod, name), at in where.items()
           if name.split(".")[0] != mod.split(".")[0] and any(p.startswith("_") for p in name.split(".")[1:])]
    assert not bad, "\n".join(sorted(bad))


def test_no_import_circles_inside_a_package():
    modules, edges, where = _graph()
    # package __init__ re-exports are not circles: a submodule importing its own package's __init__ is skipped
    graph = {m: {d for d in ds if d.split(".")[0] == m.split(".")[0] and d != d.split(".")[0]} for m, ds in edges.items()}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v, counter=[0]):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
    detail = [" <-> ".join(c) + ": " + ", ".join(where[(a, b)] for a in c for b in c if (a, b) in where) for c in cycles]
    assert not cycles, "\n".join(detail)


def test_the_checker_sees_a_circle_and_an_upward_import(tmp_path, monkeypatch):
    """The checks above can fail: a made-up package with both faults trips them."""
    global REPO
    pkg = tmp_path / "gaussians"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import x\n    import pipeline.run\n")
    for other in ("sim", "render", "pipeline"):
        (tmp_path / other).mkdir()
        (tmp_path / other / "__init__.py").write_text("")
    (tmp_path / "pipeline" / "run.py").write_text("")
    monkeypatch.setattr(__import__(__name__), "REPO", tmp_path)
    import pytest

    with pytest.raises(AssertionError, match="gaussians.a <-> gaussians.b"):
        test_no_import_circles_inside_a_package()
    with pytest.raises(AssertionError, match="gaussians.b imports pipeline.run"):
        test_packages_import_only_downward()
