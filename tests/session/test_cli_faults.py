"""Bad input and a hostile disk from the command line: one clear line, a non-zero
exit, never a traceback, nothing recorded lost. CliRunner for the messages, real
subprocesses for a full disk (tmpfs in a private mount namespace) and a
file-size limit (RLIMIT_FSIZE, which the kernel enforces with EFBIG)."""

from __future__ import annotations

import hashlib
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.session import SessionReader

from .conftest import chunk_oracle, write_session

ROOT = Path(__file__).resolve().parents[2]
RIG = Path(sys.executable).parent / "rig"
SIM = ROOT / "examples" / "sim.toml"


def invoke(*args: str):
    return CliRunner().invoke(main, list(args))


def one_clean_line(output: str) -> None:
    assert "Traceback" not in output
    errors = [line for line in output.splitlines() if line.startswith("Error")]
    assert len(errors) == 1, output


def damaged(tmp_path: Path) -> tuple[Path, int]:
    src = write_session(tmp_path / "src.mcap")
    chunk = chunk_oracle(src)[4]
    data = bytearray(src.read_bytes())
    data[(chunk.start + chunk.end) // 2] ^= 0x40
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    return bad, chunk.start


def test_recover_refuses_an_existing_output_without_force(tmp_path):
    src = write_session(tmp_path / "crashed.mcap")
    good = tmp_path / "good.mcap"
    good.write_bytes(b"precious")
    r = invoke("recover", str(src), str(good))
    assert r.exit_code == 1 and "--force" in r.output
    one_clean_line(r.output)
    assert good.read_bytes() == b"precious"
    r = invoke("recover", str(src), str(good), "--force")
    assert r.exit_code == 0 and "already complete" in r.output
    assert SessionReader(good).status.complete


def test_recover_names_what_it_skipped_and_never_calls_damage_complete(tmp_path):
    bad, offset = damaged(tmp_path)
    out = tmp_path / "fixed.mcap"
    r = CliRunner().invoke(main, ["recover", str(bad), str(out)])
    assert r.exit_code == 0, r.output
    assert "already complete" not in r.output and "damaged, partly recovered" in r.output
    assert f"skipped damaged chunk at offset {offset}" in r.output
    fixed = SessionReader(out)
    before = SessionReader(bad)
    assert [m.data for m in fixed.records()] == [m.data for m in before.records()]
    note = fixed.metadata()["rig.recovered"]
    assert note["complete"] == "false" and f"offset {offset}" in note["damaged"]


def test_inspect_reports_damaged_chunks_by_offset(tmp_path):
    bad, offset = damaged(tmp_path)
    r = invoke("inspect", str(bad))
    assert r.exit_code == 0, r.output
    assert f"damaged: chunk at offset {offset}" in r.output and "CRC" in r.output
    assert "complete: no" in r.output
    r = invoke("inspect", str(bad), "--json")
    assert f'"offset": {offset}' in r.output


def test_recover_into_a_missing_folder_or_onto_a_folder(tmp_path):
    src = write_session(tmp_path / "s.mcap")
    r = invoke("recover", str(src), str(tmp_path / "nope" / "out.mcap"))
    assert r.exit_code == 1 and "no such folder" in r.output
    one_clean_line(r.output)
    (tmp_path / "d").mkdir()
    r = invoke("recover", str(src), str(tmp_path / "d"))
    assert r.exit_code != 0
    one_clean_line(r.output)


def test_inspect_of_something_that_is_not_a_session(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello")
    r = invoke("inspect", str(p))
    assert r.exit_code == 1 and "not an MCAP file" in r.output
    one_clean_line(r.output)


def test_non_utf8_config_and_catalog(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_bytes(SIM.read_bytes().replace(b"# ", b"# \xff ", 1))
    shutil.copy(ROOT / "examples" / "dishes.toml", tmp_path / "dishes.toml")
    out = tmp_path / "s.mcap"
    r = invoke("sweep", "--sim", "--config", str(cfg), "--dish", "sauce-dish", "--out", str(out))
    assert r.exit_code == 1 and "not UTF-8" in r.output and str(cfg) in r.output
    one_clean_line(r.output)
    src = write_session(tmp_path / "s2.mcap")
    cat = tmp_path / "bad-dishes.toml"
    cat.write_bytes(b'[[dish]]\nname = "caf\xe9"\n')
    r = invoke(
        "annotate", str(src), "--out", str(tmp_path / "ds"), "--catalog", str(cat), "--dish", "x"
    )
    assert r.exit_code == 1 and "not UTF-8" in r.output
    one_clean_line(r.output)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0", "-3"])
def test_seconds_must_be_a_finite_positive_number(tmp_path, value):
    r = invoke(
        "sweep",
        "--sim",
        "--config",
        str(SIM),
        "--dish",
        "sauce-dish",
        "--seconds",
        value,
        "--out",
        str(tmp_path / "s.mcap"),
    )
    assert r.exit_code == 2 and "--seconds" in r.output
    assert not (tmp_path / "s.mcap").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "0", "-1", "1.5"])
def test_frames_must_be_a_positive_integer(tmp_path, value):
    r = invoke(
        "sweep",
        "--sim",
        "--config",
        str(SIM),
        "--dish",
        "sauce-dish",
        "--frames",
        value,
        "--out",
        str(tmp_path / "s.mcap"),
    )
    assert r.exit_code == 2 and "--frames" in r.output


def _fsize_limit(limit: int):
    def set_limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return set_limit


def test_recover_past_a_file_size_limit_leaves_nothing_half_written(tmp_path):
    src = write_session(tmp_path / "s.mcap", n=400)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"previous")
    p = subprocess.run(
        [str(RIG), "recover", str(src), str(out), "--force"],
        capture_output=True,
        text=True,
        preexec_fn=_fsize_limit(4096),
        timeout=60,
    )
    assert p.returncode == 1, p.stdout + p.stderr
    assert "file too large" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert out.read_bytes() == b"previous"
    assert [x.name for x in tmp_path.iterdir() if x.name.startswith(".out.mcap")] == []


