"""Every import in vinejax/ points down the layer table of ARCHITECTURE.md; no import cycles; no
function-local vinejax imports except those marked ``# optional: <dependency>``.

The layer table (between ``<!-- layers: begin -->`` and ``<!-- layers: end -->``) names the units of
each layer in backticks: a top-level module (``errors``) or package (``vision``), and ``*.cli`` for
every package's command module. The allowed list (between ``<!-- allowed: begin -->`` and
``<!-- allowed: end -->``) holds lines ``- `a` → `b```: unit ``a`` may import unit ``b`` of the same
layer. Units of the lowest and the highest layer may import each other.

Violations are reported per unit (one test each), so a unit that is being reworked can be listed in
``KNOWN_VIOLATIONS`` without hiding new violations elsewhere.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "vinejax"
DOC = ROOT / "ARCHITECTURE.md"

#: Units whose violations are known and being fixed on another branch: their test is an expected
#: failure until they are clean, and fails as soon as they are (remove them from here then). The
#: coordinator empties this set after merging the hardware / simulation rework.
KNOWN_VIOLATIONS: dict[str, set[str]] = {
    "calibration.cli": {"imports"},
    "vision.cli": {"imports"},
    "geometry.cli": {"imports"},
}

#: The trailing comment that allows a function-local vinejax import (it keeps an optional
#: dependency optional), e.g. ``from vinejax.scale import ray_map  # optional: ray``.
OPTIONAL_MARK = re.compile(r"#\s*optional:\s*\S+")

#: Words that point outside the repository (design notes, the paper's source, people's roles):
#: the code and its docstrings must stand on their own.
OUTSIDE_WORDS = re.compile(r"DESIGN\.md|FACTS\.md|paper\.tex|\bengineers?\b", re.I)


# ----------------------------------------------------------------------------- the document

def _between(text: str, name: str) -> str:
    m = re.search(rf"<!-- {name}: begin -->(.*?)<!-- {name}: end -->", text, re.S)
    assert m, f"ARCHITECTURE.md has no <!-- {name}: begin/end --> block"
    return m.group(1)


def read_layers(text: str) -> dict[str, int]:
    """Unit name → layer number, from the markdown table's first two columns."""
    layers: dict[str, int] = {}
    for line in _between(text, "layers").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not re.match(r"^\d+\b", cells[0]):
            continue  # header or separator row
        level = int(re.match(r"^\d+", cells[0]).group())
        for name in re.findall(r"`([\w.*]+)`", cells[1]):
            assert name not in layers, f"{name} is listed in two layers"
            layers[name] = level
    assert layers, "the layer table is empty"
    return layers


def read_allowed(text: str) -> set[tuple[str, str]]:
    """``(importer unit, imported unit)`` pairs allowed within one layer."""
    pairs = set()
    for line in _between(text, "allowed").splitlines():
        m = re.match(r"^\s*-\s*`([\w.*]+)`\s*→\s*`([\w.*]+)`", line)
        if m:
            pairs.add((m.group(1), m.group(2)))
    return pairs


# ----------------------------------------------------------------------------- the code

