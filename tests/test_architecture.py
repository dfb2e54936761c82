"""The package's layers (docs/architecture.md): every import points down, none forms a cycle.

Imports are read from the source (module level and inside functions alike), so a lazy
import cannot hide an upward dependency.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import emrm_drake

PACKAGE = Path(emrm_drake.__file__).resolve().parent

# Bottom to top; layers of equal rank are siblings and may not import each other.
RANKS = {"runtime": 0, "arm": 1, "mechanics": 2, "systems": 3, "analysis": 3,
         "experiments": 4, "batch": 5, "cli": 6, "": 7}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in RANKS) else ""


def _imports(module: str) -> set[str]:
    """The package modules `module` imports (a `from pkg import sub` names the submodule)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                     for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0] == "emrm_drake" and n != module)
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_is_in_a_known_layer():
    unknown = sorted(m for m in MODULES if _layer(m) not in RANKS)
    assert not unknown


def upward_imports(module: str, targets) -> list[str]:
    mine = _layer(module)
    bad = []
    for target in targets:
        theirs = _layer(target)
        if target == "emrm_drake" and mine != "":
            bad.append(f"{target} (the public face, top)")
        elif theirs != mine and RANKS[theirs] >= RANKS[mine]:
            bad.append(f"{target} (layer {theirs or 'root'})")
    return bad


def find_cycle(graph: dict) -> list[str] | None:
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph[m]):
            t = t if t in graph else t.rpartition(".")[0]
            if state.get(t) == "open":
                return stack[stack.index(t):] + [t]
            if t in graph and t not in state:
                found = visit(t)
                if found:
                    return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module):
    bad = upward_imports(module, GRAPH[module])
    assert not bad, f"{module} (layer {_layer(module) or 'root'}) imports up or sideways: {bad}"


def test_no_import_cycle():
    cycle = find_cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_rules_can_fail():
    """Planted faults are reported: an upward import, a sideways one, a cycle."""
    assert upward_imports("emrm_drake.arm.spec", ["emrm_drake.experiments.scenario"])
    assert upward_imports("emrm_drake.systems.planner", ["emrm_drake.analysis.workspace"])
    assert upward_imports("emrm_drake.systems.planner", ["emrm_drake"])
    assert not upward_imports("emrm_drake.systems.planner", ["emrm_drake.arm.spec"])
    assert find_cycle({"a.x": {"a.y"}, "a.y": {"a.z"}, "a.z": {"a.x"}}) == [
        "a.x", "a.y", "a.z", "a.x"]
    assert find_cycle({"a.x": {"a.y"}, "a.y": set()}) is None
    assert "emrm_drake.arm.spec" in GRAPH["emrm_drake.mechanics.kinematics"]


def test_the_library_chooses_no_matplotlib_backend():
    """No `matplotlib.use` and no pyplot anywhere in the package: figures are `Figure`
    objects, so a notebook's inline backend keeps working after any library call."""
    offenders = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr == "use" and \
                    isinstance(node.value, ast.Name) and node.value.id == "matplotlib":
                offenders.append(f"{module}: matplotlib.use")
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
                if any(n and n.startswith("matplotlib.pyplot") for n in names):
                    offenders.append(f"{module}: imports pyplot")
    assert not offenders


def test_importing_and_plotting_leave_pyplot_unloaded(tmp_path):
    code = f"""
import importlib, sys
for m in {sorted(m for m in MODULES if not m.endswith("__main__"))!r}:
    importlib.import_module(m)
from emrm_drake.experiments.scenario import load_scenario, scenario_path
from emrm_drake.experiments.case_study import run_scenario
run_scenario(load_scenario(scenario_path("case_study"), duration=0.05), {str(tmp_path)!r},
             replay=False)
assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "path.png").stat().st_size > 0
