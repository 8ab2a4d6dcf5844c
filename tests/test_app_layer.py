"""The application layer (app/) stands on top: the commands' argparse lives only there, nothing
imports app, and of acquire, lut and viewer only the simulator itself imports the simulator."""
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


def test_argparse_only_in_the_commands():
    bad = [f for f, names in _modules("core", "acquire", "calibrate", "lut", "viewer")
           if "argparse" in names and f != "core/cliargs.py"]
    assert bad == []


def test_nothing_imports_app():
    bad = [f for f, names in _modules("core", "acquire", "calibrate", "lut", "viewer")
           if any(n == "app" or n.startswith("app.") for n in names)]
    assert bad == []


def test_the_simulator_is_imported_by_app_not_by_acquire_lut_viewer():
    bad = [f for f, names in _modules("core", "acquire", "lut", "viewer")
           if not f.startswith("acquire/sim/") and any(n.startswith("acquire.sim") for n in names)]
    assert bad == []


def test_curvature_does_not_import_mesh():
    assert not any(n.startswith("lut.mesh") for n in _imports(ROOT / "lut" / "curvature.py"))


def test_console_scripts_are_the_app_commands():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    assert scripts == {"acquire": "app.acquire_cli:main", "calibrate": "app.calibrate_cli:main",
                       "lut": "app.lut_cli:main", "viewer": "app.viewer_cli:main"}
