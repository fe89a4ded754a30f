"""What a stage's code is: its script and every project module it imports, transitively.

dvc.yaml lists these as each stage's code deps, and the stage's MLflow run hashes the same files
(`vggtdp.tracking.stage_run`), so both come from this one function. `python -m vggtdp.pipeline` prints
each stage's list; `--write` puts them into dvc.yaml (data deps and comments stay), and
tests/test_dvc_deps.py fails when dvc.yaml and the imports disagree.

A folder stands for all its files when the stage imports every module in it, so a stage that uses
the whole of vggtdp/encoders depends on `vggtdp/encoders` and a new file there counts too.

Methods are found by name at run time (vggtdp.methods.get), not imported: a stage for one method (its cmd
names `${item.method}` or `${viewpoint.method}`) depends on that method's folder,
`vggtdp/methods/${item.method}`, and on no other method's, so a new or edited method reruns only its own
stages. Loading params builds every configured method's config (validation only: it can refuse a params
file, never change an output), so the stages that do not read a method's section do not depend on it.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "vggtdp"


def _module_file(name: str) -> Path | None:
    path = ROOT / Path(*name.split("."))
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").is_file() else None


METHODS = f"{PACKAGE}/methods"
METHOD_VARIABLE = re.compile(r"\$\{([\w.]+\.method)\}")  # ${item.method}, ${viewpoint.method}


def imported_modules(file: Path) -> set[str]:
    """Project modules `file` imports, at module level and inside functions (an imported name that is
    itself a module counts as one)."""
    tree = ast.parse(file.read_text(), str(file))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.split(".")[0] == PACKAGE}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == PACKAGE:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names if _module_file(f"{node.module}.{a.name}")}
    return names


def imported_files(script: str | Path) -> set[Path]:
    """The script and every project file that importing it runs (package __init__ files included)."""
    seen: set[Path] = set()
    todo = [(ROOT / script).resolve()]
    while todo:
        file = todo.pop()
        if file in seen:
            continue
        seen.add(file)
        for name in imported_modules(file):
            parts = name.split(".")
            todo += [f for i in range(1, len(parts) + 1) if (f := _module_file(".".join(parts[:i])))]
    return seen


def _python_files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*.py") if "__pycache__" not in p.parts}


def method_folder(method: str) -> str:
    """The code of one method, as a dep: `vggtdp/methods/<method>` (or its `${...}` variable in dvc.yaml)."""
    return f"{METHODS}/{method}"


def code_deps(script: str | Path, method: str | None = None) -> list[str]:
    """The stage's code deps as dvc.yaml lists them: files, or a folder whose every module is imported, then
    the folder of the method the stage is for (`method`: a name, or dvc.yaml's `${item.method}`)."""
    files = imported_files(script)
    deps: set[Path] = set()
    for file in files:
        covered = file
        for folder in file.parents:  # the widest folder below the root that is imported whole
            if folder == ROOT or folder == ROOT / PACKAGE:
                break
            if _python_files(folder) <= files:
                covered = folder
        deps.add(covered)
    deps = {d for d in deps if not any(p in deps for p in d.parents)}  # a folder covers its files
    listed = sorted(d.relative_to(ROOT).as_posix() for d in deps)
    if method is not None:
        folder = method_folder(method)
        listed = [d for d in listed if not d.startswith(folder + "/") and d != folder] + [folder]
    return listed


def is_code(dep: str) -> bool:
    return dep.startswith(("stages/", f"{PACKAGE}/"))


def stage_scripts(dvc_yaml: dict) -> dict[str, str]:
    """stage name in dvc.yaml -> the script its cmd runs."""
    scripts = {}
    for name, stage in dvc_yaml["stages"].items():
        stage = stage.get("do", stage)
        scripts[name] = next(w for w in stage["cmd"].split() if w.startswith("stages/") and w.endswith(".py"))
    return scripts


def stage_method(dvc_yaml: dict, name: str) -> str | None:
    """The `${...method}` variable the stage's cmd is for, as dvc.yaml writes it, or None."""
    stage = dvc_yaml["stages"][name]
    found = set(METHOD_VARIABLE.findall(stage.get("do", stage)["cmd"]))
    if len(found) > 1:
        raise ValueError(f"dvc.yaml stage {name}'s cmd names several methods: {sorted(found)}")
    return "${" + found.pop() + "}" if found else None


def write_dvc_yaml(path: Path = ROOT / "dvc.yaml") -> bool:
    """Replace each stage's code deps with code_deps(script); returns whether dvc.yaml changed."""
    from ruamel.yaml import YAML

    yaml = YAML()
    yaml.width = 120
    yaml.indent(mapping=2, sequence=4, offset=2)  # dvc.yaml's own layout
    text = path.read_text()
    data = yaml.load(text)
    for name, script in stage_scripts(data).items():
        stage = data["stages"][name]
        deps = stage.get("do", stage)["deps"]
        # data deps keep their place after the code and their end-of-line comments
        kept = [(d, deps.ca.items.get(i)) for i, d in enumerate(deps) if not is_code(str(d))]
        code = code_deps(script, stage_method(data, name))
        deps.clear()
        deps.ca.items.clear()
        deps.extend(code + [d for d, _ in kept])
        for i, (_, comment) in enumerate(kept, start=len(code)):
            if comment:
                deps.ca.items[i] = comment
    from io import StringIO

    out = StringIO()
    yaml.dump(data, out)
    changed = out.getvalue() != text
    if changed:
        path.write_text(out.getvalue())
    return changed


if __name__ == "__main__":
    import yaml as pyyaml

    if "--write" in sys.argv:
        print("dvc.yaml " + ("updated" if write_dvc_yaml() else "already matches the imports"))
    else:
        dvc_yaml = pyyaml.safe_load((ROOT / "dvc.yaml").read_text())
        for stage, script in stage_scripts(dvc_yaml).items():
            print(f"{stage}: {' '.join(code_deps(script, stage_method(dvc_yaml, stage)))}")
