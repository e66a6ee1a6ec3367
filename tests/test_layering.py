"""The package's layering: no import cycle between its modules and subpackages, and light tools stay light.

Only module-level imports count (a function-level import is loaded on use, by design, to keep start-up light).
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import hzd_mjx

SRC = pathlib.Path(hzd_mjx.__file__).parent


def _unit(module: str) -> str:
    """hzd_mjx.hzd.controller -> hzd_mjx.hzd (a subpackage is one unit); hzd_mjx.trainer -> itself."""
    return ".".join(module.split(".")[:2])


def _module_name(path: pathlib.Path) -> str:
    relative = path.relative_to(SRC.parent).with_suffix("")
    parts = list(relative.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    """name (dotted, from hzd_mjx) is a module or subpackage of the source tree, not a name inside one."""
    path = SRC.parent / name.replace(".", "/")
    return path.with_suffix(".py").exists() or path.is_dir()


def _module_level_imports(path: pathlib.Path) -> set[str]:
    """hzd_mjx modules imported by top-level statements of path (not inside functions or classes).

    The project imports absolutely; a relative import fails here rather than going unseen."""
    found = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("hzd_mjx")}
        elif isinstance(node, ast.ImportFrom):
            assert not node.level, f"{path}:{node.lineno}: a relative import"
            if node.module.startswith("hzd_mjx"):
                found.add(node.module)
                found |= {f"{node.module}.{alias.name}" for alias in node.names if _is_module(f"{node.module}.{alias.name}")}
    return found


def _unit_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in SRC.rglob("*.py"):
        unit = _unit(_module_name(path))
        targets = {_unit(module) for module in _module_level_imports(path)} - {unit, "hzd_mjx"}
        graph.setdefault(unit, set()).update(targets)
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                return stack[stack.index(target):] + [target]
            if target not in state:
                cycle = visit(target)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_the_graph_reader_sees_known_edges():
    graph = _unit_graph()
    assert "hzd_mjx.config" in graph["hzd_mjx.hzd"]  # hzd.params imports ControllerConfig
    assert "hzd_mjx.hzd" in graph["hzd_mjx.trainer"]  # trainer imports hzd.policy.make_policy
    assert "hzd_mjx.backends" in graph["hzd_mjx.trainer"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_modules_and_subpackages():
    cycle = _find_cycle(_unit_graph())
    assert cycle is None, " -> ".join(cycle)


def test_curve_reads_metrics_without_jax_or_the_trainer():
    code = ("import sys; import hzd_mjx.curve; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('jax', 'mujoco', 'numba') "
            "or m.startswith(('hzd_mjx.trainer', 'hzd_mjx.backends'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
