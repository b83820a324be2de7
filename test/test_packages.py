"""The packages: each imports from this workspace, installs the console scripts it declares, is in the
ament index, declares the packages it imports; the import graph of src/ has no cycle; the robot side
does not depend on the simulator."""
from __future__ import annotations

import ast
import importlib
import importlib.metadata as md
import os
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ["slip_domain", "slip_common", "slip_sim", "slip_estimator", "slip_controller", "slip_consensus",
            "slip_recording", "slip_view", "slip_bringup", "slip_analysis", "slip_offline"]
ROBOT_SIDE = ["slip_controller", "slip_estimator", "slip_consensus"]
PURE = ["slip_domain", "slip_analysis", "slip_offline"]     # no rclpy anywhere in these


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_from_the_workspace(package):
    module = importlib.import_module(package)
    # the import must come from this checkout (through install/), not from somewhere else
    assert pathlib.Path(module.__file__).resolve().is_relative_to(ROOT / "src" / package)


@pytest.mark.parametrize("package", PACKAGES)
def test_console_scripts_installed(package):
    dist = md.distribution(package.replace("_", "-"))
    scripts = [ep for ep in dist.entry_points if ep.group == "console_scripts"]
    declared = {line.split("=")[0].strip().strip('"') for line in
                (ROOT / "src" / package / "setup.py").read_text().splitlines()
                if f"= {package}." in line}
    assert {ep.name for ep in scripts} == declared
    for ep in scripts:
        path = ROOT / "install" / package / "lib" / package / ep.name
        assert path.is_file() and os.access(path, os.X_OK), f"{path} is not installed"
        assert callable(ep.load()), f"{ep.value} does not resolve"


@pytest.mark.parametrize("package", PACKAGES + ["slip_msgs"])
def test_package_is_in_the_ament_index(package):
    from ament_index_python.packages import get_package_share_directory
    share = pathlib.Path(get_package_share_directory(package))
    assert (share / "package.xml").is_file()
    assert '<package format="3">' in (share / "package.xml").read_text()


def _declared(package: str) -> set[str]:
    manifest = (ROOT / "src" / package / "package.xml").read_text()
    return set(re.findall(r"<(?:exec_)?depend>(slip_[a-z]+)</", manifest))


@pytest.mark.parametrize("package", PACKAGES)
def test_the_imports_of_a_package_are_the_dependencies_its_package_xml_declares(package):
    imported = set()
    for path in (ROOT / "src" / package / package).rglob("*.py"):
        imported |= set(re.findall(r"^\s*(?:from|import) (slip_[a-z]+)", path.read_text(), re.M))
    assert imported - {package} == _declared(package)


def module_graph() -> dict[str, set[str]]:
    """module -> the slip_* modules it imports, at module level or inside functions (imports for
    type checkers only, under ``if TYPE_CHECKING:``, run nowhere and are left out)."""
    modules = {}
    for path in (ROOT / "src").glob("slip_*/slip_*/**/*.py"):
        rel = path.relative_to(ROOT / "src")
        if rel.parts[0] != rel.parts[1]:
            continue
        modules[".".join(rel.parts[1:]).removesuffix(".py").removesuffix(".__init__")] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and getattr(node.test, "id", getattr(node.test, "attr", "")) == "TYPE_CHECKING"
                for n in ast.walk(node)}
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps
    return graph


def test_the_module_import_graph_of_src_has_no_cycle():
    graph = module_graph()
    assert len(graph) > 50 and graph["slip_bringup.runtime"], "the graph was not read"
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = path[path.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_package_dependencies_have_no_cycle():
    deps = {p: _declared(p) - {"slip_msgs"} for p in PACKAGES}
    order: list[str] = []
    while deps:
        ready = sorted(p for p, d in deps.items() if not d - set(order))
        assert ready, f"package dependency cycle among {sorted(deps)}"
        order += ready
        for p in ready:
            del deps[p]


@pytest.mark.parametrize("package", ROBOT_SIDE)
def test_the_robot_side_does_not_depend_on_the_simulator(package):
    assert "slip_sim" not in _declared(package)
    closure, todo = set(), [package]
    while todo:                     # nor through another package
        for d in _declared(todo.pop()) - {"slip_msgs"}:
            if d not in closure:
                closure.add(d)
                todo.append(d)
    assert "slip_sim" not in closure
    graph = module_graph()
    for module, imported in graph.items():
        if module.split(".")[0] == package:
            assert not {m for m in imported if m.startswith("slip_sim")}, f"{module} imports the simulator"


@pytest.mark.parametrize("package", PURE)
def test_a_pure_package_does_not_import_rclpy(package):
    for path in (ROOT / "src" / package / package).rglob("*.py"):
        assert not re.search(r"^\s*(?:from|import) rclpy", path.read_text(), re.M), f"{path} imports rclpy"
