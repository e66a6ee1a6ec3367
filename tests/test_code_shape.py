"""The source tree's size and shape limits, read from its AST.

Limits (STYLE.md, "The shape of the code"): no function in src/ reaches 60 lines, no class exceeds
200 lines, no file exceeds 500 lines, no function outside the numba kernel takes more than 10
parameters, and no module reaches into another module's private names.

Run as a script (`python tests/test_code_shape.py`) to print every finding; the tests fail while
any remain.
"""

from __future__ import annotations

import ast
import pathlib
import sys

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "hzd_mjx"
MAX_FUNCTION_LINES = 59
MAX_CLASS_LINES = 200
MAX_FILE_LINES = 500
MAX_PARAMETERS = 10
# The numba kernel's functions take flat arrays and scalars by design (numba has no structs that
# cross the jit boundary cheaply); the parameter limit does not apply to them, nor to the kernel's
# batch loops (backends/native_loops.py).
KERNEL_PARTS = ("kernel",)
KERNEL_FILES = ("backends/native_loops.py",)


def _files() -> list[pathlib.Path]:
    return sorted(SRC.rglob("*.py"))


def _relative(path: pathlib.Path) -> str:
    return str(path.relative_to(SRC.parent))


def _in_kernel(path: pathlib.Path) -> bool:
    relative = path.relative_to(SRC)
    return relative.parts[0] in KERNEL_PARTS or relative.as_posix() in KERNEL_FILES


def _span(node: ast.AST) -> int:
    start = min([node.lineno] + [d.lineno for d in getattr(node, "decorator_list", [])])
    return node.end_lineno - start + 1


def _num_parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    args = node.args
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    names += [a.arg for a in (args.vararg, args.kwarg) if a is not None]
    return len([n for n in names if n not in ("self", "cls")])


def _module_names() -> set[str]:
    names = set()
    for path in _files():
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        names.add(parts[-1] if parts[-1] != "__init__" else parts[-2])
    return names


def findings() -> dict[str, list[str]]:
    """Every breach of the limits, by kind: long functions, long classes, long files, many
    parameters, private access across modules."""
    found: dict[str, list[str]] = {"functions": [], "classes": [], "files": [], "parameters": [],
                                   "private": []}
    modules = _module_names()
    for path in _files():
        text = path.read_text()
        tree = ast.parse(text)
        name = _relative(path)
        if len(text.splitlines()) > MAX_FILE_LINES:
            found["files"].append(f"{name}: {len(text.splitlines())} lines")
        imported = {alias.asname or alias.name.split(".")[-1]
                    for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                    for alias in node.names}
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if _span(node) > MAX_FUNCTION_LINES:
                    found["functions"].append(f"{name}:{node.lineno} {node.name}: {_span(node)} lines")
                if not _in_kernel(path) and _num_parameters(node) > MAX_PARAMETERS:
                    found["parameters"].append(
                        f"{name}:{node.lineno} {node.name}: {_num_parameters(node)} parameters")
            elif isinstance(node, ast.ClassDef) and _span(node) > MAX_CLASS_LINES:
                found["classes"].append(f"{name}:{node.lineno} {node.name}: {_span(node)} lines")
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                owner, attr = node.value.id, node.attr
                if (owner in imported and owner in modules and attr.startswith("_")
                        and not attr.startswith("__")):
                    found["private"].append(f"{name}:{node.lineno} {owner}.{attr}")
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hzd_mjx"):
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        found["private"].append(f"{name}:{node.lineno} from {node.module} import {alias.name}")
    return found


def test_no_function_reaches_60_lines():
    assert findings()["functions"] == []


def test_no_class_exceeds_200_lines():
    assert findings()["classes"] == []


def test_no_file_exceeds_500_lines():
    assert findings()["files"] == []


def test_no_function_outside_the_kernel_takes_more_than_10_parameters():
    assert findings()["parameters"] == []


def test_no_module_reaches_into_another_modules_private_names():
    assert findings()["private"] == []


if __name__ == "__main__":
    result = findings()
    for kind, items in result.items():
        print(f"{kind}: {len(items)}")
        for item in items:
            print(f"  {item}")
    sys.exit(1 if any(result.values()) else 0)
