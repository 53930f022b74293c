"""The import graph of the project: labeler < estimator < cli, the estimator's subpackages import downward
only (networks < data < inference < evaluation < training < workflows), and no module takes part in an
import cycle, counting the imports inside functions too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("labeler", "estimator", "cli")
ESTIMATOR_ORDER = ("networks", "data", "inference", "evaluation", "training", "workflows")


def module_files() -> dict[str, Path]:
    """Dotted module name (armsight.x.y) -> file, for every module of the three packages."""
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(["armsight", *parts])] = path
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path], unresolved: list | None = None) -> set[str]:
    """The project modules ``name`` imports anywhere in its file (module level or inside functions); project
    imports that name no module go to ``unresolved``."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # ``from pkg import name``: the module pkg.name where there is one, else pkg itself
            targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in modules else stem for a in node.names]
        else:
            continue
        found.update(t for t in targets if t in modules and t != name)
        if unresolved is not None:
            unresolved += [f"{name}: {t}" for t in targets if t.startswith("armsight.") and t not in modules
                           and not t.startswith("armsight.calibration_data")]
    return found


def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def layer(module: str) -> tuple[int, int]:
    """(package rank, estimator subpackage rank) of a module; estimator/__init__ and top-level estimator
    modules rank above the subpackages (nothing should import them)."""
    parts = module.split(".")
    package = PACKAGES.index(parts[1])
    if parts[1] != "estimator":
        return package, 0
    sub = parts[2] if len(parts) > 2 and parts[2] in ESTIMATOR_ORDER else None
    return package, ESTIMATOR_ORDER.index(sub) if sub else len(ESTIMATOR_ORDER)


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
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
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_is_read_from_the_sources():
    graph = import_graph()
    assert "armsight.estimator.inference.pipeline" in graph
    assert "armsight.estimator.networks.keypoint_model" in graph["armsight.estimator.inference.pipeline"]
    # an import inside a function counts
    assert any("armsight.estimator.evaluation" in w for w in graph["armsight.cli.estimator_cmd"])


def test_every_project_import_names_a_module():
    modules, unresolved = module_files(), []
    for name, path in modules.items():
        imports_of(name, path, modules, unresolved)
    assert unresolved == []


def test_packages_and_subpackages_import_downward_only():
    graph = import_graph()
    upward = sorted(f"{v} -> {w}" for v, targets in graph.items() for w in targets if layer(w) > layer(v))
    assert upward == []


def test_no_import_cycles_even_inside_functions():
    assert cycles(import_graph()) == []


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_cli_imports_the_packages_and_nothing_imports_cli():
    graph = import_graph()
    cli = {v for v in graph if v.startswith("armsight.cli")}
    assert any(w.startswith("armsight.estimator") for v in cli for w in graph[v])
    assert any(w.startswith("armsight.labeler") for v in cli for w in graph[v])
    assert not [v for v in graph if v not in cli and graph[v] & cli]


def test_scripts_benchmarks_and_tests_import_what_exists():
    """Every ``from armsight.x import name`` in benchmarks/, scripts/ and tests/ (also inside functions and in
    the scripts' child-process sources) names an existing module and attribute."""
    import importlib
    import importlib.util
    import re

    missing = []
    for folder in ("benchmarks", "scripts", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            sources = [text] + re.findall(r'"""(.*?)"""', text, flags=re.S)
            for source in sources:
                try:
                    tree = ast.parse(source)
                except SyntaxError:
                    continue
                for node in ast.walk(tree):
                    if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").startswith(
                            "armsight."):
                        try:
                            module = importlib.import_module(node.module)
                        except ImportError as exc:
                            missing.append(f"{path.name}: {node.module} ({exc})")
                            continue
                        missing += [f"{path.name}: {node.module}.{a.name}" for a in node.names
                                    if not hasattr(module, a.name)
                                    and not (hasattr(module, "__path__")
                                             and importlib.util.find_spec(f"{node.module}.{a.name}"))]
    assert missing == []
