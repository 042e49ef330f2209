"""The architecture, checked: who may import whom, module size, no import cycle, pyflakes clean.

The import graph is read from the source (ast), every `import` statement counted wherever it
stands (module level or inside a function: a lazy import is still a dependency).
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("agent", "mapper", "protocol", "runtime", "deploy")
MAX_LINES = 700


def _modules() -> dict[str, Path]:
    mods = {}
    for folder in FOLDERS:
        for path in (REPO / folder).rglob("*.py"):
            if not (path.parent / "__init__.py").exists():  # deploy/examples: user programs, not the package
                continue
            rel = path.relative_to(REPO).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            mods[".".join(["poricov", *parts])] = path
    return mods


def _imports(path: Path, name: str, is_package: bool) -> set[str]:
    """Absolute names of everything `path` imports (relative imports resolved)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_package else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        deps = set()
        for imp in _imports(path, name, path.name == "__init__.py"):
            while imp and imp not in mods:
                imp = imp.rpartition(".")[0]
            if imp and imp != name:
                deps.add(imp)
        graph[name] = deps
    return graph


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for d in graph[todo.pop()]:
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_agent_node_depends_on_nothing_of_sim_chaos_or_bench():
    graph = _graph()
    banned = ("poricov.runtime.sim", "poricov.runtime.chaos", "poricov.runtime.bench", "poricov.runtime.cli")
    for name in graph:
        if name.startswith("poricov.runtime.node"):
            bad = sorted(d for d in _closure(graph, name) if d.startswith(banned))
            assert not bad, f"{name} depends on {bad}"


def test_dependencies_point_one_way():
    """runtime → agent → (mapper, protocol); mapper and protocol depend on nothing of ours."""
    allowed = {"poricov.agent": ("poricov.agent", "poricov.mapper", "poricov.protocol"),
               "poricov.mapper": ("poricov.mapper",), "poricov.protocol": ("poricov.protocol",),
               "poricov.deploy": ("poricov.deploy",)}
    for name, deps in _graph().items():
        for top, ok in allowed.items():
            if name.startswith(top):
                bad = sorted(d for d in deps if not d.startswith(ok))
                assert not bad, f"{name} imports {bad}"


def test_only_the_runtime_imports_zenoh_and_the_agent_reads_no_clock():
    for name, path in _modules().items():
        imports = _imports(path, name, path.name == "__init__.py")
        if not name.startswith("poricov.runtime"):
            assert not any(i == "zenoh" or i.startswith("zenoh.") for i in imports), name
        if name.startswith("poricov.agent"):
            assert not imports & {"time", "socket", "asyncio", "datetime"}, name


def test_no_import_cycle():
    graph = _graph()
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

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    # a package's __init__ importing its own sub-modules is not a cycle of ideas
    cycles = [c for c in cycles if not all(m.startswith(min(c, key=len) + ".") or m == min(c, key=len) for m in c)]
    assert not cycles, f"import cycles: {cycles}"


def test_no_module_is_longer_than_the_limit():
    long = {str(p.relative_to(REPO)): n for p in _modules().values()
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_pyflakes_reports_nothing():
    r = subprocess.run([sys.executable, "-m", "pyflakes", *FOLDERS, "tests"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0 and not r.stdout.strip(), r.stdout[-4000:] + r.stderr[-2000:]
