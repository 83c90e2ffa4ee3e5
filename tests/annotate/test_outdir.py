"""`rig annotate` never costs the previous dataset: it builds beside --out and
swaps in only on success. Failures tried as they happen: a bad session, a full
disk (a real tmpfs in a private mount namespace), a folder it may not write."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from ann_sim import rewrite
from click.testing import CliRunner

from rig.cli import main
from rig.session import channels

RIG = Path(sys.executable).parent / "rig"


def invoke(*args: str):
    return CliRunner().invoke(main, list(args))


def snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def dataset(grasp_session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds_prev") / "ds"
    r = invoke("annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 0, r.output
    return out


def copy_of(dataset: Path, tmp_path: Path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(dataset, out)
    return out


def no_leftovers(folder: Path) -> None:
    assert [p.name for p in folder.iterdir() if p.name.startswith(".ds.")] == []


def test_a_failing_annotate_keeps_the_previous_dataset(grasp_session, dataset, tmp_path):
    out = copy_of(dataset, tmp_path)
    before = snapshot(out)
    assert any(k.startswith("images/") for k in before)

    def white_only(topic, d):
        if topic in (channels.FRAME, channels.IMAGE, channels.TRUTH) and d["seq"] % 2 == 1:
            return None
        return d

    bad = rewrite(grasp_session, tmp_path / "white.mcap", white_only)
    r = invoke("annotate", str(bad), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 1 and "no UV frames" in r.output
    assert "unchanged" in r.output
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    r = invoke("annotate", str(junk), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert snapshot(out) == before
    no_leftovers(tmp_path)


def test_success_swaps_in_and_keeps_files_that_are_not_the_dataset(
    grasp_session, dataset, tmp_path
):
    out = copy_of(dataset, tmp_path)
    (out / "notes.txt").write_text("mine")
    (out / "runs").mkdir()
    (out / "runs" / "weights.pt").write_bytes(b"w")
    (out / "labels" / "train.cache").write_text("stale")
    args = ["--workers", "0", "--quiet", "--seed", "5"]
    r = invoke("annotate", str(grasp_session), "--out", str(out), *args)
    assert r.exit_code == 0, r.output
    assert (out / "notes.txt").read_text() == "mine" and (out / "runs" / "weights.pt").exists()
    assert not (out / "labels" / "train.cache").exists()
    summary = (out / "summary.json").read_text()
    assert f'"dataset": "{out}"' in summary and ".ds.new-" not in summary
    assert "labels/" in summary  # removed_from_previous_export names what was replaced
    for p in out.rglob("*"):  # no file names the staging folder (summary, overlays...)
        assert not p.is_file() or b".ds.new-" not in p.read_bytes(), p
    umask = os.umask(0o022)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # a folder's usual mode, not 0700
    no_leftovers(tmp_path)


def test_a_folder_not_written_by_rig_is_refused_untouched(grasp_session, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "thesis.tex").write_text("x")
    r = invoke("annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 1 and "not written by `rig annotate`" in r.output
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


def test_out_that_is_a_file_is_one_clear_line(grasp_session, tmp_path):
    f = tmp_path / "ds"
    f.write_text("x")
    r = invoke("annotate", str(grasp_session), "--out", str(f), "--workers", "0", "--quiet")
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert f.read_text() == "x"


def test_a_folder_it_may_not_write_is_one_clear_line(grasp_session, tmp_path, monkeypatch):
    # Root (as the tests run here) may write anywhere, so the kernel's answer is injected.
    import rig.outdir

    def denied(path, *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(rig.outdir.os, "mkdir", denied)
    out = tmp_path / "ds"
    r = invoke("annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 1 and "permission denied" in r.output
    assert len(r.output.strip().splitlines()) == 1 and not out.exists()


def test_a_missing_parent_folder_is_created(grasp_session, tmp_path):
    out = tmp_path / "a" / "b" / "ds"
    r = invoke("annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 0, r.output
    assert (out / "data.yaml").exists()


def _can_mount_tmpfs() -> bool:
    if shutil.which("unshare") is None:
        return False
    p = subprocess.run(
        ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
        capture_output=True,
    )
    return p.returncode == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs unshare -m and tmpfs mounts")
def test_disk_full_keeps_the_previous_dataset(grasp_session, dataset, tmp_path):
    size = sum(p.stat().st_size for p in dataset.rglob("*") if p.is_file())
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    # The previous dataset fits; a second copy of it (the staged build) cannot.
    limit = int(size * 1.4) + 256 * 1024
    script = (
        f"mount -t tmpfs -o size={limit} tmpfs {mnt} && cp -a {dataset} {mnt}/ds && "
        f"{RIG} annotate {grasp_session} --out {mnt}/ds --workers 0 --quiet; "
        f"echo RC=$?; cd {mnt}/ds && find . -type f -exec sha256sum {{}} + | sort -k2; "
        f"ls -a {mnt}"
    )
    p = subprocess.run(
        ["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=300
    )
    assert "RC=1" in p.stdout, p.stdout + p.stderr
    assert "no space left on the device" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    after = {
        line.split()[1].removeprefix("./"): line.split()[0]
        for line in p.stdout.splitlines()
        if len(line.split()) == 2 and line.split()[1].startswith("./")
    }
    assert after == snapshot(dataset)
    assert ".ds.new-" not in p.stdout  # the staged build was removed


def test_a_staged_folder_left_by_a_killed_run_is_cleaned_up(grasp_session, tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    abandoned = tmp_path / ".ds.new-deadbeef00"
    abandoned.mkdir()
    (tmp_path / ".ds.new-deadbeef00.pid").write_text(dead + "\n")
    (abandoned / "images").mkdir()
    live = tmp_path / ".ds.new-live000000"
    live.mkdir()
    (tmp_path / ".ds.new-live000000.pid").write_text(f"{os.getpid()}\n")
    out = tmp_path / "ds"
    r = invoke("annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet")
    assert r.exit_code == 0, r.output
    assert not abandoned.exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".pid")) == [
        ".ds.new-live000000.pid"
    ]
