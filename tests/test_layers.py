"""The package layout shows the pipeline: inside `bayescal`, imports point down the stages only, and there is
no import cycle between its modules. Function-level (lazy) imports count the same as top-level ones.

Stages, bottom first: errors -> experiment -> campaign -> emulator -> inference -> joint (several experiments)
-> planning (the next experiment) -> diagnostics -> reporting -> testing (cheap simulators for tests) -> cli. A module may import its own stage and the stages below it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bayescal"
STAGES = ["errors", "experiment", "campaign", "emulator", "inference", "joint", "planning", "diagnostics", "reporting",
          "testing", "cli"]
TOP = {"__init__", "__main__"}  # the package's front door may import anything


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def stage_of(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) < 2 or parts[0] != "bayescal":
        return None
    return parts[1]


def imports(path: Path) -> set[str]:
    """Every bayescal module `path` imports (``from bayescal.x import y`` counts x.y when x.y is a module)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("bayescal")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("bayescal") and node.level == 0:
            found.add(node.module)
            for a in node.names:
                sub = PACKAGE.parent / (node.module.replace(".", "/") + f"/{a.name}.py")
                if sub.exists():
                    found.add(f"{node.module}.{a.name}")
    return found


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def test_every_module_has_a_stage():
    unknown = sorted(m for m in MODULES if m != "bayescal" and stage_of(m) not in STAGES and m.split(".")[-1] not in TOP)
    assert not unknown, f"modules outside the stages {STAGES}: {unknown}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module):
    if module == "bayescal" or module.split(".")[-1] in TOP:
        return
    own = STAGES.index(stage_of(module))
    upward = sorted(i for i in imports(MODULES[module]) if stage_of(i) in STAGES and STAGES.index(stage_of(i)) > own)
    assert not upward, f"{module} (stage {STAGES[own]}) imports from a later stage: {upward}"


def test_no_import_cycle():
    graph = {m: {i for i in imports(p) if i in MODULES and i != m} for m, p in MODULES.items()
             if m.split(".")[-1] not in TOP and m != "bayescal"}
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for n in graph.get(m, ()):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(n):] + [n]) if n in path else n)
            if n not in state:
                visit(n, path + [n])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])
