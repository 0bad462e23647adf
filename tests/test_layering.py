"""The layering of the README's "Layers" table: every module is in it, and every import points down.

The table (README.md, section "Layers") is the one definition: this test reads it, so a module
added without a row, or an import that runs back up, fails here with the module and the line.
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("math", "core", "simulation", "processes", "applications", "CLI")
# Repository folder -> the package it is installed as (pyproject's package-dir).
PACKAGES = {
    "synteleop": "synteleop",
    "sim": "synteleop.sim",
    "processes": "synteleop.processes",
    "tools": "synteleop.tools",
}
# The math layer computes: no Drake, LCM, camera, YAML or file access.
MATH_FORBIDDEN = ("pydrake", "drake", "lcm", "synteleop_lcm", "mediapipe", "cv2", "yaml", "json", "pickle", "os",
                  "pathlib", "io", "shutil", "subprocess", "socket", "importlib", "scipy.io")  # fmt: skip
FILE_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "loadtxt", "savetxt", "savez",
              "savez_compressed", "loadmat", "savemat"}  # fmt: skip
# LCM lives in the simulation's interface systems and above.
LCM_MODULES = ("lcm", "synteleop_lcm", "drake")


def module_name(path: Path) -> str:
    """synteleop/x.py -> synteleop.x, sim/x.py -> synteleop.sim.x, synteleop/config/__init__.py -> synteleop.config."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    parts = [PACKAGES[parts[0]], *parts[1:]]
    return ".".join(p for p in parts if p != "__init__")


def readme_layers() -> dict[str, str]:
    """Module name -> layer, from the README's Layers table."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Layers") :]
    section = section[: section.index("\n## ")]
    rows = re.findall(r"^\| `([^`]+\.py)` \| (\w+) \|", section, flags=re.M)
    assert rows, "no module rows in the README's Layers table"
    table = {}
    for path, layer in rows:
        assert layer in LAYERS, f"README Layers row {path}: unknown layer {layer!r}; layers are {LAYERS}"
        name = module_name(ROOT / path)
        assert name not in table, f"README Layers table lists {path} twice"
        table[name] = layer
    return table


def project_modules() -> dict[str, Path]:
    """Every module of the packages, except package __init__ files that hold only a docstring."""
    found = {}
    for folder in PACKAGES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "__pycache__" in path.parts or (path.name == "__init__.py" and _docstring_only(path)):
                continue
            found[module_name(path)] = path
    return found


def _docstring_only(path: Path) -> bool:
    body = ast.parse(path.read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def imports_of(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in the file, lazy ones inside functions included."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            out += [(node.lineno, f"{base}.{alias.name}") for alias in node.names] + [(node.lineno, base)]
    return out


def target_module(imported: str, modules: dict[str, Path]) -> str | None:
    """The project module an import reaches (the longest matching module name), or None."""
    parts = imported.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def test_every_module_is_in_the_readme_table_and_nothing_else():
    table, modules = readme_layers(), project_modules()
    missing = sorted(set(modules) - set(table))
    stale = sorted(set(table) - set(modules))
    assert not missing, f"modules without a row in the README's Layers table: {missing}"
    assert not stale, f"README Layers rows for modules that do not exist: {stale}"


def upward_imports(path: Path, name: str, table: dict[str, str], modules: dict[str, Path]) -> list[str]:
    """The imports of module `name` (source at `path`) that reach a higher layer, one line each."""
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    shown, found = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name, []
    for line, imported in imports_of(path, name):
        target = target_module(imported, modules)
        if target and target != name and rank[table[target]] > rank[table[name]]:
            found.append(f"{shown}:{line} ({table[name]}) imports {target} ({table[target]})")
    return found


def test_imports_point_down_only():
    table, modules = readme_layers(), project_modules()
    upward = [line for name, path in modules.items() for line in upward_imports(path, name, table, modules)]
    assert not upward, "imports that run back up:\n" + "\n".join(sorted(set(upward)))


def test_math_layer_has_no_drake_lcm_or_io():
    table, modules = readme_layers(), project_modules()
    bad = []
    for name in (n for n, layer in table.items() if layer == "math"):
        path = modules[name]
        tree = ast.parse(path.read_text())
        for line, imported in imports_of(path, name):
            if any(imported == m or imported.startswith(m + ".") for m in MATH_FORBIDDEN):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                called = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
                if called in FILE_CALLS:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} calls {called}()")
    assert not bad, "the math layer must not touch Drake, LCM or files:\n" + "\n".join(bad)


def test_lcm_only_from_the_simulation_layer_up():
    table, modules = readme_layers(), project_modules()
    bad = [
        f"{modules[name].relative_to(ROOT)}:{line} imports {imported}"
        for name, layer in table.items()
        if layer in ("math", "core")
        for line, imported in imports_of(modules[name], name)
        if imported.split(".")[0] in LCM_MODULES and not imported.startswith("drake_models")
    ]
    assert not bad, "LCM in the math or core layer:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "source,expected",
    [
        ("from synteleop.tools.replay import main\n", True),  # core -> applications: up
        ("from synteleop.joints import FINGERS\n", False),  # core -> math: down
        ("def f():\n    from synteleop.processes import arm\n", True),  # a lazy import counts
    ],
)
def test_the_check_sees_an_upward_import(tmp_path, source, expected):
    """The scan itself: an import from a core module up to an application is found, one down is not."""
    path = tmp_path / "allegro_map.py"  # stands in for the core module synteleop.allegro_map
    path.write_text(source)
    found = upward_imports(path, "synteleop.allegro_map", readme_layers(), project_modules())
    assert bool(found) is expected, found
