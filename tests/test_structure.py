"""The package's shape, checked: sizes, kernel parameters, imports (issue #24).

Each rule is one a contributor can break without any other test noticing: a
function that grows past a screenful, a compiled kernel with a long positional
argument list, an import cycle, an import of another module's private name, a
production module that leans on the synthetic world.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "opticap"

MAX_FUNCTION_LINES = 120
MAX_MODULE_LINES = 900
MAX_KERNEL_PARAMETERS = 8
MAX_TOP_LEVEL_MODULES = 16


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _modules() -> dict[str, tuple[Path, ast.Module]]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        out[_module_name(path)] = (path, ast.parse(path.read_text(encoding="utf-8")))
    return out


def _functions(tree: ast.AST) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]


def _is_kernel(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for deco in fn.decorator_list:
        target = deco.func if isinstance(deco, ast.Call) else deco
        if isinstance(target, ast.Attribute) and target.attr in ("njit", "jit"):
            return True
        if isinstance(target, ast.Name) and target.id in ("njit", "jit"):
            return True
    return False


def _type_checking_nodes(tree: ast.Module) -> set[int]:
    """``id`` of the nodes under ``if TYPE_CHECKING:`` (imports for annotations only)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out |= {id(n) for child in node.body for n in ast.walk(child)}
    return out


def _runtime_imports(name: str, tree: ast.Module) -> list[tuple[str, list[str], int]]:
    """``(module, names, line)`` of every import that can run, at module level or
    inside a function (a lazy import closes a cycle too), but not those under
    ``if TYPE_CHECKING:``."""
    package = name if _modules()[name][0].name == "__init__.py" else name.rpartition(".")[0]
    skip = _type_checking_nodes(tree)
    out: list[tuple[str, list[str], int]] = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(alias.name, [], node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.append((base, [alias.name for alias in node.names], node.lineno))
    return out


def _edges() -> dict[str, set[str]]:
    """Module -> the opticap modules its imports load."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, (_, tree) in modules.items():
        for module, names, _ in _runtime_imports(name, tree):
            if not module.startswith("opticap"):
                continue
            targets = {f"{module}.{n}" for n in names if f"{module}.{n}" in modules}
            if module in modules and len(targets) < len(names):
                targets.add(module)
            graph[name] |= {t for t in targets if t != name}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph``, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_function_or_module_too_long() -> None:
    long_modules, long_functions = [], []
    for name, (path, tree) in _modules().items():
        n_lines = len(path.read_text(encoding="utf-8").splitlines())
        if n_lines > MAX_MODULE_LINES:
            long_modules.append(f"{name}: {n_lines} lines")
        for fn in _functions(tree):
            length = (fn.end_lineno or fn.lineno) - fn.lineno + 1
            if length > MAX_FUNCTION_LINES:
                long_functions.append(f"{name}.{fn.name} (line {fn.lineno}): {length} lines")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"


def test_compiled_kernels_take_few_parameters() -> None:
    kernels, too_many = 0, []
    for name, (_, tree) in _modules().items():
        for fn in _functions(tree):
            if not _is_kernel(fn):
                continue
            kernels += 1
            a = fn.args
            n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
            if n > MAX_KERNEL_PARAMETERS:
                too_many.append(f"{name}.{fn.name}: {n} parameters")
    assert kernels > 50  # the rule reads the kernels it means to
    assert not too_many, f"kernels over {MAX_KERNEL_PARAMETERS} parameters: {too_many}"


def test_no_import_cycle_between_modules() -> None:
    assert _cycle(_edges()) is None, f"import cycle: {' -> '.join(_cycle(_edges()) or [])}"


def _package(name: str) -> str:
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else name


def test_no_import_cycle_between_packages() -> None:
    graph: dict[str, set[str]] = {}
    for name, targets in _edges().items():
        here = _package(name)
        graph.setdefault(here, set()).update(_package(t) for t in targets if _package(t) != here)
    graph.pop("opticap", None)  # the package's own lazy entry points
    assert _cycle(graph) is None, f"package import cycle: {' -> '.join(_cycle(graph) or [])}"


def test_no_import_of_another_modules_private_name() -> None:
    modules, bad = _modules(), []
    for name, (_, tree) in modules.items():
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom) or not (node.module or "").startswith(
                "opticap"
            ):
                continue
            for alias in node.names:
                private = alias.name.startswith("_") and not alias.name.startswith("__")
                if private and f"{node.module}.{alias.name}" not in modules:
                    bad.append(f"{name} line {node.lineno}: {node.module}.{alias.name}")
    assert not bad, f"imports of private names: {bad}"


def test_production_code_does_not_import_the_synthetic_world() -> None:
    # The synthetic world's own users: the demo, the ``opticap synth`` command, and the
    # package's front door, whose lazy entry points include ``write_take``.
    users = ("opticap", "opticap.demo", "opticap.cli.takes")
    bad = []
    for name, (_, tree) in _modules().items():
        if name.startswith("opticap.synth") or name in users:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("opticap.synth"):
                bad.append(f"{name} line {node.lineno}: {node.module}")
            if isinstance(node, ast.Import):
                bad += [
                    f"{name}: {a.name}" for a in node.names if a.name.startswith("opticap.synth")
                ]
    assert not bad, f"production modules importing opticap.synth: {bad}"


def test_few_modules_at_the_top_level() -> None:
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


@pytest.mark.parametrize("rule", [_cycle])
def test_the_cycle_finder_finds_a_cycle(rule) -> None:  # type: ignore[no-untyped-def]
    assert rule({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert rule({"a": {"b"}, "b": {"c"}, "c": set()}) is None
