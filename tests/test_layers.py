"""The package layout shows the pipeline: inside `bayescal`, imports point down the stages only, and there is
no import cycle between its modules. Function-level (lazy) imports count the same as top-level ones.

Stages, bottom first: errors -> experiment -> campaign -> emulator -> inference -> joint (several experiments)
-> planning (the next experiment) -> diagnostics -> reporting -> testing (cheap simulators for tests) -> cli. A module may import its own stage and the stages below it.

Over the whole repository (dem, studies, bench and tests too): no import cycle between any two modules, and no
module over MAX_LINES lines (split by job).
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


# ---- the whole tree: no import cycle, no module over MAX_LINES -------------------------------------------------
# Every Python file of the repository (bayescal, dem, studies, bench, examples, experiments, tests), not only the
# package. An edge is what a statement imports: `import a.b` -> a.b; `from a import b` -> a.b when that is a
# module of the tree, else a; relative imports resolved against the importing module's package. Function-level
# and `if TYPE_CHECKING:` imports count like top-level ones (a cycle through an annotation is still two modules
# that each need the other). A module's own enclosing packages are not counted as imported by it (Python
# initialises them first whatever the module says), only what it names.

REPO = PACKAGE.parent
MAX_LINES = 800
SKIP_DIRS = {".git", ".venv", "venv", "build", "dist", "node_modules", "__pycache__"}


def tree_modules(root: Path = REPO) -> dict[str, Path]:
    """{dotted module name: file} of every .py file below `root` outside hidden, virtual-env and build folders."""
    found = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if any(p in SKIP_DIRS or p.startswith(".") or p.endswith(".egg-info") for p in rel.parts[:-1]):
            continue
        parts = rel.with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def tree_imports(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of `modules` that `module` (the file `path`) imports, itself and its own packages aside."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    named = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            named |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[:len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for a in node.names:
                sub = f"{source}.{a.name}" if source else a.name
                named.add(sub if sub in modules else source)
    own = {module.rsplit(".", k)[0] for k in range(1, module.count(".") + 1)}
    return {m for m in named if m in modules and m != module and m not in own}


def import_cycles(modules: dict[str, Path]) -> list[list[str]]:
    """The strongly connected components of more than one module of the import graph (Tarjan), each sorted."""
    graph = {m: sorted(tree_imports(m, p, modules)) for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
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
                cycles.append(sorted(component))

    for v in graph:
        if v not in index:
            connect(v)
    return sorted(cycles)


def test_no_import_cycle_in_the_tree():
    modules = tree_modules()
    assert {"bayescal.cli", "dem.silo", "studies.fidelity.analyse"} <= set(modules)
    cycles = import_cycles(modules)
    lines = []
    for component in cycles:
        inside = set(component)
        lines.append(" <-> ".join(component) + ": " + "; ".join(
            f"{m} imports {', '.join(sorted(tree_imports(m, modules[m], modules) & inside))}" for m in component))
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def test_the_cycle_finder_sees_lazy_relative_and_annotation_imports(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("from pkg.a import f\n")
    (tmp_path / "pkg" / "a.py").write_text("def f():\n    from . import b\n")
    (tmp_path / "pkg" / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.a import f\n")
    (tmp_path / "pkg" / "c.py").write_text("import pkg.b\nfrom pkg import d\n")
    (tmp_path / "pkg" / "d.py").write_text("from .. import pkg\n")
    assert import_cycles(tree_modules(tmp_path)) == [["pkg.a", "pkg.b"]]


def test_no_module_over_max_lines():
    long = {m: n for m, p in tree_modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines (split them by job): {long}"
