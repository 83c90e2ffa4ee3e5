"""`rig annotate` and `rig inspect` from the command line: CliRunner and a real subprocess."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from ann_sim import record, rewrite, write_config
from click.testing import CliRunner

from rig.cli import main
from rig.session import channels

RIG = Path(sys.executable).parent / "rig"


def invoke(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_annotate_prints_and_writes_the_summary(grasp_session, tmp_path):
    out = tmp_path / "ds"
    r = invoke(
        "annotate", str(grasp_session), "--out", str(out), "--workers", "0", "--quiet", "--coco"
    )
    assert r.exit_code == 0, r.output
    assert "pairs: seen 150, kept" in r.output
    assert "dropped" in r.output and "duplicate" in r.output
    assert "vs truth: grasp error median" in r.output
    assert "vs truth: tight box IoU p1 " in r.output and " below 0.9" in r.output
    assert "motion compensation: {" in r.output
    assert "hidden" not in r.output  # no ink hidden in this session: nothing to check there
    s = json.loads((out / "summary.json").read_text())
    assert s["pairs_seen"] == 150 and s["task"] == "detect"
    assert (out / "annotations" / "train.json").exists()
    # re-export into the same folder: allowed, and nothing stale is left
    (out / "labels" / "train.cache").write_text("stale")
    r = invoke(
        "annotate",
        str(grasp_session),
        "--out",
        str(out),
        "--workers",
        "0",
        "--quiet",
        "--seed",
        "3",
    )
    assert r.exit_code == 0
    assert not (out / "labels" / "train.cache").exists()
    assert not (out / "annotations").exists()  # no --coco this time
    assert (
        "labels/" in json.loads((out / "summary.json").read_text())["removed_from_previous_export"]
    )


def test_the_hidden_ink_line_says_what_it_counted(nine_run):
    """Frames found with markers against the frames with every marker hidden: with ink
    hidden, none should be found on those."""
    from rig.cli.annotate import _summary_lines

    summary, _ = nine_run
    hidden = summary["accuracy"]["hidden_ink"]["frames_with_all_ink_hidden"]
    assert hidden > 0
    found = summary["accuracy"]["hidden_ink"]["markers_found_on_those"]
    line = f"vs truth: markers found on {found} of {hidden} UV frames with all ink hidden"
    assert line in _summary_lines(summary)


def test_annotate_as_a_real_subprocess(grasp_session, tmp_path):
    out = tmp_path / "ds"
    p = subprocess.run(
        [
            str(RIG),
            "annotate",
            str(grasp_session),
            "--out",
            str(out),
            "--pose",
            "--split",
            "0.7,0.3",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert "dataset:" in p.stdout and "(pose)" in p.stdout
    y = (out / "data.yaml").read_text()
    assert "kpt_shape: [9, 3]" in y and "test:" not in y
    rows = [
        ln.split() for f in (out / "labels").rglob("*.txt") for ln in f.read_text().splitlines()
    ]
    assert rows and all(len(r) == 32 for r in rows)


def test_not_an_mcap(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    r = invoke("annotate", str(bad), "--out", str(tmp_path / "ds"), "--workers", "0")
    assert r.exit_code == 1 and "not an MCAP file" in r.output


def test_missing_file_and_bad_options(grasp_session, tmp_path):
    r = invoke("annotate", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "ds"))
    assert r.exit_code == 2 and "no such file" in r.output
    r = invoke("annotate", str(grasp_session), "--out", str(tmp_path / "ds"), "--split", "0.8,x")
    assert r.exit_code == 2 and "--split" in r.output
    r = invoke(
        "annotate", str(grasp_session), "--out", str(tmp_path / "ds"), "--dish", "sauce-dish"
    )
    assert r.exit_code == 2 and "--catalog" in r.output


def test_session_without_uv_frames_fails_clearly(grasp_session, tmp_path):
    def white_only(topic, d):
        if topic in (channels.FRAME, channels.IMAGE, channels.TRUTH) and d["seq"] % 2 == 1:
            return None
        return d

    s = rewrite(grasp_session, tmp_path / "white.mcap", white_only)
    r = invoke("annotate", str(s), "--out", str(tmp_path / "ds"), "--workers", "0", "--quiet")
    assert r.exit_code == 1
    assert "no UV frames" in r.output


def test_no_markers_anywhere_fails_clearly(tmp_path):
    # every frame's ink hidden (a cap on it throughout): the catalog's ink is right, and
    # there is nothing to find. A wrong catalog ink is no stand-in: the true ink's JPEG
    # chroma ringing can read as a faint blob of another hue (see docs/detection.md)
    cfg = write_config(tmp_path, sim={"noise_sigma": 2.0, "seed": 2, "hide_ink_fraction": 1.0})
    s = record(cfg, "sauce-dish", 60, tmp_path / "hidden.mcap")
    r = invoke(
        "annotate", str(s), "--out", str(tmp_path / "ds"), "--workers", "0", "--quiet",
    )  # fmt: skip
    assert r.exit_code == 1
    assert "no markers found" in r.output and "--calibrate" in r.output


def test_refuses_to_write_over_a_foreign_folder(grasp_session, tmp_path):
    (tmp_path / "mine.txt").write_text("x")
    r = invoke("annotate", str(grasp_session), "--out", str(tmp_path), "--workers", "0")
    assert r.exit_code == 1 and "not written by" in r.output
    assert (tmp_path / "mine.txt").exists()


def test_inspect(nine_session, tmp_path):
    r = invoke("inspect", str(nine_session))
    assert r.exit_code == 0, r.output
    assert "frames: 360" in r.output and "pairs (UV + adjacent white): 180" in r.output
    assert "truncated: no" in r.output and "dataset coverage" in r.output
    r = invoke("inspect", str(nine_session), "--images", "--json")
    d = json.loads(r.output)
    assert d["frames_by_label"] == {"white": 180, "uv": 180}
    assert sum(d["frames_by_image_check"].values()) == 360
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(nine_session.read_bytes()[:2_000_000])
    r = invoke("inspect", str(cut))
    assert r.exit_code == 0 and "truncated: yes" in r.output


@pytest.mark.parametrize("cmd", ["annotate", "inspect"])
def test_help(cmd):
    r = invoke(cmd, "--help")
    assert r.exit_code == 0 and "Example" in r.output


def test_keep_uncompensated(blind_session, tmp_path):
    args = ["annotate", str(blind_session), "--workers", "0", "--quiet", "--box", "square"]
    r = invoke(*args, "--out", str(tmp_path / "a"))
    assert r.exit_code == 1 and "no pair was kept" in r.output
    assert "uncompensated motion" in r.output  # the drop reason is listed
    assert "--keep-uncompensated keeps them" in r.output
    r = invoke(*args, "--out", str(tmp_path / "b"), "--keep-uncompensated")
    assert r.exit_code == 0, r.output
    assert "'uncompensated':" in r.output
    with (tmp_path / "b" / "manifest.csv").open() as f:
        assert {row["interp"] for row in csv.DictReader(f)} == {"uncompensated"}


def test_a_split_far_from_the_request_is_warned_about(grasp_session, tmp_path):
    # 10 s; one split asked to take 2 % of a few dozen images cannot land within 5 points
    # unless lucky: whatever happens, either it lands or the CLI says what it got
    r = invoke(
        "annotate", str(grasp_session), "--out", str(tmp_path / "ds"), "--workers", "0",
        "--quiet", "--split", "0.49,0.49,0.02",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "ds" / "summary.json").read_text())
    off = max(
        abs(s["split_fractions"].get(k, 0.0) - want)
        for k, want in zip(("train", "val", "test"), (0.49, 0.49, 0.02), strict=True)
    )
    assert (off > 0.05) == ("warning: split achieved" in r.output)


def test_a_run_that_fails_midway_closes_the_overlay_indexes(grasp_session, tmp_path, monkeypatch):
    """The truth spools the pass gathers for the overlays are open temporary files: an
    error after the pass (here a made-up one) must close them too, not only success."""
    from rig.annotate import overlay_sources, pipeline

    made: list[overlay_sources.ImageIndex] = []
    real_init, real_run = overlay_sources.ImageIndex.__init__, pipeline.Annotator.run

    def init(self):
        real_init(self)
        made.append(self)

    def run(self, sessions):
        real_run(self, sessions)
        assert any(ix._spool is not None for ix in made)  # there was something to close
        raise pipeline.AnnotateError("the disk went away")

    monkeypatch.setattr(overlay_sources.ImageIndex, "__init__", init)
    monkeypatch.setattr(pipeline.Annotator, "run", run)
    r = invoke("annotate", str(grasp_session), "--out", str(tmp_path / "ds"), "--workers", "0")
    assert r.exit_code == 1 and "the disk went away" in r.output
    assert made and all(ix._spool is None for ix in made)
