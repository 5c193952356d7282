"""The layers of ARCHITECTURE.md hold: the contract passes, can fail, covers every module; no import cycles,
and no import of the project's own modules hidden inside a function."""

import ast
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import grimp

from conftest import ROOT

PACKAGES = ("framework", "controllers")
LINT = str(Path(sys.executable).parent / "lint-imports")  # installed with the test extras

# Deferred imports of the project's own modules still to be lifted by the engineers who own these files.
DEFERRED_ALLOWED = {"framework/compare.py"}


def lint(folder):
    return subprocess.run([LINT, "--no-cache", "--no-logo", str(folder / "pyproject.toml")], cwd=folder,
                          capture_output=True, text=True, timeout=300, env={"PATH": "/usr/bin:/bin",
                                                                             "PYTHONPATH": str(folder)})


def layers() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["type"] == "layers"]
    return contract["layers"]


def test_the_tree_keeps_the_layers():
    result = lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 kept, 0 broken" in result.stdout


def test_a_wrong_way_import_breaks_the_contract(tmp_path):
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    model = tmp_path / "framework" / "model.py"
    model.write_text(model.read_text() + "\nfrom .studies import KINDS  # the wrong way: a model knows no study\n")
    result = lint(tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "0 kept, 1 broken" in result.stdout
    assert "framework.model -> framework.studies" in result.stdout


def test_every_module_sits_in_a_layer():
    named = {name.strip("() ") for line in layers() for name in line.replace(":", "|").split("|")}
    modules = {f"framework.{p.stem}" for p in (ROOT / "framework").glob("*.py") if p.stem != "__init__"}
    modules |= {f"framework.{p.name}" for p in (ROOT / "framework").iterdir() if (p / "__init__.py").exists()}
    assert modules - named == set(), "add these modules to the layers in pyproject.toml and ARCHITECTURE.md"
    assert "controllers" in named


def test_no_import_cycles():
    graph = grimp.build_graph(*PACKAGES)
    cycles = [c for c in _strongly_connected(graph) if len(c) > 1]
    assert cycles == [], f"import cycles: {cycles}"


def test_no_deferred_imports_of_the_project():
    """An import of framework or controllers inside a function hides a dependency (often a cycle)."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = str(path.relative_to(ROOT))
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    found += [f"{relative}:{inner.lineno}" for inner in ast.walk(node) if _own(inner)]
    assert [f for f in found if f.split(":")[0] not in DEFERRED_ALLOWED] == []


def _own(node) -> bool:
    if isinstance(node, ast.ImportFrom):
        return node.level > 0 or (node.module or "").split(".")[0] in PACKAGES
    if isinstance(node, ast.Import):
        return any(alias.name.split(".")[0] in PACKAGES for alias in node.names)
    return False


def _strongly_connected(graph) -> list[set[str]]:
    """Tarjan's strongly connected components of the module import graph."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(module):
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for other in graph.find_modules_directly_imported_by(module):
            if other not in index:
                visit(other)
                low[module] = min(low[module], low[other])
            elif other in on_stack:
                low[module] = min(low[module], index[other])
        if low[module] == index[module]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == module:
                    break
            out.append(component)

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for module in sorted(graph.modules):
        if module not in index:
            visit(module)
    return out
