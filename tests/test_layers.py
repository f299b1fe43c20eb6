"""The import graph runs one way: no cycle, and no package imports a higher one (docs/ARCHITECTURE.md).

One rule: ``manipred``'s top-level packages are layers, lowest first (``LAYERS``); a module imports only its
own layer and those below. ``benchmarks/`` sits above every layer and ``tests/`` above that; no cycle anywhere.
Every ``import``/``from ... import`` counts, wherever it is: at the top, inside a function (a lazy import is how
a cycle hides), under ``TYPE_CHECKING``. So does a module named by a string: an argument of
``import_module(...)`` or of the CLI's ``_lazy(...)``, or a string in a module-level UPPER_CASE table
(``importers.KINDS``, ``commands.COMMANDS``).

Broken on purpose once, each way: (1) ``SequenceDataModule.prepare_data`` importing
``manipred.training.lightning_cli`` inside the function: "manipred.features.datamodule (features) imports
manipred.training.lightning_cli (training)", and the cycle test named the pair; (2) a new top-level
``manipred/foo.py``: "not a layer: ['manipred.foo']"; (3) ``core/errors.py`` importing ``manipred.core.io`` in a
function (``io`` imports ``errors``): "import cycles: [['manipred.core.errors', 'manipred.core.io']]".
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.conftest import REPO

PKG = REPO / "manipred"

# The layers, lowest first: manipred's top-level packages. ``manipred`` itself (``__version__``) is below all.
LAYERS = ["core", "data", "features", "models", "decision", "evaluation", "training", "apps"]
ABOVE = ["tests", "benchmarks"]  # the tree's other Python, above every layer, in this order (benchmarks use test helpers)

# Edges left out on purpose, with the reason: (importer prefix, imported prefix).
ALLOWED = {
    ("manipred.core.components", "manipred"):
        "the list of built-in components, by module name: the registry imports each on first use",
}


def allowed(importer: str, imported: str) -> bool:
    return any((importer == a or importer.startswith(a + ".")) and (imported == b or imported.startswith(b + "."))
               for a, b in ALLOWED)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_modules() -> dict[str, Path]:
    """Every Python module of the tree: the package, benchmarks/ and tests/."""
    files = [*PKG.rglob("*.py"), *(REPO / "benchmarks").glob("*.py"), *(REPO / "tests").rglob("*.py")]
    return {module_name(p): p for p in sorted(files)}


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[tuple[str, int]]:
    """(imported manipred module, line) for every import in the file, lazy or not, and every string constant
    that names a module (or a module's attribute) of the package."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    out: set[tuple[str, int]] = set()

    def add(target: str, line: int) -> None:
        while target and target not in modules:  # `from a.b import c` where c is not a module: a.b
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add((target, line))

    tree = ast.parse(path.read_text(), str(path))
    named: list[ast.AST] = []  # expressions whose strings name modules to import
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            fn = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if fn in ("import_module", "_lazy"):
                named += node.args[:1]
    for node in tree.body:  # module-level tables of modules imported by name (UPPER_CASE = tuple/list/dict)
        if isinstance(node, ast.Assign) and all(isinstance(t, ast.Name) and t.id.isupper() for t in node.targets):
            named.append(node.value)
    for expr in named:
        for c in ast.walk(expr):
            if isinstance(c, ast.Constant) and isinstance(c.value, str) and re.fullmatch(r"manipred(\.\w+)+", c.value):
                add(c.value, c.lineno)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in ("manipred", *ABOVE):
                    add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] not in ("manipred", *ABOVE):
                continue
            for alias in node.names:
                full = f"{mod}.{alias.name}"
                add(full if full in modules else mod, node.lineno)
    return out


def layer_of(name: str) -> int:
    """The layer index of a module (``manipred`` itself: -1)."""
    parts = name.split(".")
    if parts[0] in ABOVE:
        return len(LAYERS) + ABOVE.index(parts[0])
    if name == "manipred":
        return -1
    if parts[1] not in LAYERS:
        raise KeyError(name)
    return LAYERS.index(parts[1])


def _name_of(i: int) -> str:
    return "manipred" if i < 0 else (LAYERS + ABOVE)[i]


def graph() -> dict[str, set[tuple[str, int]]]:
    modules = all_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def test_every_module_is_in_a_layer():
    missing = []
    for name in all_modules():
        try:
            layer_of(name)
        except KeyError:
            missing.append(name)
    assert not missing, f"not a layer (put them in one of {LAYERS}, see docs/ARCHITECTURE.md): {missing}"
    top = sorted(p.name for p in PKG.iterdir() if p.name != "__pycache__")
    assert len(top) <= 9 and set(top) == {"__init__.py", *LAYERS}, top


def test_no_upward_import():
    bad = []
    for name, edges in graph().items():
        li = layer_of(name)
        for target, line in sorted(edges):
            lj = layer_of(target)
            if lj > li and not allowed(name, target):
                bad.append(f"{name} ({_name_of(li)}) imports {target} ({_name_of(lj)}) at line {line}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_import_cycle():
    g = {name: {t for t, _ in edges if not allowed(name, t)} for name, edges in graph().items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_architecture_doc_lists_the_same_layers():
    """docs/ARCHITECTURE.md draws this map: its layer line names the same layers in the same order."""
    text = (REPO / "docs" / "ARCHITECTURE.md").read_text()
    m = re.search(r"^layers \(lowest first\): (.+)$", text, re.M)
    assert m, "docs/ARCHITECTURE.md has no 'layers (lowest first): ...' line"
    assert [s.strip() for s in m.group(1).split("→")] == LAYERS


@pytest.mark.parametrize("src, expect", [
    ("def f():\n    from manipred.training.lightning_cli import run_lightning\n", "manipred.training.lightning_cli"),
    ("import importlib\nimportlib.import_module('manipred.apps.online.export')\n", "manipred.apps.online.export"),
    ("from ..models import heads\n", "manipred.models.heads"),
    ("COMMANDS = {'export': _lazy('manipred.apps.online.cli', 'export')}\n", "manipred.apps.online.cli"),
    ("MODULES = ('manipred.models.heads',)\n", "manipred.models.heads"),
])
def test_the_walk_sees_lazy_relative_and_named_imports(src, expect, tmp_path):
    """The walker itself: a lazy import, a name given to import_module, a relative import and a class path."""
    path = PKG / "data" / "_probe.py"  # never written: parsed from tmp_path with this module's name
    probe = tmp_path / "_probe.py"
    probe.write_text(src)
    modules = {**all_modules(), "manipred.data._probe": path}
    got = {t for t, _ in imports_of("manipred.data._probe", probe, modules)}
    assert expect in got
