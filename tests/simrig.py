"""Helpers to write small simulated-rig configs for tests and benchmarks."""

from __future__ import annotations

import re
import shutil
from collections.abc import Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "sim.toml"


def sim_config(
    dest: Path,
    width: int = 320,
    height: int = 180,
    sections: Mapping[str, Mapping[str, object]] | None = None,
) -> Path:
    """examples/sim.toml at another frame size, with keys of the given sections
    overridden (or added), written with the example catalog into `dest`."""
    text = EXAMPLE.read_text()
    text = re.sub(r"(?m)^width = \d+", f"width = {width}", text)
    text = re.sub(r"(?m)^height = \d+", f"height = {height}", text)
    for section, values in (sections or {}).items():
        for key, value in values.items():
            v = str(value).lower() if isinstance(value, bool) else repr(value).replace("'", '"')
            text, n = re.subn(rf"(?m)^{key} = [^\n#]*", f"{key} = {v} ", text)
            if n == 0:
                text = text.replace(f"[{section}]\n", f"[{section}]\n{key} = {v}\n")
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "examples" / "dishes.toml", dest / "dishes.toml")
    path = dest / "rig.toml"
    path.write_text(text)
    return path


def small_config(tmp: Path, width: int = 320, height: int = 180, **sim: object) -> Path:
    """sim_config with [sim] keys as keyword arguments."""
    return sim_config(tmp, width, height, {"sim": sim})
