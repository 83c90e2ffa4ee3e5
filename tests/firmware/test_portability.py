"""The firmware must run on the Pi's own Python (3.9 on Raspberry Pi OS Bullseye)
and must not need anything beyond the standard library at import time."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero"
SOURCES = sorted((FIRMWARE / "tiltfw").glob("*.py"))
STDLIB = set(sys.stdlib_module_names)
LAZY_HARDWARE = {"pigpio", "smbus2"}  # imported inside functions only


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_parses_as_python_3_9(path: Path) -> None:
    ast.parse(path.read_text(encoding="utf-8"), filename=str(path), feature_version=(3, 9))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_top_level_imports_are_stdlib_or_tiltfw(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:  # module level only: lazy imports live inside functions
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        for name in names:
            top = name.split(".")[0]
            assert top in STDLIB or top == "tiltfw", f"{path.name} imports {name} at module level"
            assert top not in LAZY_HARDWARE


def test_runs_with_an_isolated_interpreter() -> None:
    # -I: no site-packages, no user paths, no cwd on sys.path: only the standard
    # library and the firmware directory (added explicitly) are importable.
    code = "import sys; sys.path.insert(0, '.'); import tiltfw.__main__, tiltfw.server; print('ok')"
    out = subprocess.run(
        [sys.executable, "-I", "-c", code], cwd=FIRMWARE, capture_output=True, text=True, timeout=30
    )
    assert out.stdout.strip() == "ok", out.stderr