def _can_mount_tmpfs() -> bool:
    if shutil.which("unshare") is None:
        return False
    p = subprocess.run(
        ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
        capture_output=True,
    )
    return p.returncode == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs unshare -m and tmpfs mounts")
def test_disk_full_during_sweep_and_recover(tmp_path):
    src = write_session(tmp_path / "s.mcap", n=2000)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = (
        f"mount -t tmpfs -o size=48k tmpfs {mnt} && "
        f"{RIG} recover {src} {mnt}/r.mcap; echo RC=$?; "
        f"{RIG} sweep --sim --config {SIM} --dish sauce-dish --frames 300 --out {mnt}/s.mcap;"
        f" echo RC=$?; ls -a {mnt}"
    )
    p = subprocess.run(
        ["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=300
    )
    assert p.stdout.count("RC=1") == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    assert "no space left on the device" in p.stderr
    assert "No space left on device" in p.stderr  # the sweep's own message
    assert ".r.mcap." not in p.stdout  # recover's temporary file is gone
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest  # the source untouched


def test_sweep_checks_its_output_before_anything_moves(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "s.mcap"
    r = invoke("sweep", "--sim", "--config", str(SIM), "--dish", "sauce-dish", "--out", str(out))
    assert r.exit_code == 1 and "is a file, not a folder" in r.output
    assert "sweeping" not in r.output  # refused before the rig was opened
    one_clean_line(r.output)
    import rig.outdir

    def denied(path, *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(rig.outdir.os, "open", denied)
    r = invoke(
        "sweep",
        "--sim",
        "--config",
        str(SIM),
        "--dish",
        "sauce-dish",
        "--out",
        str(tmp_path / "s.mcap"),
    )
    assert r.exit_code == 1 and "permission denied" in r.output and "sweeping" not in r.output
