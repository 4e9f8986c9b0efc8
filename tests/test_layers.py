"""The package's layers: views and pathways, the wrapper, the env presets and the SB3 agent beside
them, the experiment harness over both, and the command line on top. No module imports from a layer
above its own, nor from the sibling beside it, also inside a function."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "opcost_gym"
LAYERS = {"views": 0, "pathways": 1, "wrappers": 2, "envs": 3, "sb3": 3, "experiment": 4, "cli": 5}
MODULES = sorted(path for path in PACKAGE.rglob("*.py") if path != PACKAGE / "__init__.py")


def layer_of(module: str) -> str:
    return module.split(".")[1]


def imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("opcost_gym."):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names if alias.name.startswith("opcost_gym."))
    return names


@pytest.mark.parametrize("path", MODULES, ids=[str(path.relative_to(PACKAGE)) for path in MODULES])
def test_no_module_imports_from_a_layer_above_or_beside_its_own(path):
    own = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
    for module in imported(path):
        other = layer_of(module)
        assert LAYERS[other] < LAYERS[own] or other == own, f"{path.name} imports {module}"


def test_every_module_is_in_a_layer():
    assert {path.relative_to(PACKAGE).parts[0].removesuffix(".py") for path in MODULES} == set(LAYERS)
