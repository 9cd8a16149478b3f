"""The architecture, read from the imports (docs/architecture.md draws it).

Every module of reach_ca belongs to one layer; a module may import from its own layer and the
layers below it, never from one above. The core imports nothing of ROS. There is no import
cycle between modules. No module is over 450 lines and no function over 60, but for the
numerical kernels docs/architecture.md names. Imports inside functions count like the others: a
deferred import upward is still an arrow upward.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "reach_ca"
ARCHITECTURE = ROOT / "docs" / "architecture.md"

# Lowest first. A module may import from any layer at or before its own, and from nothing after.
CORE_LAYERS = ("base", "sets", "dynamics", "tubes", "identify", "design", "online", "scenarios", "sim")
# Outside the core: what each part may import besides the whole core.
ALLOWED = {
    "figures": {"figures"},
    "campaign": {"campaign", "figures"},
    "interface": {"interface"},
    "nodes": {"interface", "nodes"},
    "harness": {"interface", "nodes", "harness"},
    "logs": {"logs"},
    "commands": {"interface", "nodes", "harness", "commands", "figures", "campaign", "logs"},
}
ROS_MODULES = re.compile(r"^(rclpy|rosidl_\w+|builtin_interfaces|\w+_msgs|\w+_srvs|lifecycle_msgs|ament_index_python)(\.|$)")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60


@dataclass(frozen=True)
class Module:
    name: str            # dotted, e.g. reach_ca.core.tubes.reach
    path: Path
    tree: ast.Module

    @property
    def part(self) -> str:
        """'core.<layer>' for the core, the subpackage otherwise ('' for reach_ca itself)."""
        parts = self.name.split(".")[1:]
        if not parts:
            return ""
        if parts[0] == "core":
            return "core." + parts[1] if len(parts) > 1 else "core"
        return parts[0]


def _modules() -> list[Module]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(Module(".".join(parts), path, ast.parse(path.read_text(), str(path))))
    return out


MODULES = _modules()


def _imports(module: Module) -> set[str]:
    """Every module name this one imports, anywhere in the file, relative imports resolved."""
    found = set()
    package = module.name if module.path.name == "__init__.py" else module.name.rsplit(".", 1)[0]
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)   # "from pkg import module"
    known = {m.name for m in MODULES}
    return {name for name in found if not name.startswith("reach_ca") or name in known}


def _part_of(name: str) -> str:
    return Module(name, Path(), ast.Module([], [])).part


def _may_import(importer: str, imported: str) -> bool:
    if importer == "" or importer.startswith("core"):
        if importer == "":
            return imported.startswith("core")
        if imported == "core":
            return True
        if not imported.startswith("core."):
            return False
        return CORE_LAYERS.index(imported[5:]) <= CORE_LAYERS.index(importer[5:])
    return imported.startswith("core") or imported in ALLOWED[importer]


def test_every_subpackage_has_a_layer():
    parts = {m.part for m in MODULES}
    unknown = parts - {"", "core"} - {f"core.{layer}" for layer in CORE_LAYERS} - set(ALLOWED)
    assert not unknown, f"subpackages with no layer (add them to this test and docs/architecture.md): {sorted(unknown)}"


def test_no_arrow_from_a_lower_layer_to_a_higher_one():
    wrong = []
    for m in MODULES:
        for name in sorted(_imports(m)):
            if name.startswith("reach_ca.") and not _may_import(m.part, _part_of(name)):
                wrong.append(f"{m.name} ({m.part or 'reach_ca'}) imports {name} ({_part_of(name)})")
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)


def test_only_the_ros_layers_import_ros():
    ros_parts = {"interface", "nodes", "harness", "commands"}
    wrong = [f"{m.name} imports {name}" for m in MODULES if m.part not in ros_parts
             for name in sorted(_imports(m)) if ROS_MODULES.match(name)]
    assert not wrong, "ROS imported outside interface/, nodes/, harness/ and commands/:\n" + "\n".join(wrong)


def test_no_import_cycle():
    graph = {m.name: {n for n in _imports(m) if n.startswith("reach_ca") and n != m.name} for m in MODULES}
    # a package's __init__ importing its own modules is not a cycle with them
    for name, deps in graph.items():
        graph[name] = {d for d in deps if not name.startswith(d + ".")}
    state, stack, cycles = {}, [], []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                cycles.append(" -> ".join(stack[stack.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep)
        stack.pop()
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def _named_kernels() -> set[str]:
    """The kernels docs/architecture.md names: rows `| `core/x/y.py` `function` | ... |` of the
    table under its '## Sizes', as 'core.x.y.function'."""
    text = ARCHITECTURE.read_text()
    section = text.split("## Sizes", 1)
    assert len(section) == 2, f"{ARCHITECTURE} has no '## Sizes' section"
    body = section[1].split("\n## ", 1)[0]
    return {f"{path[:-3].replace('/', '.')}.{name}"
            for path, name in re.findall(r"^\| `([\w/]+\.py)` `(\w+)` \|", body, flags=re.M)}


def test_no_module_over_450_lines():
    long = [f"{m.path.relative_to(ROOT)}: {n} lines" for m in MODULES
            if (n := len(m.path.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not long, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(long)


def test_no_function_over_60_lines_but_the_named_kernels():
    kernels = _named_kernels()
    long, seen = [], set()
    for m in MODULES:
        for node in ast.walk(m.tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                qual = f"{m.name.removeprefix('reach_ca.')}.{node.name}"
                if n > MAX_FUNCTION_LINES:
                    if qual in kernels:
                        seen.add(qual)
                    else:
                        long.append(f"{m.path.relative_to(ROOT)}:{node.lineno} {node.name}: {n} lines")
    assert not long, (f"functions over {MAX_FUNCTION_LINES} lines (split them, or name a numerical kernel in "
                      f"docs/architecture.md):\n" + "\n".join(long))
    assert kernels <= seen, f"docs/architecture.md names kernels that are not long (or not there): {sorted(kernels - seen)}"


@pytest.mark.parametrize("importer, imported, allowed", [
    ("core.design", "core.tubes", True), ("core.tubes", "core.design", False), ("core.sim", "core.sim", True),
    ("core.base", "interface", False), ("nodes", "interface", True), ("interface", "nodes", False),
    ("figures", "campaign", False), ("campaign", "figures", True), ("commands", "harness", True),
    ("", "core.scenarios", True), ("", "nodes", False),
])
def test_the_rule_itself(importer, imported, allowed):
    """The checker tells an allowed arrow from a forbidden one (so the tests above can fail)."""
    assert _may_import(importer, imported) is allowed
