"""`rig` command line: parse, call, print. Commands live one module each and
load lazily, so `rig --help` stays fast and never imports hardware stacks."""

from __future__ import annotations

import importlib
import importlib.util

import click

# name -> "module:attribute"; each module owns its command and nothing else.
COMMANDS: dict[str, str] = {
    "sweep": "rig.cli.sweep:sweep",
    "annotate": "rig.cli.annotate:annotate",
    "inspect": "rig.cli.inspect:inspect",
    "recover": "rig.cli.recover:recover",
    "export": "rig.cli.export:export",
    "emulate": "rig.cli.emulate:emulate",
    "doctor": "rig.cli.doctor:doctor",
    "robot": "rig.cli.robot:robot",
    "guide": "rig.cli.guide:guide",
    "lights": "rig.cli.lights:lights",
    "camera": "rig.cli.camera:camera",
    "tilt": "rig.cli.tilt:tilt",
    "setup": "rig.cli.setup:setup",
}

HELP = """Drive the UV-marker data-collection rig and turn its sessions into datasets.

\b
Typical day:
  rig sweep --sim --config examples/sim.toml --dish sauce-dish --frames 600 --out s.mcap
  rig annotate s.mcap --out datasets/sauce
  rig inspect s.mcap
"""


class LazyGroup(click.Group):
    def _available(self) -> dict[str, str]:
        out = {}
        for name, target in COMMANDS.items():
            module = target.split(":")[0]
            if importlib.util.find_spec(module) is not None:
                out[name] = target
        return out

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._available()))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is not None:
            return cmd
        target = self._available().get(cmd_name)
        if target is None:
            return None
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)

    def invoke(self, ctx: click.Context) -> object:
        """Every command's error message and log line passes rig.redact: a password in
        a URL that a driver quotes back never reaches the terminal or a log file."""
        import logging

        from rig.redact import RedactingFilter, redact

        handlers = [logging.lastResort, *logging.getLogger().handlers]
        for h in handlers:
            if h is not None and not any(isinstance(f, RedactingFilter) for f in h.filters):
                h.addFilter(RedactingFilter())
        try:
            return super().invoke(ctx)
        except click.ClickException as e:
            vars(e)["message"] = redact(e.message)  # typed Final; the instance is ours to fix
            raise


@click.group(cls=LazyGroup, help=HELP, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="rig", prog_name="rig")
def main() -> None:
    pass
