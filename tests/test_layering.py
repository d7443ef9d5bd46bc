"""The import layering scenarios <- envs <- sparsead <- eval: a package imports only from its own layer
and those below it, late imports inside functions included."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("scenarios", "envs", "sparsead", "eval")  # lowest first


def backward_imports(root: Path) -> set[tuple[str, str]]:
    """(file relative to root, module) for every import of a higher layer, at any depth in the file."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    found = set()
    for layer in LAYERS:
        for path in sorted((root / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    modules = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    modules = [node.module]
                else:
                    continue
                for module in modules:
                    top = module.split(".")[0]
                    if rank.get(top, -1) > rank[layer]:
                        found.add((path.relative_to(root).as_posix(), module))
    return found


def test_no_package_imports_a_layer_above_it():
    assert backward_imports(ROOT) == set()  # none left: SparseAD's training is handed eval's L2 by the CLI


def test_a_reversed_import_is_found_even_inside_a_function(tmp_path):
    for layer in LAYERS:
        (tmp_path / layer).mkdir()
    (tmp_path / "envs" / "ok.py").write_text("import numpy\nfrom scenarios.spec import ScenarioSpec\n")
    (tmp_path / "envs" / "bad.py").write_text("def f():\n    from sparsead.model import SparseAD\n    return SparseAD\n")
    (tmp_path / "scenarios" / "bad.py").write_text("import eval.runner\n")
    assert backward_imports(tmp_path) == {("envs/bad.py", "sparsead.model"), ("scenarios/bad.py", "eval.runner")}
