"""The scripted demonstrator is built in layers: each module imports only from the layers below
it, and none needs a function-level import to do so (that is how a cycle hides)."""

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = "vivla.sim.scripted"
SRC = Path(__file__).resolve().parents[3] / "src" / Path(*PACKAGE.split("."))
# Lowest first. A module may import from the layers before its own; the modules of one
# layer (the primitives) stand side by side and import none of each other.
LAYERS = [
    ["scene"],
    ["phases"],
    ["geometry"],
    ["grasps"],
    ["primitives.pick_place", "primitives.drag", "primitives.articulation", "primitives.insert"],
    ["planner"],
    ["controller"],
    ["run"],
]
LAYER = {m: i for i, layer in enumerate(LAYERS) for m in layer}


def module_names() -> dict[str, Path]:
    """Dotted name below the package (``primitives.drag``; a package: ``primitives``, the
    top package: "") -> file."""
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = module_names()


def _absolute(node: ast.ImportFrom, name: str) -> str:
    if not node.level:
        return node.module or ""
    package = f"{PACKAGE}.{name}".rstrip(".")
    if not MODULES[name].name == "__init__.py":
        package = package.rpartition(".")[0]
    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
    return ".".join(parts + ([node.module] if node.module else []))


def scripted_imports(tree: ast.AST, name: str) -> set[str]:
    """The modules of the package that a module's code imports, anywhere in it (the package
    itself is ``""``)."""
    def below(dotted: str) -> str | None:
        if dotted == PACKAGE or dotted.startswith(PACKAGE + "."):
            return dotted[len(PACKAGE) + 1:]
        return None

    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {below(a.name) for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, name)
            # ``from pkg import scene`` imports the module scene; ``from pkg.scene import Scene``
            # the module pkg.scene
            modules = {below(f"{base}.{a.name}") for a in node.names} & set(MODULES)
            found |= modules or {below(base)}
    return found - {None}


def test_every_module_is_in_one_layer():
    modules = {m for m, p in MODULES.items() if p.name != "__init__.py"}
    assert sorted(modules) == sorted(LAYER)
    assert len(LAYER) == sum(len(layer) for layer in LAYERS)


@pytest.mark.parametrize("name", [m for layer in LAYERS for m in layer])
def test_a_module_imports_only_lower_layers(name):
    imported = scripted_imports(ast.parse(MODULES[name].read_text()), name)
    higher = sorted(m for m in imported if LAYER.get(m, len(LAYERS)) >= LAYER[name])
    assert not higher, f"{PACKAGE}.{name} imports {higher}, not below it"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_function_level_import_of_vivla(name):
    tree = ast.parse(MODULES[name].read_text())
    nested = []
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    nested += [a.name for a in node.names if a.name.split(".")[0] == "vivla"]
                elif isinstance(node, ast.ImportFrom) and (
                        node.level or (node.module or "").split(".")[0] == "vivla"):
                    nested.append("." * node.level + (node.module or ""))
    assert not nested, f"{PACKAGE}.{name or '__init__'} imports {nested} inside a function"


def test_the_checks_see_the_imports():
    """The import walk finds a lower layer's module and flags a higher one (no false pass)."""
    tree = ast.parse("from vivla.sim.scripted.planner import plan_goal\n"
                     "from vivla.sim.scripted import scene\n"
                     "from vivla.sim.scripted.primitives import drag\n")
    assert scripted_imports(tree, "grasps") == {"planner", "scene", "primitives.drag"}
    assert scripted_imports(ast.parse("from .geometry import footprint"), "grasps") == {"geometry"}


def test_the_package_exports_the_callers_api():
    scripted = importlib.import_module(PACKAGE)
    for name in scripted.__all__:
        assert getattr(scripted, name) is not None, name
    assert scripted.run_demo.__module__ == f"{PACKAGE}.run"
    assert scripted.ScriptedDemonstrator.__module__ == f"{PACKAGE}.controller"
