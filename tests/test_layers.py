"""The layers import one way: `cli` on top; `service` and `worker` beside each other, never
importing one another; the shared core `doppel` under both; `api_schemas` at the bottom.

Every import statement is read from the source (top level and inside functions alike), so
an import hidden in a function body breaks the rule as much as one at the top."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("api_schemas", "doppel", "service", "worker", "cli")
# package -> the project's packages it must never import
FORBIDDEN = {
    "api_schemas": {"doppel", "service", "worker", "cli"},
    "doppel": {"service", "worker", "cli"},
    "service": {"worker", "cli"},
    "worker": {"service", "cli"},
    "cli": set(),
}


def imported_packages(path: Path) -> dict[str, int]:
    """Top-level project packages imported by the module at `path`: name -> first line."""
    tree = ast.parse(path.read_text(), str(path))
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in PACKAGES:
                found.setdefault(top, node.lineno)
    return found


def violations() -> list[str]:
    bad = []
    for pkg, forbidden in FORBIDDEN.items():
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for top, line in imported_packages(path).items():
                if top in forbidden:
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    return bad


def test_layers_import_one_way():
    assert violations() == []


def test_the_check_sees_imports_inside_functions(tmp_path):
    mod = tmp_path / "m.py"
    mod.write_text("def f():\n    from worker.pipeline import PIPELINES\n    import service.app\n")
    assert imported_packages(mod) == {"worker": 2, "service": 3}
