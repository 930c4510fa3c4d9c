"""The layout of `stages/` is its architecture (README, "Architecture"): every import, at module
level or inside a function, runs down the layers common < learners < method < baselines < domains,
never up, and no domain imports another (the shared `base` and the gymnasium glue `envs` aside)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

STAGES = Path(__file__).resolve().parents[2] / "stages"
LAYERS = ["common", "learners", "method", "baselines", "domains"]
SHARED_DOMAIN_MODULES = {"base", "envs", "__init__"}  # stages/domains/*.py every domain may import


def part_of(module: str) -> tuple[str, str | None]:
    """(layer, domain) of a dotted module name below `stages`: domain is the folder or module of
    stages.domains it belongs to (None for the shared ones and outside stages.domains)."""
    parts = module.split(".")[1:]
    layer = parts[0] if parts and parts[0] in LAYERS else "root"
    domain = (
        parts[1] if layer == "domains" and len(parts) > 1 and parts[1] not in SHARED_DOMAIN_MODULES else None
    )
    return layer, domain


def imports_of(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.startswith("stages")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("stages"):
            found += [
                f"{node.module}.{a.name}" if node.module in ("stages", "stages.domains") else node.module
                for a in node.names
            ]
    return found


def module_of(path: Path) -> str:
    return ".".join(("stages", *path.relative_to(STAGES).with_suffix("").parts))


MODULES = sorted(STAGES.rglob("*.py"))


def test_every_module_is_in_a_layer():
    loose = [m for m in map(module_of, MODULES) if part_of(m)[0] == "root" and m != "stages.__init__"]
    assert loose == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(STAGES)))
def test_imports_run_down_the_layers_and_no_domain_imports_another(path):
    me = module_of(path)
    layer, domain = part_of(me)
    registry = me == "stages.domains.__init__"  # the registry imports every domain
    up, across = [], []
    for other in imports_of(path):
        o_layer, o_domain = part_of(other)
        if o_layer == "root":
            continue  # stages.__version__
        if LAYERS.index(o_layer) > LAYERS.index(layer):
            up.append(other)
        if domain is not None and o_domain is not None and o_domain != domain and not registry:
            across.append(other)
    assert up == [], f"{me} imports from a layer above it"
    assert across == [], f"{me} imports another domain"
