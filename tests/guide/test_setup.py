"""`rig guide setup`: GRBL settings from the config, against the emulated board.

The expected values and error codes come from GRBL 1.1's sources
(gnea/grbl settings.c settings_store_global_setting, system.c
system_execute_line, nuts_bolts.c read_float, report.c), not from the setup code.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import ConfigError, GuideConfig, load_config
from rig.guide import setup as gs
from rig.guide.emulator import GrblEmulator
from rig.guide.machine import GrblMachine

ROOT = Path(__file__).resolve().parents[2]


def guide_config(tmp: Path, url: str, **guide: object) -> Path:
    """examples/sim.toml with a real guide URL, a homing switch, and [guide] keys
    replaced, added or (None) removed."""
    guide = {"homing": True, "soft_limits": True, **guide}  # the real rig's switch
    text = (ROOT / "examples" / "sim.toml").read_text()
    text = text.replace(
        'catalog = "dishes.toml"', f'catalog = "{ROOT / "examples" / "dishes.toml"}"'
    )
    head, sep, rest = text.partition("[guide]\n")
    body, sep2, tail = rest.partition("\n[")
    lines = [
        ln
        for ln in body.splitlines()
        if ln.split(" ")[0] not in guide and ln.split(" ")[0] != "url"
    ]
    lines.insert(0, f'url = "{url}"')
    for k, v in guide.items():
        if v is None:
            continue  # None: drop the key, so its default applies
        lines.append(
            f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v).replace(chr(39), chr(34))}"
        )
    path = tmp / "rig.toml"
    path.write_text(head + sep + "\n".join(lines) + "\n" + sep2 + tail)
    return path


def sent_settings(emu: GrblEmulator) -> list[bytes]:
    """The `$n=value` lines the driver sent, byte for byte (status queries `?` are
    real-time bytes GRBL picks out of the stream wherever they fall)."""
    return [
        ln for ln in bytes(emu.received).replace(b"?", b"").split(b"\n") if re.match(rb"\$\d+=", ln)
    ]


@pytest.fixture
def emu() -> Iterator[GrblEmulator]:
    # A board fresh from GRBL's defaults for X/Y, and homing off (so not locked).
    e = GrblEmulator({22: 0.0, 20: 0.0, 102: 800.0, 112: 1380.0, 122: 100.0, 132: 300.0}).start()
    try:
        yield e
    finally:
        e.close()


# --- the plan ---------------------------------------------------------------------------------


def test_plan_turns_the_mechanics_into_grbl_z_numbers() -> None:
    cfg = GuideConfig(
        screw_lead_mm=4.0,
        motor_steps_per_rev=200,
        microsteps=8,
        speed_mm_s=25.0,
        acceleration_mm_s2=80.0,
        travel_mm=290.0,
        homing=True,
        homing_direction="down",
        soft_limits=True,
        hard_limits=True,
        invert_direction=True,
    )
    # X and Y bits of the masks (1, 2) are the board's and stay as they are.
    planned = {p.number: p.value for p in gs.plan(cfg, {3: 1.0, 23: 3.0})}
    assert planned == {
        102: 400.0,  # 200 × 8 / 4
        112: 1500.0,  # 25 mm/s in mm/min
        122: 80.0,
        132: 290.0,
        3: 5.0,  # 1 | Z
        22: 1.0,
        23: 7.0,  # 3 | Z
        21: 1.0,
        20: 1.0,
    }
    lines = [gs.setting_line(n, v) for n, v in sorted(planned.items())]
    assert lines == [
        "$3=5",
        "$20=1",
        "$21=1",
        "$22=1",
        "$23=7",
        "$102=400.000",
        "$112=1500.000",
        "$122=80.000",
        "$132=290.000",
    ]
    off = {
        p.number: p.value for p in gs.plan(GuideConfig(homing_direction="up"), {23: 7.0, 3: 4.0})
    }
    assert off[23] == 3.0 and off[3] == 0.0


def test_diff_compares_what_dollar_dollar_prints_and_orders_writes() -> None:
    cfg = GuideConfig(screw_lead_mm=3.0)  # 200 × 16 / 3 = 1066.666…
    board = {102: 1066.667, 112: 18000.0, 122: 100.0, 132: 300.0, 3: 0, 20: 0, 21: 0, 22: 0, 23: 0}
    changes = gs.diff(gs.plan(cfg, board), board)
    # $102 prints the same to 3 decimals: unchanged. $112 shrinks, so it goes first.
    assert [c.line for c in changes] == ["$112=1380.000", "$22=1", "$20=1"]
    board2 = {**board, 102: 100.0, 112: 600.0}
    assert [c.line for c in gs.diff(gs.plan(cfg, board2), board2)][:2] == [
        "$102=1066.667",
        "$112=1380.000",
    ]


def test_setting_line_refuses_what_grbl_refuses() -> None:
    with pytest.raises(ValueError, match="error:4"):
        gs.setting_line(102, -1.0)
    with pytest.raises(ValueError, match=r"0\.\.255"):
        gs.setting_line(300, 1.0)


def test_write_raises_when_the_board_does_not_keep_a_setting() -> None:
    class Forgetful:
        url = "serial:///dev/fake"

        def __init__(self) -> None:
            self.sent: list[str] = []

        def command(self, line: str, timeout_s: float | None = None) -> None:
            self.sent.append(line)

        def read_settings(self) -> dict[int, float]:
            return {102: 800.0}

    link = Forgetful()
    changes = gs.diff(gs.plan(GuideConfig(), {102: 800.0}), {102: 800.0})
    with pytest.raises(gs.SetupError, match=r"\$102 reads 800.000, wrote 640.000"):
        gs.write(link, changes)
    assert link.sent[0] == "$102=640.000"


# --- the emulated board takes $n=value like GRBL 1.1 -------------------------------------------


@pytest.mark.parametrize(
    ("line", "reply", "key", "value"),
    [
        (b"$102=640\n", b"ok", 102, 640.0),
        (b"$102 = 640.5\n", b"ok", 102, 640.5),  # the pre-parser drops spaces
        (b"$132=-1\n", b"error:4", 132, 300.0),  # negative
        (b"$102=abc\n", b"error:2", 102, 800.0),  # read_float finds no digit
        (b"$102=1e3\n", b"error:3", 102, 800.0),  # no exponent: 'E3' is left over
        (b"$102=\n", b"error:2", 102, 800.0),
        (b"$102\n", b"error:3", 102, 800.0),  # no '='
        (b"$103=5\n", b"error:3", 102, 800.0),  # no A axis
        (b"$300=5\n", b"error:3", 102, 800.0),  # parameter > 255
        (b"$9=5\n", b"error:3", 102, 800.0),  # no such setting
        (b"$0=2\n", b"error:6", 0, 10.0),  # step pulse under 3 µs
        (b"$21=5\n", b"ok", 21, 1.0),  # a flag: any non-zero is 1
        (b"$23=4.9\n", b"ok", 23, 4.0),  # a mask: truncated
        (b"$102=4000\n", b"error:12", 102, 800.0),  # 4000 × 1380 mm/min > 30 kHz
    ],
)
def test_machine_stores_settings_like_grbl(
    line: bytes, reply: bytes, key: int, value: float
) -> None:
    m = GrblMachine({22: 0.0, 20: 0.0, 102: 800.0, 112: 1380.0, 132: 300.0}, boot_s=0.0)
    m.power_up(0.0)
    m.take_output()
    m.receive(line, 0.0)
    assert m.take_output() == reply + b"\r\n"
    assert m.settings[key] == value


def test_machine_soft_limits_need_homing_and_go_with_it() -> None:
    m = GrblMachine({22: 0.0, 20: 0.0}, boot_s=0.0)
    m.power_up(0.0)
    m.take_output()
    m.receive(b"$20=1\n", 0.0)
    assert m.take_output() == b"error:10\r\n"
    m.receive(b"$22=1\n$20=1\n", 0.0)
    assert m.take_output() == b"ok\r\nok\r\n"
    m.receive(b"$22=0\n$$\n", 0.0)  # "Force disable soft-limits."
    out = m.take_output()
    assert b"\r\n$20=0\r\n" in out and b"\r\n$22=0\r\n" in out
    assert b"\r\n$102=800.000\r\n" in out and b"\r\n$23=0\r\n" in out  # report.c formats


# --- the command, against the emulator on a pty -----------------------------------------------


def test_setup_writes_exactly_the_changed_settings_and_verifies(
    emu: GrblEmulator, tmp_path: Path
) -> None:
    path = guide_config(tmp_path, emu.url, screw_lead_mm=5, microsteps=16, homing_direction="down")
    r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path)], input="y\n")
    assert r.exit_code == 0, r.output
    assert "$102     800.000 -> 640.000" in r.output
    assert "write 4 setting(s)" in r.output
    # byte for byte, in an order GRBL accepts: homing before soft limits
    assert sent_settings(emu) == [b"$102=640.000", b"$23=4", b"$22=1", b"$20=1"]
    s = emu.machine.settings
    assert (s[102], s[22], s[23], s[20], s[112], s[132]) == (640.0, 1.0, 4.0, 1.0, 1380.0, 300.0)
    # after the writes, `$$` was read again
    after = bytes(emu.received).replace(b"?", b"").split(b"$20=1\n", 1)[1]
    assert after.startswith(b"$$\n")
    assert "wrote and verified 4 setting(s)" in r.output
    assert "next: rig guide home --config" in r.output

    # a second run finds nothing to change and writes nothing
    before = len(sent_settings(emu))
    r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path), "--yes"])
    assert r.exit_code == 0, r.output
    assert "already matches" in r.output and len(sent_settings(emu)) == before


def test_setup_declined_writes_nothing(emu: GrblEmulator, tmp_path: Path) -> None:
    path = guide_config(tmp_path, emu.url, travel_mm=250, sweep_max_mm=250)
    r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path)], input="n\n")
    assert r.exit_code == 1
    assert "$132     300.000 -> 250.000" in r.output
    assert sent_settings(emu) == [] and emu.machine.settings[132] == 300.0


def test_setup_on_a_board_locked_in_alarm_with_a_short_travel(tmp_path: Path) -> None:
    # Homing on: the board boots locked; its $132 is shorter than the config's travel,
    # which the normal connect refuses. Setup needs neither an unlock nor the check.
    with GrblEmulator({22: 1.0, 20: 1.0, 132: 200.0}) as e:
        path = guide_config(tmp_path, e.url)
        r = CliRunner().invoke(main, ["guide", "status", "--config", str(path)])
        assert r.exit_code == 1 and "rig guide setup --config" in r.output
        r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path), "--yes"])
        assert r.exit_code == 0, r.output
        assert b"$X" not in bytes(e.received) and b"$H" not in bytes(e.received)
        assert sent_settings(e) == [b"$102=640.000", b"$132=300.000"]


def test_setup_writes_the_shrinking_rate_first(tmp_path: Path) -> None:
    # 100 steps/mm × 18000 mm/min is GRBL's limit already: $102=640 first would be error:12.
    with GrblEmulator({22: 0.0, 20: 0.0, 102: 100.0, 112: 18000.0}) as e:
        path = guide_config(tmp_path, e.url, homing=False, soft_limits=False)
        r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path), "--yes"])
        assert r.exit_code == 0, r.output
        assert sent_settings(e) == [b"$112=1380.000", b"$102=640.000"]


def test_setup_reports_a_refused_setting(tmp_path: Path) -> None:
    with GrblEmulator({22: 0.0, 20: 0.0}) as e:
        path = guide_config(tmp_path, e.url, homing=False, soft_limits=False)
        e.machine.settings.pop(122)  # a board without the setting refuses it
        r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path), "--yes"])
        assert r.exit_code == 1
        assert "error:3" in r.output and "$122=100.000" in r.output
        assert "Traceback" not in r.output


def test_setup_needs_a_real_guide_url(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        main, ["guide", "setup", "--config", str(ROOT / "examples" / "sim.toml")]
    )
    assert r.exit_code == 1 and "[guide] url is 'sim'" in r.output


def test_setup_as_a_subprocess(emu: GrblEmulator, tmp_path: Path) -> None:
    path = guide_config(tmp_path, emu.url, acceleration_mm_s2=50)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run(
        [sys.executable, "-m", "rig.cli", "guide", "setup", "--config", str(path), "--yes"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert sent_settings(emu) == [b"$102=640.000", b"$122=50.000", b"$22=1", b"$20=1"]
    assert "wrote and verified 4 setting(s)" in p.stdout


# --- the config keys ------------------------------------------------------------------------------


def test_guide_keys_are_validated_naming_file_and_key(tmp_path: Path) -> None:
    cfg = load_config(guide_config(tmp_path, "sim", screw_lead_mm=10, microsteps=8))
    assert cfg.guide.steps_per_mm == 160.0 and cfg.guide.soft_limits
    # without the key, soft limits follow homing (GRBL refuses $20=1 with $22=0)
    no_key = guide_config(tmp_path, "sim", homing=False, soft_limits=None)
    assert not load_config(no_key).guide.soft_limits
    cases = {
        "guide.soft_limits": {"homing": False, "soft_limits": True},
        "guide.home_on_connect": {"homing": False, "soft_limits": False, "home_on_connect": True},
        "guide.homing_direction": {"homing_direction": "sideways"},
        "guide.microsteps": {"microsteps": 0},
        "guide.screw_lead_mm": {"screw_lead_mm": "5"},
        "guide.speed_mm_s": {"microsteps": 256, "speed_mm_s": 23},  # 10240 steps/mm: 235 kHz
    }
    for key, keys in cases.items():
        path = guide_config(tmp_path, "sim", **keys)
        with pytest.raises(ConfigError) as e:
            load_config(path)
        assert e.value.key == key and str(path) in str(e.value), str(e.value)
    with pytest.raises(ConfigError, match="at most 30000 per second"):
        load_config(guide_config(tmp_path, "sim", microsteps=256))
