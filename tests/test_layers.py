"""The import graph runs one way: no cycle, and no module imports a higher layer (docs/ARCHITECTURE.md).

Every ``import``/``from ... import`` in ``manipred/`` counts, wherever it is: at the top, inside a function (a
lazy import is how a cycle hides), under ``TYPE_CHECKING``. So does a module named by a string: an argument
of ``import_module(...)`` or of the CLI's ``_lazy(...)``, or a string in a module-level UPPER_CASE table
(``components.MODULES``, ``importers.KINDS``, ``commands.COMMANDS``). Within a layer, modules of different *groups*
(models and baselines) do not import each other either: both build on the task base below them.

Broken on purpose once, each way: (1) today's knot back, ``SequenceDataModule.prepare_data`` importing
``manipred.lightning_cli`` inside the function: "manipred.data.datamodule (features) imports
manipred.lightning_cli (commands) at line 141", and the cycle test named the pair; (2) ``baselines/module.py``
importing from ``manipred.models.module``: "... (models/manipred.baselines) imports manipred.models.module
(models/manipred.models) at line 21: sibling groups"; (3) a new ``manipred/foo.py``: "not in the layer map:
['manipred.foo']"; (4) ``errors.py`` importing ``manipred.io`` in a function (``io`` imports ``errors``):
"import cycles: [['manipred.errors', 'manipred.io']]".
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.conftest import REPO

PKG = REPO / "manipred"

# The layer map, lowest first: (layer, groups); a group is a tuple of module prefixes (a prefix names a module
# or a package with everything in it; the longest matching prefix decides). A module may import its own group
# and anything in a lower layer, nothing else. ``manipred`` itself (``__version__``) is the base package.
LAYERS: list[tuple[str, list[tuple[str, ...]]]] = [
    ("base", [("manipred", "manipred.errors", "manipred.io", "manipred.contract", "manipred.registry",
               "manipred.plugins", "manipred.loggers", "manipred.strategies")]),
    ("data", [("manipred.data", "manipred.synth", "manipred.importers")]),
    ("features", [("manipred.tracking", "manipred.backbones", "manipred.features", "manipred.data.datamodule")]),
    ("task", [("manipred.task",)]),
    ("models", [("manipred.models",), ("manipred.baselines",)]),
    ("decision", [("manipred.decision",)]),
    ("evaluation", [("manipred.evaluation", "manipred.results")]),
    ("online", [("manipred.online",)]),
    ("commands", [("manipred.lightning_cli", "manipred.inner_cv", "manipred.crossval", "manipred.pipeline",
                   "manipred.sweep", "manipred.commands", "manipred.parsing", "manipred.typed_config", "manipred.cli",
                   "manipred.components",
                   "manipred.humanstudy", "manipred.annotate", "manipred.webpage", "manipred.tracking.export_boxes")]),
]

# Edges left out of both checks on purpose, each with its reason: (importer prefix, imported prefix).
ALLOWED = {
    ("manipred.registry", "manipred.components"):
        "the registry loads the list of registering modules by name on first use (components names every layer)",
}


def allowed(importer: str, imported: str) -> bool:
    return any((importer == a or importer.startswith(a + ".")) and (imported == b or imported.startswith(b + "."))
               for a, b in ALLOWED)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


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
                if alias.name.split(".")[0] == "manipred":
                    add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "manipred":
                continue
            for alias in node.names:
                full = f"{mod}.{alias.name}"
                add(full if full in modules else mod, node.lineno)
    return out


def layer_of(name: str) -> tuple[int, int, str]:
    """(layer index, group index, 'layer/group prefix') of a module: the longest prefix in the map."""
    best = None
    for li, (layer, groups) in enumerate(LAYERS):
        for gi, group in enumerate(groups):
            for prefix in group:
                hit = name == prefix if prefix == "manipred" else (name == prefix or name.startswith(prefix + "."))
                if hit and (best is None or len(prefix) > len(best[2])):
                    best = (li, gi, prefix)
    if best is None:
        raise KeyError(name)
    return best


def graph() -> dict[str, set[tuple[str, int]]]:
    modules = all_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def test_every_module_is_in_the_layer_map():
    missing = []
    for name in all_modules():
        try:
            layer_of(name)
        except KeyError:
            missing.append(name)
    assert not missing, f"not in the layer map (add them to LAYERS here and to docs/ARCHITECTURE.md): {missing}"


def test_no_upward_or_sideways_import():
    bad = []
    for name, edges in graph().items():
        li, gi, _ = layer_of(name)
        for target, line in sorted(edges):
            lj, gj, _ = layer_of(target)
            if allowed(name, target):
                continue
            if lj > li:
                bad.append(f"{name} ({LAYERS[li][0]}) imports {target} ({LAYERS[lj][0]}) at line {line}")
            elif lj == li and gj != gi:
                bad.append(f"{name} ({LAYERS[li][0]}/{LAYERS[li][1][gi][0]}) imports {target} "
                           f"({LAYERS[lj][0]}/{LAYERS[lj][1][gj][0]}) at line {line}: sibling groups")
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
    assert [s.strip() for s in m.group(1).split("→")] == [name for name, _ in LAYERS]


@pytest.mark.parametrize("src, expect", [
    ("def f():\n    from manipred.lightning_cli import run_lightning\n", "manipred.lightning_cli"),
    ("import importlib\nimportlib.import_module('manipred.online.export')\n", "manipred.online.export"),
    ("from ..online import export\n", "manipred.online.export"),
    ("COMMANDS = {'export': _lazy('manipred.online.cli', 'export')}\n", "manipred.online.cli"),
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
