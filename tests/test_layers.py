"""The subpackages are layers (jaxgran/__init__.py): a module imports only its own subpackage
and the layers before it, never one after it, never a peer. Every import counts, the ones
inside functions too (they are how cycles hide)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parent.parent / "jaxgran"
#: each layer and the layers it may import
ALLOWED = {
    "process": set(),
    "core": {"process"},
    "engine": {"process", "core"},
    "analysis": {"process", "core"},
    "io": {"process", "core", "analysis"},
    "packing": {"process", "core", "engine", "analysis", "io"},
    "report": {"process", "core", "analysis", "io"},
    "study": {"process", "core", "engine", "analysis", "io", "packing", "report"},
    "cli": {"process", "core", "engine", "analysis", "io", "packing", "report", "study"},
}
#: edges that break the rule today, each to be removed (not added to)
KNOWN: set = set()


def layer_of(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    return parts[0] if len(parts) > 1 else path.stem


def imported_layers(path: Path):
    """The jaxgran layers a module imports (relative imports, at any depth)."""
    tree = ast.parse(path.read_text())
    here = path.relative_to(PACKAGE).parts[:-1]  # the module's package, under jaxgran
    if path.name == "__init__.py":
        here = path.relative_to(PACKAGE).parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(here[: len(here) - (node.level - 1)]) if node.level > 1 else list(here)
            target = base + (node.module.split(".") if node.module else [])
            if target:
                yield target[0], node.lineno
            else:  # `from .. import analysis`: the names are the layers
                for alias in node.names:
                    yield alias.name, node.lineno
        elif isinstance(node, ast.Import | ast.ImportFrom) and not getattr(node, "level", 0):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [
                node.module or ""]
            for name in names:
                if name.startswith("jaxgran."):
                    yield name.split(".")[1], node.lineno


MODULES = sorted(p for p in PACKAGE.rglob("*.py")
                 if layer_of(p) in ALLOWED and p.name != "_compat.py")


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_a_module_imports_only_earlier_layers(path):
    layer = layer_of(path)
    rel = str(path.relative_to(PACKAGE))
    for target, line in imported_layers(path):
        if target == layer or target not in ALLOWED:
            continue  # its own subpackage, or a name that is not a layer
        if (rel, target) in KNOWN:
            continue
        assert target in ALLOWED[layer], f"{rel}:{line} ({layer}) imports {target}"


def test_the_known_exceptions_still_exist():
    """A debt that was paid is removed from KNOWN, so it cannot come back unnoticed."""
    for rel, target in KNOWN:
        assert target in {t for t, _ in imported_layers(PACKAGE / rel)}, (rel, target)


def test_every_module_is_in_a_layer():
    top = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__", "_compat"}
    assert top == {"cli"}, f"modules outside the subpackages: {sorted(top - {'cli'})}"


def test_old_flat_names_are_the_new_modules():
    import importlib

    from jaxgran import _compat

    for old, new in _compat.ALIASES.items():
        assert importlib.import_module(f"jaxgran.{old}") is importlib.import_module(
            f"jaxgran.{new}"), old
