"""The public API: ``from opticap import ...``, a cheap ``import opticap``, its pages, packaging."""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType

import pytest

import opticap

ROOT = Path(__file__).resolve().parents[1]

#: Heavy modules that ``import opticap`` must not load (it loads nothing but itself).
HEAVY = ("numpy", "scipy", "numba", "cv2", "matplotlib", "av", "ezc3d", "c3d", "rich", "typer")


def _tool(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", opticap.__all__)
def test_every_name_of_all_imports_from_the_package(name: str) -> None:
    namespace: dict[str, object] = {}
    exec(f"from opticap import {name}", namespace)
    assert namespace[name] is getattr(opticap, name)
    if name != "__version__":
        module, attribute = opticap._ENTRY_POINTS[name]
        assert namespace[name] is getattr(importlib.import_module(module), attribute)


def test_names_differing_from_a_module_survive_the_module_import() -> None:
    """``label_tracks`` and ``reconstruct_take``: ``opticap.labelling.label`` stays the module."""
    import opticap.labelling.label
    import opticap.reconstruct

    assert opticap.label_tracks is opticap.labelling.label.label
    assert opticap.reconstruct_take is opticap.reconstruct.reconstruct
    assert isinstance(opticap.labelling.label, ModuleType)
    assert not set(opticap.__all__) & {"label", "reconstruct", "match", "track", "export"}


def test_dir_unknown_names_and_the_type_checking_imports() -> None:
    assert set(opticap.__all__) <= set(dir(opticap))
    with pytest.raises(AttributeError, match="no attribute 'no_such_thing'"):
        _ = opticap.no_such_thing  # type: ignore[attr-defined]
    # What type checkers see (the TYPE_CHECKING imports) is what __getattr__ gives.
    tree = ast.parse((ROOT / "src" / "opticap" / "__init__.py").read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.dump(n))
    seen = {
        alias.asname or alias.name: (node.module, alias.name)
        for node in block.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert seen == opticap._ENTRY_POINTS


def test_import_opticap_is_cheap() -> None:
    code = (
        "import sys, opticap; "
        f"print('eager:', *(m for m in {HEAVY!r} if m in sys.modules)); "
        "opticap.Trajectories; print('numba' in sys.modules)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    eager, numba_after_trajectories = result.stdout.splitlines()
    assert eager == "eager:"
    assert numba_after_trajectories == "False"  # the data model does not need the kernels


def test_the_version_is_the_package_metadata() -> None:
    with (ROOT / "pyproject.toml").open("rb") as f:
        project = tomllib.load(f)
    assert opticap.__version__ == project["project"]["version"]
    assert importlib.metadata.version("opticap") == opticap.__version__


def test_licence_and_build_requirement() -> None:
    with (ROOT / "pyproject.toml").open("rb") as f:
        pyproject = tomllib.load(f)
    assert pyproject["project"]["license"] == "BSD-3-Clause"
    assert pyproject["project"]["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License") and "opticap developers" in text
    (setuptools,) = [r for r in pyproject["build-system"]["requires"] if "setuptools" in r]
    assert re.fullmatch(r"setuptools>=77,<\d+", setuptools), setuptools


def test_api_page_is_current() -> None:
    page = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    assert page == _tool("api_docs").render(), "docs/api.md is stale: run tools/api_docs.py"


def test_python_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every ```python block of docs/python.md, in order, in one namespace, in an empty folder."""
    text = (ROOT / "docs" / "python.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "__main__"}
    for k, block in enumerate(blocks):
        exec(compile(block, f"docs/python.md block {k + 1}", "exec"), namespace)
    assert (tmp_path / "export" / "walk.c3d").is_file()
    assert (tmp_path / "reconstructed" / "viewer.html").is_file()


def test_the_test_command_runs_the_docstring_examples() -> None:
    """`make test` runs pytest with the pyproject's options: the docstring examples
    in src/ are collected and run beside the tests."""
    with (ROOT / "pyproject.toml").open("rb") as f:
        options = tomllib.load(f)["tool"]["pytest"]["ini_options"]
    assert "--doctest-modules" in options["addopts"].split()
    assert "src/opticap" in options["testpaths"]
    assert "pytest" in (ROOT / "Makefile").read_text()
    examples = [p for p in (ROOT / "src" / "opticap").rglob("*.py") if ">>> " in p.read_text()]
    assert len(examples) >= 5  # the doctests are real, in several modules
