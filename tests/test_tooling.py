"""The checks that keep the house in order run with the suite: the type checker on core/, doctests
collected by pytest itself from every package, the slow marker."""
from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "acquire", "calibrate", "lut", "viewer", "app")
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_core_type_checks():
    pytest.importorskip("mypy")
    done = subprocess.run([sys.executable, "-m", "mypy", "core"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Success" in done.stdout


def test_doctests_are_collected_from_every_package():
    ini = CONFIG["tool"]["pytest"]["ini_options"]
    assert "--doctest-modules" in ini["addopts"].split()
    assert set(PACKAGES) <= set(ini["testpaths"])
    for pkg in PACKAGES:
        assert (ROOT / pkg / "__init__.py").is_file(), pkg


def test_pytest_collects_the_examples_of_every_module_that_has_them():
    # the configuration alone could be right and still collect nothing (a module pytest cannot import is
    # skipped by --doctest-modules with an error only in its own run): ask pytest what it collects
    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                           "--doctest-modules", *PACKAGES], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    collected = {line.split("::")[0] for line in done.stdout.splitlines() if "::" in line}
    with_examples = {str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                     if ">>> " in p.read_text()}
    assert len(with_examples) >= 15
    assert with_examples <= collected, sorted(with_examples - collected)


def test_docstring_examples_exist_in_the_core():
    # the examples pytest collects are there to be run: core carries its own
    examples = sum(p.read_text().count(">>> ") for p in (ROOT / "core").glob("*.py"))
    assert examples >= 3


def test_slow_marker_is_registered_and_used():
    ini = CONFIG["tool"]["pytest"]["ini_options"]
    assert any(m.startswith("slow:") for m in ini["markers"])
    used = [p for p in (ROOT / "tests").rglob("test_*.py") if "pytest.mark.slow" in p.read_text()]
    assert used
