"""The boundaries of the brief: what flies cannot see truth."""

from __future__ import annotations

import ast
import sys
import tomllib
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "ilp"


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_onboard_never_imports_sim_or_ground() -> None:
    files = list((SRC / "onboard").rglob("*.py"))
    assert files
    for path in files:
        for name in _imports(path):
            assert not name.startswith(("ilp.sim", "ilp.ground", "ilp.hardware", "ilp.cli")), (
                f"{path.relative_to(SRC)} imports {name}"
            )


def test_ground_never_imports_onboard() -> None:
    # Ground and onboard share only domain modules.
    files = list((SRC / "ground").rglob("*.py"))
    assert files
    for path in files:
        for name in _imports(path):
            assert not name.startswith("ilp.onboard"), f"{path.relative_to(SRC)} imports {name}"


#: The deployments (docs/architecture.md); every other module of the package is a domain one.
DEPLOYMENTS = ("onboard", "sim", "ground", "hardware", "cli")
#: Top-level modules that are neither: the package's root and the set-up's cache filler.
TOOLS = ("__init__", "warmup")


def _domain_contract() -> list[str]:
    """The domain modules as the import-linter contract lists them (pyproject.toml)."""
    doc = tomllib.loads((SRC.parents[1] / "pyproject.toml").read_text(encoding="utf-8"))
    (contract,) = [
        c
        for c in doc["tool"]["importlinter"]["contracts"]
        if c["name"].startswith("Domain modules stay pure")
    ]
    return [m.removeprefix("ilp.") for m in contract["source_modules"]]


def test_the_contract_lists_every_domain_module() -> None:
    # The test below and import-linter check the same list, and it cannot fall behind.
    found = {p.stem for p in SRC.glob("*.py")} | {p.parent.name for p in SRC.glob("*/__init__.py")}
    assert sorted(found - {*DEPLOYMENTS, *TOOLS}) == sorted(_domain_contract())


def test_domain_modules_stay_pure() -> None:
    for mod in _domain_contract():
        package = SRC / mod
        files = sorted(package.rglob("*.py")) if package.is_dir() else [SRC / f"{mod}.py"]
        for path in files:
            for name in _imports(path):
                assert not name.startswith(tuple(f"ilp.{d}" for d in DEPLOYMENTS)), (
                    f"{path.relative_to(SRC)} imports {name}"
                )


def test_messages_import_only_pydantic_numpy_and_domain_modules() -> None:
    # The protocol is read by every deployment: it must stay light and pure.
    allowed = {"pydantic", "pydantic_core", "numpy", "ilp"}
    domain = ("ilp.errors", "ilp.messages", "ilp.orbit")
    files = sorted((SRC / "messages").rglob("*.py"))
    assert files
    for path in files:
        for name in _imports(path):
            top = name.split(".")[0]
            assert top in sys.stdlib_module_names or top in allowed, (
                f"{path.relative_to(SRC)} imports {name}"
            )
            if top == "ilp":
                assert name.startswith(domain), f"{path.relative_to(SRC)} imports {name}"


def test_every_module_declares_its_public_api() -> None:
    for path in SRC.rglob("*.py"):
        if path.name == "__main__.py":
            continue
        assert "__all__" in path.read_text(encoding="utf-8"), (
            f"{path.relative_to(SRC)} has no __all__"
        )
