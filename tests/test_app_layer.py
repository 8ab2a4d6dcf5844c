"""The application layer (app/) stands on top: nothing imports it, and the console scripts are its
commands (the rest of the layering, argparse and the simulator included, is tests/test_layering.py)."""
from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "acquire", "calibrate", "lut", "viewer", "app")


def _imports(path: Path) -> set[str]:
    """Every module an import statement of ``path`` names (at module top, in functions, under TYPE_CHECKING)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return names


def _modules(*packages):
    for pkg in packages:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            yield p.relative_to(ROOT).as_posix(), _imports(p)


def test_nothing_imports_app():
    bad = [f for f, names in _modules("core", "acquire", "calibrate", "lut", "viewer")
           if any(n == "app" or n.startswith("app.") for n in names)]
    assert bad == []


def test_console_scripts_are_the_app_commands():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    assert scripts == {"acquire": "app.acquire_cli:main", "calibrate": "app.calibrate_cli:main",
                       "lut": "app.lut_cli:main", "viewer": "app.viewer_cli:main"}
