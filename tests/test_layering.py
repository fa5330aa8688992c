"""The layering of README's "Layout": terrains <- models <- server <- console, no import upwards, no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("terrains", "models", "server", "console")


def imported_packages(path: Path) -> set[str]:
    """Top-level names of every import in a module, including imports inside functions."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("layer", LAYERS)
def test_no_import_runs_upwards(layer: str) -> None:
    above = set(LAYERS[LAYERS.index(layer) + 1 :])
    offenders = {
        str(path.relative_to(REPO)): sorted(imported_packages(path) & above)
        for path in sorted((REPO / layer).rglob("*.py"))
        if imported_packages(path) & above
    }
    assert not offenders, f"{layer} imports from layers above it: {offenders}"


def test_the_console_never_imports_models() -> None:
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "console").rglob("*.py") if "models" in imported_packages(p)]
    assert not offenders


def module_imports(path: Path) -> set[str]:
    """Dotted names of the noe modules a module imports (absolute or relative, inside functions too),
    each as the longest name that is a module file of the tree."""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    package = parts[:-1]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = (package[: len(package) - node.level + 1] if node.level else []) + (node.module or "").split(".")
            names.update(".".join([*base, alias.name]) for alias in node.names)
            names.add(".".join(base))
    return {_module_of(name) for name in names} - {None, ".".join(parts)}  # type: ignore[misc]


def _module_of(name: str) -> str | None:
    parts = [p for p in name.split(".") if p]
    for n in range(len(parts), 0, -1):
        if (REPO / Path(*parts[:n])).with_suffix(".py").is_file():
            return ".".join(parts[:n])
    return None


def test_no_two_modules_import_each_other_through_any_chain() -> None:
    """A cycle (even through imports inside functions) means two modules are one concept, or a
    third is missing; package ``__init__`` re-exports are left out, as they only gather names."""
    graph = {".".join(p.relative_to(REPO).with_suffix("").parts): module_imports(p)
             for layer in LAYERS for p in sorted((REPO / layer).rglob("*.py")) if p.name != "__init__.py"}
    cycles = []
    for start in graph:
        seen, stack = {start}, [(start, [start])]
        while stack:
            node, trail = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    cycles.append(" -> ".join([*trail, start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, [*trail, nxt]))
    assert not cycles, f"import cycles: {sorted(set(cycles))[:5]}"
