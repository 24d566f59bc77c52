"""The layers import downwards only: geometry and kinematics know nothing of robots, robot adapters nothing
of perception, perception nothing of the planner, the planner nothing of the app. An upward import, even a
lazy one inside a function, fails here with the file and line that made it."""

from __future__ import annotations

import ast
from pathlib import Path

from backend.pepper import REPO_ROOT

# Lowest first; a module may import its own layer and the layers below it.
LAYERS: list[tuple[str, ...]] = [
    (
        "backend.errors",
        "backend.pepper",
        "backend.paths",
        "backend.util",
        "backend.config",
        "backend.settings_base",
        "backend.tool_settings",
        "backend.perception_settings",
        "backend.robot_password",
    ),
    ("backend.geometry", "backend.kinematics"),
    ("robot_adapters", "models"),
    ("backend.perception",),
    ("backend.mapping",),
    ("backend.planner", "backend.sessions"),
    # zenoh set up the project's way: what the app's bus, the router and the console share.
    ("backend.transport",),
    # The operator's app: runtime, command table, API, bus, 3D view, pages.
    ("backend.app",),
    # What joins apps across hosts, and the Foxglove door: both over the app.
    ("backend.fleet", "backend.foxglove"),
    # The product put together, as `pepper-grasp serve` runs it.
    ("backend.served_app",),
    ("backend.benchmarks",),
    # The command lines, over everything.
    ("backend.cli",),
]


def layer_of(module: str) -> int | None:
    if module == "backend":  # the package itself
        return 0
    # The longest prefix that names the module decides.
    matches = [
        (len(p), index)
        for index, prefixes in enumerate(LAYERS)
        for p in prefixes
        if module == p or module.startswith(p + ".")
    ]
    return max(matches)[1] if matches else None


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO_ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(tree: ast.Module) -> list[tuple[str, int]]:
    """Every import, at any depth, except those only type checkers see."""
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.module, node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def test_no_module_imports_a_layer_above_its_own():
    upward: list[str] = []
    files = [p for folder in ("backend", "robot_adapters", "models") for p in (REPO_ROOT / folder).rglob("*.py")]
    assert len(files) > 50
    for path in files:
        own = layer_of(module_name(path))
        assert own is not None, f"{path} is in no layer: add its package to LAYERS"
        for imported, line in imports_of(ast.parse(path.read_text())):
            theirs = layer_of(imported)
            if theirs is not None and theirs > own:
                upward.append(f"{path.relative_to(REPO_ROOT)}:{line} imports {imported}")
    assert not upward, "\n".join(upward)


def test_the_layer_check_catches_an_upward_import():
    tree = ast.parse("def f():\n    from backend.planner.machine import GraspMachine\n")
    planner = layer_of("backend.planner")
    assert [layer_of(m) for m, _ in imports_of(tree)] == [planner]
    assert layer_of("robot_adapters.sim.session") == 2 < layer_of("backend.mapping") < planner


def package_of(module: str) -> str:
    """The package a module counts in: each subpackage of backend and robot_adapters, and each of their top
    modules (robot_adapters.factory builds the adapters, robot_adapters.interface is what they implement), models."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] in ("backend", "robot_adapters") else parts[0]


def package_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The groups of packages that import each other, each group sorted (Tarjan's strongly connected parts)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(package: str) -> None:
        index[package] = low[package] = len(index)
        stack.append(package)
        for other in edges.get(package, ()):
            if other not in index:
                visit(other)
                low[package] = min(low[package], low[other])
            elif other in stack:
                low[package] = min(low[package], index[other])
        if low[package] == index[package]:
            group = [stack.pop()]
            while group[-1] != package:
                group.append(stack.pop())
            if len(group) > 1:
                cycles.append(sorted(group))

    for package in list(edges):
        if package not in index:
            visit(package)
    return cycles


def test_no_two_packages_import_each_other_even_through_others():
    edges: dict[str, set[str]] = {}
    for folder in ("backend", "robot_adapters", "models"):
        for path in (REPO_ROOT / folder).rglob("*.py"):
            own = package_of(module_name(path))
            for imported, _ in imports_of(ast.parse(path.read_text())):
                if imported.split(".")[0] in ("backend", "robot_adapters", "models"):
                    theirs = package_of(imported)
                    if theirs != own:
                        edges.setdefault(own, set()).add(theirs)
    assert not package_cycles(edges)


def test_the_cycle_check_catches_a_loop_through_a_third_package():
    edges = {
        "backend.app": {"backend.fleet"},
        "backend.fleet": {"backend.transport"},
        "backend.transport": {"backend.app"},
    }
    assert package_cycles(edges) == [["backend.app", "backend.fleet", "backend.transport"]]
    assert package_cycles({"backend.app": {"backend.fleet"}}) == []
