"""The package's import graph has no cycle (module-level and function-level imports alike)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: the installed packages and the folders of the checkout they are (pyproject.toml's package-dir)
PACKAGES = {
    "balance_harness": "harness",
    "balance_harness.models": "models",
    "balance_harness.controllers": "controllers",
}


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    folder, *parts = rel.parts
    if parts[-1] == "__init__":
        parts.pop()
    package = next(pkg for pkg, root in PACKAGES.items() if root == folder)
    return ".".join([package, *parts])


def import_graph() -> dict[str, set[str]]:
    """``module -> project modules it imports`` (anywhere in its body), ``*_pb2`` files excluded."""
    files = [
        p for root in PACKAGES.values() for p in (REPO / root).rglob("*.py") if not p.name.endswith("_pb2.py")
    ]
    mods = {module_name(p): p for p in files}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(p.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                while n and n not in mods:
                    n = n.rpartition(".")[0]
                if n and n != m and n not in PACKAGES:
                    graph[m].add(n)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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


def test_no_import_cycles():
    graph = import_graph()
    assert (
        "balance_harness.batches.jobs" in graph["balance_harness.batches.ray_executor"]
        and "balance_harness.trial.spec" in graph["balance_harness.trial.loop"]
    )
    assert cycles(graph) == []


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_compiled_functions_call_only_compiled_functions_of_their_own_file():
    """numba's on-disk cache (``cache=True``) is invalidated by a change of the function's own file only.

    A compiled function calling one compiled in another file would keep running the other file's old
    code after that file changes. So every numba function may call only numba functions of its module.
    """
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    checked = 0
    for pkg, root in PACKAGES.items():
        for info in pkgutil.walk_packages([str(REPO / root)], prefix=f"{pkg}."):
            if info.name.endswith(("_pb2", "__main__")):
                continue
            mod = importlib.import_module(info.name)
            for name, obj in vars(mod).items():
                if not isinstance(obj, CPUDispatcher) or obj.py_func.__module__ != mod.__name__:
                    continue
                checked += 1
                for ref in obj.py_func.__code__.co_names:
                    callee = mod.__dict__.get(ref)
                    if isinstance(callee, CPUDispatcher):
                        assert callee.py_func.__module__ == mod.__name__, (
                            f"{mod.__name__}.{name} calls {callee.py_func.__module__}.{ref} (compiled in "
                            "another file: numba's cache would not see that file change)"
                        )
    assert checked >= 20  # the kernels, the bounds, the kinematics, the polygon, the loop's and bridge's


#: the parts of the package, lowest first: a part may import only the parts before it (docs/architecture.md)
LAYERS = (
    "errors",
    "models",
    "controllers",
    "logs",
    "trial",
    "pictures",
    "analysis",
    "batches",
    "measure",
    "cli",
)
#: what the lowest parts may import, where it is less than every part before them
ALLOWED = {"errors": set(), "models": set(), "controllers": {"models"}, "logs": {"errors"}}


def part(module: str) -> str:
    """The part of ``balance_harness.<part>[.<module>]`` (``__main__`` belongs to the CLI)."""
    name = module.split(".")[1]
    return "cli" if name == "__main__" else name


def parts_graph() -> dict[str, set[str]]:
    """:func:`import_graph` without the package's own ``__init__`` (it sits above every part)."""
    return {m: deps for m, deps in import_graph().items() if "." in m}


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """``"a -> b"`` for every import of a module of part ``a`` from a part ``b`` that ``a`` may not import."""
    bad = []
    for m, deps in graph.items():
        a = part(m)
        below = ALLOWED.get(a, set(LAYERS[: LAYERS.index(a)]))
        bad += [f"{m} -> {d}" for d in sorted(deps) if part(d) != a and part(d) not in below]
    return bad


def test_each_part_imports_only_the_parts_below_it():
    graph = parts_graph()
    assert {part(m) for m in graph} <= set(LAYERS) | {"scenarios"}
    assert layer_violations(graph) == []


def test_layer_check_flags_an_upward_import():
    graph = {
        "balance_harness.trial.loop": {"balance_harness.analysis.report"},
        "balance_harness.logs.x": set(),
    }
    assert layer_violations(graph) == ["balance_harness.trial.loop -> balance_harness.analysis.report"]
