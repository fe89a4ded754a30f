"""Imports run one way: loading params needs neither the simulator nor any method's model, no module of
vggtdp imports itself back through others, and no project import hides inside a function."""

import ast
import subprocess
import sys

from tests.conftest import PROJECT_ROOT
from vggtdp.pipeline import _module_file, imported_modules

LIBRARY = sorted(p for p in (PROJECT_ROOT / "vggtdp").rglob("*.py") if "__pycache__" not in p.parts)


def _imports_of(file):
    """The project files that importing `file` runs directly (each imported module and its packages)."""
    found = set()
    for name in imported_modules(file):
        parts = name.split(".")
        found |= {f for i in range(1, len(parts) + 1) if (f := _module_file(".".join(parts[:i]))) and f != file}
    return found


def test_loading_params_imports_neither_metaworld_mujoco_nor_a_model():
    code = ("import sys; from vggtdp.config import load_params; p = load_params('params.yaml'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('metaworld', 'mujoco', 'torch') "
            "or m.endswith('.modeling')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=PROJECT_ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def cycles(graph: dict) -> list[list]:
    """Every cycle a depth-first walk of `graph` ({node: nodes it imports}) closes, as the path around it."""
    found, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph.get(node, ()), key=str):
            if state.get(nxt) == "open":
                found.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(graph, key=str):
        if node not in state:
            visit(node, [node])
    return found


def test_there_is_no_import_cycle_among_the_library_modules():
    found = cycles({f: _imports_of(f) for f in LIBRARY})
    assert not found, f"import cycles: {[[p.relative_to(PROJECT_ROOT).as_posix() for p in c] for c in found]}"


def test_the_cycle_walk_reports_two_modules_importing_each_other():
    assert cycles({"config": {"rules"}, "rules": {"config"}, "stage": {"config"}}) == [["config", "rules", "config"]]
    assert cycles({"stage": {"config"}, "config": set()}) == []


def test_no_project_import_is_placed_inside_a_function():
    hidden = []
    for file in LIBRARY:
        for function in ast.walk(ast.parse(file.read_text())):
            if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(function):
                    names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                             else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
                    if any(n.split(".")[0] == "vggtdp" for n in names):
                        hidden.append(f"{file.relative_to(PROJECT_ROOT)}:{node.lineno}")
    assert not hidden, f"project imports inside functions (import at the top; a cycle is a design error): {hidden}"
