"""docs/hardware-setup.md against the code: every `rig` command line in it names
a command and options that exist, and every section rig doctor points to exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click

from rig.cli import main
from rig.doctor_advice import GUIDE, SECTIONS

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / GUIDE


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to -."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def rig_lines(text: str) -> list[str]:
    """Command lines in fenced code blocks that run rig."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            continue
        cmd = line.split("#", 1)[0].strip()
        cmd = cmd.replace('sudo "$(command -v rig)"', "rig")
        if fenced and cmd.startswith("rig "):
            out.append(cmd)
    return out


def test_every_section_doctor_points_to_exists() -> None:
    anchors = {slug(m) for m in re.findall(r"(?m)^## (.+)$", DOC.read_text())}
    for kind, anchor in SECTIONS.items():
        assert anchor in anchors, (kind, anchor, sorted(anchors))


def test_every_command_line_in_the_guide_parses() -> None:
    lines = rig_lines(DOC.read_text())
    assert len(lines) >= 25
    ctx = click.Context(main)
    for line in lines:
        words = shlex.split(line)[1:]
        cmd: click.Command = main
        while isinstance(cmd, click.Group) and words and not words[0].startswith("-"):
            sub = cmd.get_command(ctx, words[0])
            assert sub is not None, f"{line}: no command {words[0]!r}"
            cmd, words = sub, words[1:]
        assert not isinstance(cmd, click.Group), f"{line}: names a group, not a command"
        known = {o for p in cmd.params for o in getattr(p, "opts", [])}
        used = {w.split("=")[0] for w in words if w.startswith("--")}
        assert used <= known, f"{line}: unknown options {sorted(used - known)}"


def test_readme_points_to_the_guide_and_the_real_rig_example() -> None:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Configuration", 1)[1].split("\n## ", 1)[0]
    assert "docs/hardware-setup.md" in section and "examples/rig.toml" in section
