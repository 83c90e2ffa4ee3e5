"""Helpers to write small simulated-rig configs for tests."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "sim.toml"


def small_config(tmp: Path, width: int = 320, height: int = 180, **sim: object) -> Path:
    """examples/sim.toml at a small frame size, with [sim] keys overridden."""
    text = EXAMPLE.read_text()
    text = re.sub(r"(?m)^width = \d+", f"width = {width}", text)
    text = re.sub(r"(?m)^height = \d+", f"height = {height}", text)
    for key, value in sim.items():
        v = str(value).lower() if isinstance(value, bool) else repr(value).replace("'", '"')
        text, n = re.subn(rf"(?m)^{key} = [^\n#]*", f"{key} = {v} ", text)
        if n == 0:
            text = text.replace("[sim]\n", f"[sim]\n{key} = {v}\n")
    shutil.copy(ROOT / "examples" / "dishes.toml", tmp / "dishes.toml")
    path = tmp / "rig.toml"
    path.write_text(text)
    return path
