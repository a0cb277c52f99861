"""The package as a whole: its public API, its import graph, its shipped data."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import tubeherd

SRC = Path(tubeherd.__file__).resolve().parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str) -> set[str]:
    """The tubeherd modules a module imports, at any depth of its code."""
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("tubeherd")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("tubeherd"):
                # "from tubeherd.x import y" is y's module when y is one, else x
                for a in node.names:
                    sub = f"{mod}.{a.name}"
                    out.add(
                        sub
                        if (SRC.parent / sub.replace(".", "/")).with_suffix(".py").exists()
                        or (SRC.parent / sub.replace(".", "/")).is_dir()
                        else mod
                    )
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    return {
        name: {m for m in _imports(p, name) if m in modules} - {name} for name, p in modules.items()
    }


def test_the_package_has_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle = stack[stack.index(m) :] + [m]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_the_checker_would_see_a_cycle(tmp_path, monkeypatch):
    """The cycle check is not vacuous: the graph has the edges it must see."""
    graph = _graph()
    assert "tubeherd.errors" in graph["tubeherd.bench"]
    assert "tubeherd.cli" not in graph["tubeherd.bench"]  # the cycle of the old layout
    assert "tubeherd.control.mpc.terms" in graph["tubeherd.control.stages.envelop"]


def test_the_controller_never_imports_the_simulator():
    graph = _graph()
    control = [n for n in graph if n.startswith(("tubeherd.control", "tubeherd.avoidance"))]
    for n in control:
        assert not any("plants" in m or "mujoco" in m for m in graph[n]), n


@pytest.mark.parametrize("name", tubeherd.__all__)
def test_every_public_name_resolves(name):
    assert getattr(tubeherd, name) is not None


def test_importing_tubeherd_stays_light():
    import subprocess
    import sys

    code = "import sys, tubeherd; print(' '.join(m for m in ('casadi', 'mujoco', 'matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_shipped_data_is_package_data():
    from tubeherd.bench.problems import fixture_path
    from tubeherd.scenario import packaged_scenarios, resolve_scenario

    names = packaged_scenarios()
    assert "demo" in names and sum(n.startswith("paper/") for n in names) == 10
    assert resolve_scenario("fig8a").name == "fig8a.yaml"
    assert fixture_path().is_file()
    assert importlib.resources.files("tubeherd").joinpath("data/mpc_problems.npz").is_file()
