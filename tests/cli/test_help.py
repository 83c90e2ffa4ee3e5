"""Every command's --help explains each of its options (README: "`rig COMMAND --help`
explains every option")."""

from __future__ import annotations

from collections.abc import Iterator

import click
from click.testing import CliRunner

from rig.cli import main


def _commands(cmd: click.Command, path: tuple[str, ...]) -> Iterator[tuple[str, click.Command]]:
    """Every leaf command, through the groups' own listing (rig's is lazy: its
    `commands` is empty until a command is looked up)."""
    if isinstance(cmd, click.Group):
        ctx = click.Context(cmd, info_name=path[-1])
        for name in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, name)
            assert sub is not None, name
            yield from _commands(sub, (*path, name))
    else:
        yield " ".join(path), cmd


def test_every_option_of_every_command_has_a_help_text():
    commands = dict(_commands(main, ("rig",)))
    assert {"rig sweep", "rig annotate", "rig tilt deploy", "rig lights off"} <= set(commands)
    bare = [
        f"{path} {'/'.join(p.opts)}"
        for path, cmd in commands.items()
        for p in cmd.params
        if isinstance(p, click.Option) and not p.hidden and not p.help
    ]
    assert bare == []


def test_lights_off_offers_no_delay_to_switch_off_again():
    """`--seconds` switches the light off again after a while: white and uv offer it,
    off accepts it (scripts pass it to all three) but has nothing to do with it."""
    helps = {c: CliRunner().invoke(main, ["lights", c, "--help"]).output for c in ("white", "uv")}
    assert all("switch off again after this long" in h for h in helps.values())
    assert "--seconds" not in CliRunner().invoke(main, ["lights", "off", "--help"]).output
    r = CliRunner().invoke(main, ["lights", "off", "--fake", "--seconds", "1"])
    assert r.exit_code == 0, r.output
