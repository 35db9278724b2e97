"""The import structure of src/ilgate: no package cycles, no hidden imports, layers point down.

Read from the source with ``ast`` (nothing is imported), so a violation is reported with its
file and line even when importing the package would fail. A "package" is the first component
under ``ilgate`` (``ilgate.gates.offline`` -> ``gates``); a top-level module such as
``ilgate.decision`` is its own package. The layer order is the numbered list under "Layers" in
docs/REDESIGN.md, so the plan and this test cannot drift apart.

Library modules import ilgate at module top. The command line is the one place that reaches
modules another way: ``ilgate.cli`` imports a command's module only when that command runs,
through its table (``COMMANDS``); each module path named there counts here as an import by
``cli``, so a cycle or a layer violation through the table is caught like any other.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "ilgate"
PLAN = ROOT / "docs" / "REDESIGN.md"

# Two modules outside the plan's list: the package root holds only constants
# (``__version__``, ``EVALUATOR_VERSION``) and so sits below everything; ``python -m ilgate``
# is the command line's entry point and so sits with ``cli``.
ROOT_PACKAGE = "ilgate"
MAIN = "__main__"
CLI_TABLE = SRC / "cli" / "__init__.py"


@dataclass(frozen=True)
class Import:
    source: str  # package that imports, e.g. "gates"
    target: str  # package imported, e.g. "verdicts"
    module: str  # dotted module imported, e.g. "ilgate.verdicts"
    where: str  # "src/ilgate/gates/offline.py:12"
    in_function: bool


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ROOT_PACKAGE


def _is_module(dotted: str) -> bool:
    base = SRC.parent.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The ilgate modules an import statement loads (empty for third-party imports)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name == "ilgate" or a.name.startswith("ilgate.")]
    if node.level:  # relative: resolve against the importing module's package
        anchor = module.split(".") if is_package else module.split(".")[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join(anchor + ([node.module] if node.module else []))
    else:
        base = node.module or ""
    if base != "ilgate" and not base.startswith("ilgate."):
        return []
    # ``from ilgate.x import y`` loads ilgate.x.y when y is a submodule, else only ilgate.x.
    subs = [f"{base}.{a.name}" for a in node.names if _is_module(f"{base}.{a.name}")]
    return subs or [base]


class _Collector(ast.NodeVisitor):
    def __init__(self, path: Path):
        self.path = path
        self.module = _module_name(path)
        self.is_package = path.name == "__init__.py"
        self.depth = 0  # > 0 inside a function, method or lambda
        self.found: list[Import] = []

    def _scope(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _scope

    def _import(self, node: ast.Import | ast.ImportFrom) -> None:
        where = f"{self.path.relative_to(ROOT).as_posix()}:{node.lineno}"
        source = MAIN if self.module == f"{ROOT_PACKAGE}.{MAIN}" else _package_of(self.module)
        for target in _targets(node, self.module, self.is_package):
            self.found.append(Import(source, _package_of(target), target, where, self.depth > 0))

    visit_Import = visit_ImportFrom = _import


def _table_imports() -> list[Import]:
    """The modules the CLI's command table names (every ``"ilgate.…"`` string in COMMANDS)."""
    tree = ast.parse(CLI_TABLE.read_text(encoding="utf-8"), filename=str(CLI_TABLE))
    tables = [node.value for node in tree.body if isinstance(node, ast.AnnAssign | ast.Assign)
              and any(isinstance(t, ast.Name) and t.id == "COMMANDS"
                      for t in (node.targets if isinstance(node, ast.Assign) else [node.target]))]
    assert len(tables) == 1, f"{CLI_TABLE}: expected one COMMANDS table, found {len(tables)}"
    where = CLI_TABLE.relative_to(ROOT).as_posix()
    return [
        Import("cli", _package_of(node.value), node.value, f"{where}:{node.lineno}", False)
        for node in ast.walk(tables[0])
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("ilgate.")
    ]


def _imports() -> list[Import]:
    found: list[Import] = []
    for path in sorted(SRC.rglob("*.py")):
        collector = _Collector(path)
        collector.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        found += collector.found
    return found + _table_imports()


def _layers() -> dict[str, int]:
    """Package -> layer number (1 = top) from the numbered list under "## Layers"."""
    text = PLAN.read_text(encoding="utf-8")
    section = re.search(r"^## Layers.*?$(.*?)^## ", text, re.M | re.S)
    assert section, f"{PLAN} has no '## Layers' section"
    layers: dict[str, int] = {}
    for number, line in re.findall(r"^(\d+)\.\s+(.*)$", section.group(1), re.M):
        for name in re.findall(r"`([a-z_]+)`", line):
            layers[name] = int(number)
    assert layers, f"no numbered layer list found under '## Layers' in {PLAN}"
    layers[ROOT_PACKAGE] = max(layers.values()) + 1
    layers[MAIN] = layers["cli"]
    return layers


def _report(title: str, lines: list[str]) -> str:
    return f"{len(lines)} {title}:\n  " + "\n  ".join(lines)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one package (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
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
                components.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return components


def test_the_collector_sees_imports():
    # Guards against a collector that silently finds nothing (and so passes everything).
    imports = _imports()
    assert any(i.source == "cli" and i.target == "errors" for i in imports)
    assert any(i.source == "fsio" and i.module == "ilgate.hashing" for i in imports)


def test_the_cli_table_names_every_command_module():
    # A table entry is an import: it must name a module that exists, and every command module
    # must be reachable from the table (nothing else imports them).
    named = {i.module for i in _table_imports()}
    assert named, f"no module paths found in COMMANDS in {CLI_TABLE}"
    missing = sorted(m for m in named if not _is_module(m))
    assert not missing, f"COMMANDS in {CLI_TABLE.name} names modules that do not exist: {missing}"
    registering = {_module_name(p) for p in (SRC / "cli").glob("*.py") if "def register(" in p.read_text()}
    unlisted = sorted(registering - named)
    assert not unlisted, f"command modules not in COMMANDS (so never loaded): {unlisted}"


def test_no_function_level_ilgate_imports():
    bad = [f"{i.where}: imports {i.module} inside a function" for i in _imports() if i.in_function]
    assert not bad, _report("function-level ilgate imports (a cycle in hiding: move the "
                            "shared type down instead)", bad)


def test_no_import_cycles_between_packages():
    imports = [i for i in _imports() if i.source != i.target]
    edges: dict[str, set[str]] = defaultdict(set)
    for i in imports:
        edges[i.source].add(i.target)
    lines = []
    for component in _cycles(edges):
        members = set(component)
        lines.append("cycle between " + ", ".join(component) + ":")
        lines += [f"  {i.where}: {i.source} -> {i.module}" for i in imports
                  if i.source in members and i.target in members]
    assert not lines, _report("lines describing package import cycles", lines)


def test_every_package_has_a_layer():
    layers = _layers()
    packages = {i.source for i in _imports()} | {
        _package_of(_module_name(p)) for p in SRC.rglob("*.py") if p.name != f"{MAIN}.py"}
    missing = sorted(packages - set(layers))
    assert not missing, f"packages missing from the layer list in {PLAN.name}: {missing}"


def test_packages_import_only_their_own_layer_or_lower():
    layers = _layers()
    bad = [f"{i.where}: {i.source} (layer {layers[i.source]}) imports {i.module} "
           f"(layer {layers[i.target]})"
           for i in _imports()
           if i.source in layers and i.target in layers and layers[i.target] < layers[i.source]]
    assert not bad, _report("imports from a higher layer", bad)
