"""No secret anywhere it should not be: the session's rig.config copy, CLI error
messages, log lines. The session test reads the raw bytes of the file, so a
secret stored anywhere in it (any record, any encoding rig uses) is caught."""

from __future__ import annotations

import logging
import re
import shutil
from pathlib import Path

from click.testing import CliRunner

from rig.cli import main
from rig.redact import RedactingFilter, has_secret, redact
from rig.session import SessionReader, channels

ROOT = Path(__file__).resolve().parents[1]
PASSWORD = "hunter2hunter2"
TILT_SECRET = "9d0e6f2a41c3b5879d0e6f2a41c3b587"


def test_redact_masks_passwords_tokens_and_literals_but_not_paths():
    text = (
        f'url = "ssh://root:{PASSWORD}@pi.local/dev/ttyS1?baud=115200"\n'
        'tilt = "tcp://pi:8765?token=abc123&timeout=2"\n'
        "password = 'pw-in-quotes'\n"
        "api_key = bare-value\n"
        'secret_file = "tilt.secret"\n'
        'key_file = "~/.ssh/id_ed25519"\n'
        f"# pasted by mistake: {TILT_SECRET}\n"
        '{"passphrase": "json-value", "speed": 3}\n'
    )
    out = redact(text, [TILT_SECRET])
    for leaked in (PASSWORD, "abc123", "pw-in-quotes", "bare-value", TILT_SECRET, "json-value"):
        assert leaked not in out
    assert "ssh://root:***@pi.local/dev/ttyS1?baud=115200" in out
    assert "timeout=2" in out and '"speed": 3' in out
    assert 'secret_file = "tilt.secret"' in out and 'key_file = "~/.ssh/id_ed25519"' in out
    assert redact(out, [TILT_SECRET]) == out  # idempotent
    assert has_secret(f"ssh://root:{PASSWORD}@h") and has_secret("tcp://h?token=1")
    assert not has_secret("tcp://h:8765") and not has_secret("ssh://root@h/dev/ttyS1")


def test_log_lines_are_redacted(caplog):
    log = logging.getLogger("rig.test.redact")
    caplog.handler.addFilter(RedactingFilter())
    log.warning("cannot reach %s", f"ssh://root:{PASSWORD}@pi.local")
    assert PASSWORD not in caplog.text and "root:***@pi.local" in caplog.text


def _secret_config(tmp: Path) -> Path:
    text = (ROOT / "examples" / "sim.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^width = \d+", "width = 320", text)
    text = re.sub(r"(?m)^height = \d+", "height = 180", text)
    khepera = text.index("[robots.khepera]")
    at = text.index('url = "sim"', khepera)
    text = (
        text[:at]
        + f'url = "ssh://root:{PASSWORD}@pi.local/dev/ttyS1"'
        + text[at + len('url = "sim"') :]
    )
    text = text.replace("[tilt]\n", '[tilt]\nsecret_file = "tilt.secret"\n')
    text += f"\n# the tilt secret, pasted here by mistake: {TILT_SECRET}\n"
    tmp.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "examples" / "dishes.toml", tmp / "dishes.toml")
    (tmp / "tilt.secret").write_text(TILT_SECRET + "\n")
    (tmp / "tilt.secret").chmod(0o600)
    path = tmp / "rig.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_session_stores_no_password_and_no_secret_file_content(tmp_path):
    cfg = _secret_config(tmp_path / "cfg")
    out = tmp_path / "s.mcap"
    args = ["sweep", "--sim", "--config", str(cfg), "--dish", "sauce-dish", "--frames", "8"]
    r = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    raw = out.read_bytes()
    assert PASSWORD.encode() not in raw and TILT_SECRET.encode() not in raw
    toml = SessionReader(out).metadata()[channels.META_CONFIG]["toml"]
    assert "ssh://root:***@pi.local/dev/ttyS1" in toml
    assert 'secret_file = "tilt.secret"' in toml  # the path stays: it is not the secret


def test_cli_error_messages_are_redacted(tmp_path):
    # A transport error that quotes the URL back: the CLI masks it on the way out.
    for args in (
        ["guide", "status", "--url", f"tcp://root:{PASSWORD}@127.0.0.1:1?bogus=1"],
        ["tilt", "status", "--url", f"tcp://root:{PASSWORD}@127.0.0.1:1", "--timeout", "1"],
    ):
        r = CliRunner().invoke(main, args)
        assert r.exit_code != 0
        assert PASSWORD not in r.output and "***" in r.output
