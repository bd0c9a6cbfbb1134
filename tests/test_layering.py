"""The layering rule, checked on every module's imports (function-level ones too).

Layers, bottom to top: ``sim`` (the numeric core), ``granviz`` (analysis,
run files, pictures, studies, benchmarks), ``app`` (the dashboard), and the
command line ``granviz.cli`` (with ``python -m granviz``) on top. A module may import its own layer and
the layers below; nothing below the command line imports ``app``; and no
two modules import each other, directly or round a longer circle.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "granviz", "app")


def _module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules():
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _resolve(name):
    """The module of ours that an imported name lives in (longest known prefix)."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in MODULES:
            return cand
        parts.pop()
    return None


def imports_of(module):
    """Modules of ours imported anywhere in ``module`` (AST; every nesting level)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                pkg = base[: len(base) - (node.level - 1)]
                stem = ".".join(pkg + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # "from pkg import mod" imports pkg.mod when that is a module
            names = [f"{stem}.{a.name}" for a in node.names] + [stem]
        else:
            continue
        for n in names:
            m = _resolve(n)
            if m is not None and m != module:
                found.add(m)
    # "from pkg import mod" also listed pkg itself; keep only the most precise
    return found


def layer(module):
    if module in ("granviz.cli", "granviz.__main__") or module.startswith("granviz.cli."):
        return 3
    return {"sim": 0, "granviz": 1, "app": 2}[module.split(".")[0]]


GRAPH = {m: imports_of(m) for m in MODULES}


def test_every_package_has_modules():
    # the walk sees the tree (a broken ROOT would make every check pass)
    for pkg in PACKAGES:
        assert sum(m.split(".")[0] == pkg for m in MODULES) >= 5, pkg
    assert "granviz.cli" in MODULES and "app.server" in MODULES


def test_walk_finds_function_level_imports():
    # granviz.cli.serve imports app inside its main(): the walk must see it
    assert any(m.startswith("app.") for m in GRAPH["granviz.cli.serve"])


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_only_its_layer_and_below(module):
    up = sorted(m for m in GRAPH[module] if layer(m) > layer(module))
    assert not up, f"{module} (layer {layer(module)}) imports modules above it: {up}"


def test_nothing_below_the_command_line_imports_app():
    bad = sorted((m, d) for m, deps in GRAPH.items() if layer(m) < 2
                 for d in deps if d.split(".")[0] == "app")
    assert not bad


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in graph:
                continue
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _without_package_inits(graph):
    """A package's ``__init__`` re-exporting its own modules is not a circle."""
    g = {}
    for m, deps in graph.items():
        g[m] = {d for d in deps if not (MODULES[d].name == "__init__.py"
                                        and m.startswith(d + "."))}
    return g


def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_circles():
    assert _cycles(_without_package_inits(GRAPH)) == []