@dataclass(frozen=True)
class Import:
    importer: str        # dotted module name, e.g. "vinejax.vision.detect"
    target: str          # dotted module name it imports
    line: int
    local: bool          # inside a function
    optional: bool       # marked "# optional: ..."
    type_only: bool      # under ``if TYPE_CHECKING:``


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _resolve_from(node: ast.ImportFrom, importer: str, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(path: Path) -> list[Import]:
    """Every vinejax import of one source file, resolved to module names."""
    source = path.read_text()
    lines = source.splitlines()
    tree = ast.parse(source, str(path))
    importer = module_name(path)
    is_package = path.name == "__init__.py"
    out: list[Import] = []

    def visit(node: ast.AST, local: bool, type_only: bool) -> None:
        for child in ast.iter_child_nodes(node):
            child_local = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            child_type_only = type_only or (isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = _resolve_from(child, importer, is_package)
                # "from vinejax import polyline" imports the module vinejax.polyline
                targets = [f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base for a in child.names]
            for t in dict.fromkeys(targets):
                if t == "vinejax" or t.startswith("vinejax."):
                    optional = bool(OPTIONAL_MARK.search(lines[child.lineno - 1]))
                    out.append(Import(importer, t, child.lineno, local, optional, type_only))
            visit(child, child_local, child_type_only)

    visit(tree, False, False)
    return out


def unit_of(module: str) -> str:
    """The layer-table unit a module belongs to: ``pkg.cli`` modules are ``*.cli`` apps, a
    top-level module is itself, anything else its top-level package."""
    parts = module.split(".")[1:]  # drop "vinejax"
    if not parts:
        return "vinejax"           # the package's own __init__: the base layer
    if len(parts) >= 2 and parts[-1] == "cli":
        return f"{parts[0]}.cli"   # reported on its own, in the "*.cli" layer
    return parts[0]


def layer_of(unit: str, layers: dict[str, int]) -> int | None:
    if unit == "vinejax":
        return min(layers.values())
    if unit.endswith(".cli") and unit not in layers:
        return layers.get("*.cli")
    return layers.get(unit)


def all_imports() -> list[Import]:
    return [imp for path in sorted(PACKAGE.rglob("*.py")) for imp in imports_of(path)]


def violations(imports: list[Import], layers: dict[str, int], allowed: set[tuple[str, str]]
               ) -> dict[str, list[str]]:
    """Unit → human-readable violations of the layer rule and the function-local rule."""
    lowest, highest = min(layers.values()), max(layers.values())
    found: dict[str, list[str]] = defaultdict(list)
    for imp in imports:
        u, t = unit_of(imp.importer), unit_of(imp.target)
        where = f"{imp.importer}:{imp.line} imports {imp.target}"
        lu, lt = layer_of(u, layers), layer_of(t, layers)
        if lu is None:
            found[u].append(f"{where}: {u} is not in ARCHITECTURE.md's layer table")
            continue
        if lt is None:
            found[u].append(f"{where}: {t} is not in ARCHITECTURE.md's layer table")
            continue
        if imp.local and not imp.optional:
            found[u].append(f"{where} inside a function (allowed only with '# optional: <dependency>')")
        if u == t or lt < lu or (u, t) in allowed:
            continue
        if lt == lu and lu in (lowest, highest):
            continue
        found[u].append(f"{where}: layer {lu} ({u}) -> layer {lt} ({t})"
                        + (" points up" if lt > lu else " is a same-layer import not in the allowed list"))
    return found


def import_cycles(imports: list[Import]) -> list[list[str]]:
    """Strongly connected sets of modules (size > 1, or a module importing itself), by Tarjan's
    algorithm over every runtime import (type-only imports excluded)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for imp in imports:
        if not imp.type_only:
            graph[imp.importer].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return cycles


# ----------------------------------------------------------------------------- the tests

LAYERS = read_layers(DOC.read_text())
ALLOWED = read_allowed(DOC.read_text())
IMPORTS = all_imports()
UNITS = sorted({unit_of(module_name(p)) for p in PACKAGE.rglob("*.py")})


def _expect(unit: str, kind: str, problems: list[str]) -> None:
    if kind in KNOWN_VIOLATIONS.get(unit, set()):
        if not problems:
            pytest.fail(f"{unit} has no {kind} violations now: remove it from KNOWN_VIOLATIONS")
        pytest.xfail(f"known, being fixed elsewhere ({len(problems)}):\n" + "\n".join(problems))
    assert not problems, f"{unit}:\n" + "\n".join(problems)


@pytest.mark.parametrize("unit", UNITS)
def test_imports_point_down(unit):
    _expect(unit, "imports", violations(IMPORTS, LAYERS, ALLOWED).get(unit, []))


@pytest.mark.parametrize("unit", UNITS)
def test_no_import_cycles(unit):
    cycles = [c for c in import_cycles(IMPORTS) if unit in {unit_of(m) for m in c}]
    _expect(unit, "cycles", [" -> ".join(c) for c in cycles])


@pytest.mark.parametrize("unit", UNITS)
def test_no_references_outside_the_repository(unit):
    found = [f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
             for path in sorted(PACKAGE.rglob("*.py")) if unit_of(module_name(path)) == unit
             for n, line in enumerate(path.read_text().splitlines(), 1) if OUTSIDE_WORDS.search(line)]
    _expect(unit, "words", found)


def test_every_unit_is_in_the_table():
    missing = {u for u in UNITS if layer_of(u, LAYERS) is None}
    assert not missing, f"add to ARCHITECTURE.md's layer table: {sorted(missing)}"
    assert set(KNOWN_VIOLATIONS) <= set(UNITS), set(KNOWN_VIOLATIONS) - set(UNITS)
    for a, b in ALLOWED:
        assert layer_of(a, LAYERS) == layer_of(b, LAYERS) is not None, f"allowed {a} → {b}: not one layer"


def test_the_checker_catches_what_it_should(tmp_path):
    # the rule itself, on made-up imports: up, same layer, allowed, local, marked local, a cycle
    layers = {"errors": 0, "features": 0, "vision": 1, "geometry": 1, "kinematics": 1,
              "calibration": 2, "cli": 3, "*.cli": 3}
    allowed = {("geometry", "kinematics")}

    def imp(a, b, local=False, optional=False):
        return Import(a, b, 1, local, optional, False)

    found = violations([
        imp("vinejax.errors", "vinejax.features"),                  # base ↔ base: fine
        imp("vinejax.vision.detect", "vinejax.errors"),             # down: fine
        imp("vinejax.vision.detect", "vinejax.geometry.plan"),      # same layer, not allowed
        imp("vinejax.geometry.plan", "vinejax.kinematics.ik"),      # same layer, allowed
        imp("vinejax.vision.detect", "vinejax.calibration.solve"),  # up
        imp("vinejax.vision.cli", "vinejax.calibration.solve"),     # an app: fine
        imp("vinejax.cli", "vinejax.vision.cli"),                   # app ↔ app: fine
        imp("vinejax.geometry.plan", "vinejax.errors", local=True),                 # local
        imp("vinejax.calibration.solve", "vinejax.vision", local=True, optional=True),
        imp("vinejax.errors", "vinejax.nowhere"),                   # not in the table
    ], layers, allowed)
    assert sorted(found) == ["errors", "geometry", "vision"], found
    assert len(found["vision"]) == 2 and "same-layer" in found["vision"][0] and "points up" in found["vision"][1]
    assert len(found["geometry"]) == 1 and "inside a function" in found["geometry"][0]
    assert "not in" in found["errors"][0]
    cycles = import_cycles([imp("vinejax.a", "vinejax.b"), imp("vinejax.b", "vinejax.c"),
                            imp("vinejax.c", "vinejax.a"), imp("vinejax.c", "vinejax.d"),
                            imp("vinejax.d", "vinejax.d")])
    assert cycles == [["vinejax.d"], ["vinejax.a", "vinejax.b", "vinejax.c"]]
    # the parser sees function-local, relative, marked and "from package import module" imports
    pkg = tmp_path / "vinejax"
    src = pkg / "vision" / "x.py"
    src.parent.mkdir(parents=True)
    src.write_text("from . import y\nimport os\n\n"
                   "def f():\n    from vinejax.geometry import plan  # optional: jax\n"
                   "    import vinejax.errors\n")
    (pkg / "vision" / "y.py").write_text("")
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        got = imports_of(src)
    finally:
        ROOT = saved
    assert [(i.target, i.local, i.optional) for i in got] == [
        ("vinejax.vision.y", False, False), ("vinejax.geometry", True, True), ("vinejax.errors", True, False)]


def test_the_document_parses():
    assert LAYERS["errors"] == 0 and LAYERS["*.cli"] == max(LAYERS.values())
    assert LAYERS["vision"] < LAYERS["drivers"] < LAYERS["control"] < LAYERS["sim"]
