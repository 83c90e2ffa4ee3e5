"""`rig guide` against the in-process emulator."""

from __future__ import annotations

from click.testing import CliRunner

from rig.cli import main


def run(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, ["guide", *args])
    return r.exit_code, r.output


def test_status_move_home() -> None:
    code, out = run("status", "--url", "emulator://")
    assert code == 0, out
    assert "GRBL 1.1h" in out and "$132=300 mm" in out and "homing on" in out
    code, out = run("move", "290", "--url", "emulator://", "--speed", "200")
    assert code == 0, out
    assert out.strip().endswith("z=290.000 mm (Idle)")
    code, out = run("home", "--url", "emulator://", "--speed", "200")
    assert code == 0 and "homed, z=299.000 mm" in out


def test_errors_exit_nonzero_naming_the_url() -> None:
    code, out = run("move", "301", "--url", "emulator://")
    assert code == 1 and "guide emulator://: z=301 mm outside 0..300 mm" in out
    code, out = run("home", "--url", "emulator://?homing=0")
    assert code == 1 and "error:5 (Homing cycle is not enabled" in out
    code, out = run("status", "--url", "serial:///dev/no-such-tty")
    assert code == 1 and "cannot open the guide" in out and "/dev/no-such-tty" in out
    code, out = run("status")
    assert code == 2 and "--url URL or --config FILE" in out


def test_z_without_homing_comes_with_a_caveat() -> None:
    # Opening the port resets GRBL: without a homing cycle its z is only relative.
    code, out = run("move", "50", "--url", "emulator://?homing=0", "--speed", "200")
    assert code == 0, out
    assert "homing is off ($22=0)" in out and out.strip().endswith("z=50.000 mm (Idle)")
    code, out = run("status", "--url", "emulator://?homing=0")
    assert code == 0 and "note: homing is off ($22=0)" in out
    code, out = run("status", "--url", "emulator://")
    assert code == 0 and "note: not homed (only unlocked)" in out
    code, out = run("move", "290", "--url", "emulator://", "--speed", "200")
    assert code == 0 and "warning" not in out  # homed first: z is absolute
    code, out = run("move", "50", "--url", "emulator://?homing=0", "--home")
    assert code == 1 and "cannot home: homing is disabled in GRBL ($22=0)" in out
