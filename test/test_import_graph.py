"""The project's modules import each other without loops, and the libraries stay free of ROS.

Every import of every module of the project's packages is read with ast, wherever it is (the top,
a function, an `if TYPE_CHECKING:` block: a lazy import is an import too), relative imports
resolved. An import loop among the project's own modules fails, naming the modules of the loop and
the line of each import. piano_training, the training library, must not import rclpy or
piano_bringup, not even through another module; nor may any library module (the agents' and the
simulator's packages, node modules aside) import rclpy itself.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The ROS side: a module of these packages may import rclpy (nodes, launcher, recorder, contract).
ROS_PACKAGES = {"piano_bringup", "piano_contract", "piano_recorder", "piano_driver", "piano_mujoco",
                "tf2_msgs"}
# Library modules that are ROS adapters though not nodes (they serialise messages with rclpy).
ROS_ADAPTERS = {"piano_sim.ray_markers"}


def package_roots() -> list[Path]:
    """The folders holding each ROS package's Python package(s)."""
    tops = [ROOT / "bringup", *sorted((ROOT / "src").iterdir()), *sorted((ROOT / "shims").iterdir())]
    return [d for d in tops if (d / "package.xml").is_file()]


@cache
def project_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of every Python package of the project."""
    modules: dict[str, Path] = {}
    for root in package_roots():
        for init in sorted(root.glob("*/__init__.py")):
            pkg = init.parent
            for path in sorted(pkg.rglob("*.py")):
                if "__pycache__" in path.parts:
                    continue
                rel = path.relative_to(root).with_suffix("")
                parts = list(rel.parts)
                if parts[-1] == "__init__":
                    parts.pop()
                modules[".".join(parts)] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported module, line) for every import in the file: project modules by their dotted name,
    anything else by its top-level name."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def resolve(target: str) -> str:
        """The deepest project module named by target (a.b.c may be a function c of module a.b)."""
        while target and target not in modules and "." in target:
            target = target.rpartition(".")[0]
        return target

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append((resolve(alias.name) if alias.name.split(".")[0] in _tops(modules)
                              else alias.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                source = ".".join([*base, node.module] if node.module else base)
            else:
                source = node.module or ""
            if source.split(".")[0] not in _tops(modules):
                found.append((source.split(".")[0], node.lineno))
                continue
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                found.append((sub if sub in modules else resolve(source), node.lineno))
    return found


def _tops(modules: dict[str, Path]) -> set[str]:
    return {m.split(".")[0] for m in modules}


@cache
def import_graph() -> tuple[dict[str, dict[str, int]], dict[str, dict[str, int]]]:
    """module -> {imported project module: line}, and the external top-level names each imports."""
    modules = project_modules()
    graph: dict[str, dict[str, int]] = {}
    external: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        graph[name], external[name] = {}, {}
        for target, line in imports_of(name, path, modules):
            into = graph[name] if target in modules else external[name]
            if target != name:
                into.setdefault(target, line)
    return graph, external


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _describe(component: list[str], graph: dict[str, dict[str, int]]) -> str:
    inside = set(component)
    edges = [f"{a} -> {b} (line {line})" for a in component for b, line in sorted(graph[a].items())
             if b in inside]
    return "; ".join(edges)


def test_the_modules_are_found():
    modules = project_modules()
    assert {"piano_training.trainer", "piano_training.options", "piano_bringup.cli", "piano_sim.world",
            "learning_agents.qlearning"} <= set(modules)


def test_no_import_loops():
    graph, _ = import_graph()
    loops = cycles(graph)
    assert not loops, "import loops:\n" + "\n".join(_describe(c, graph) for c in loops)


def test_the_loop_finder_finds_lazy_and_relative_loops(tmp_path):
    """The check can fail: a loop through a function-level relative import is found."""
    modules = {"pkg": tmp_path / "pkg" / "__init__.py", "pkg.a": tmp_path / "pkg" / "a.py",
               "pkg.b": tmp_path / "pkg" / "b.py"}
    (tmp_path / "pkg").mkdir()
    modules["pkg"].write_text("")
    modules["pkg.a"].write_text("from .b import f\n")
    modules["pkg.b"].write_text("def f():\n    from . import a\n    return a\n")
    graph = {name: {t: line for t, line in imports_of(name, path, modules) if t in modules and t != name}
             for name, path in modules.items()}
    assert graph["pkg.b"] == {"pkg.a": 2}
    assert cycles(graph) == [["pkg.a", "pkg.b"]]


def test_piano_training_imports_neither_rclpy_nor_the_bringup():
    graph, external = import_graph()
    for start in (m for m in graph if m.split(".")[0] == "piano_training"):
        seen, todo, via = {start}, [start], {start: None}
        while todo:
            module = todo.pop()
            assert "rclpy" not in external[module], f"{start} imports rclpy through {_chain(via, module)}"
            assert module.split(".")[0] != "piano_bringup", \
                f"{start} imports the bringup through {_chain(via, module)}"
            for target in graph[module]:
                if target not in seen:
                    seen.add(target)
                    via[target] = module
                    todo.append(target)


def _chain(via: dict[str, str | None], module: str) -> str:
    chain = [module]
    while via[chain[-1]] is not None:
        chain.append(via[chain[-1]])
    return " -> ".join(reversed(chain))


def test_library_modules_do_not_import_rclpy():
    """Only nodes (and the few listed adapters) of the library packages speak ROS."""
    _, external = import_graph()
    offenders = [m for m, names in external.items()
                 if "rclpy" in names and m.split(".")[0] not in ROS_PACKAGES
                 and "node" not in m.rpartition(".")[2] and m not in ROS_ADAPTERS]
    assert not offenders, f"library modules importing rclpy: {', '.join(sorted(offenders))}"
