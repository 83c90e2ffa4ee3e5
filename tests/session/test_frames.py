"""rig.session.read and `rig export`: sessions as DataFrames, checked against sessions
written message by message here (values chosen by the test, not by the sweep)."""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

import rig.session as rs
from rig.cli import main
from rig.session import SessionWriter
from rig.session import channels as ch
from rig.session.frames import TABLES, TruncatedSessionWarning, read

N = 40


def _write(path: Path, n: int = N, epoch_ns: int | None = None, flush_every_s: float = 1.0) -> Path:
    """A session whose every value is known: frame i at t = 0.1 + i/30 s, robot at
    x = 10 i, lights alternating, a truth record per frame, two events."""
    w = SessionWriter(path, flush_every_s=flush_every_s, epoch_ns=epoch_ns)
    w.metadata(ch.META_SESSION, {"software": "test", "sim": "true", "seed": 3})
    w.metadata(ch.META_CAMERA, {"width": 64, "height": 36, "fps": 30})
    w.write(ch.EVENT, 0.0, {"t": 0.0, "kind": "start", "message": "go"})
    for i in range(n):
        t = 0.1 + i / 30
        light = "white" if i % 2 == 0 else "uv"
        w.write(ch.LIGHTS, t - 0.01, {"t": t - 0.01, "light": light, "latency_s": 0.003})
        w.write(
            ch.ROBOT,
            t + 0.001,
            {
                "t": t + 0.001,
                "robot": "r",
                "kind": "khepera4",
                "left_mm": 1.0 * i,
                "right_mm": 2.0 * i,
                "left_mm_s": 0.0,
                "right_mm_s": 0.0,
                "x_mm": 10.0 * i,
                "y_mm": -5.0,
                "heading_deg": 0.0,
                "battery_v": None,
            },
        )
        guide = {"t": t, "z_mm": 0.5 * i, "camera_height_mm": 400 + 0.5 * i, "status": "Run"}
        w.write(ch.GUIDE, t, guide)
        w.write(
            ch.FRAME,
            t,
            {
                "seq": i,
                "t": t,
                "exposure_s": 0.005,
                "readout_s": 0.01,
                "width": 64,
                "height": 36,
                "light": light,
                "light_source": "switch_timestamps",
                "light_reason": "test",
            },
        )
        w.write_image(t, i, bytes([i]) * (100 + i))
        w.write(
            ch.TRUTH,
            t,
            {
                "seq": i,
                "light": light,
                "grasp_px": [float(i), 2.0 * i] if i % 5 else None,
                "keypoints_px": [[float(i), 1.0, 2]],
                "box_px": [0.0, 1.0, 2.0, 3.0],
                "dish_xy_mm": [1.5, -2.5],
                "dish_yaw_deg": 0.0,
                "tilt_deg": 0.0,
                "tilt_direction_deg": 0.0,
                "camera_height_mm": 400.0,
                "mm_per_px": 0.5,
            },
        )
    w.write(ch.EVENT, 2.0, {"t": 2.0, "kind": "stop", "message": "limit"})
    w.close()
    return path


def test_every_channel_is_a_table_indexed_by_rig_time(tmp_path):
    s = read(_write(tmp_path / "s.mcap"))
    assert list(s.tables()) == list(TABLES)
    assert not s.truncated
    f = s.frames
    assert len(f) == N and f.index.name == "t"
    assert f["seq"].tolist() == list(range(N))
    assert f.index.to_numpy() == pytest.approx([0.1 + i / 30 for i in range(N)])
    assert f["image_bytes"].tolist() == [100 + i for i in range(N)]
    assert (f["image_format"] == "jpeg").all()
    assert f["light"].tolist() == ["white" if i % 2 == 0 else "uv" for i in range(N)]
    assert s.robot["x_mm"].tolist() == [10.0 * i for i in range(N)]
    assert s.robot["battery_v"].isna().all()
    assert s.guide["camera_height_mm"].iloc[-1] == 400 + 0.5 * (N - 1)
    assert len(s.lights) == N and s.events["kind"].tolist() == ["start", "stop"]
    t = s.truth
    assert t["grasp_x"].iloc[1] == 1.0 and t["grasp_y"].iloc[1] == 2.0
    assert math.isnan(t["grasp_x"].iloc[5])  # null grasp -> NaN, not a crash
    assert (t["dish_x_mm"] == 1.5).all() and (t["box_y1"] == 3.0).all()
    assert t["keypoints_px"].iloc[3] == [[3.0, 1.0, 2]]
    assert s.metadata[ch.META_CAMERA]["width"] == "64"
    assert s.sim


def test_log_time_is_the_epoch_plus_rig_time(tmp_path):
    epoch = 1_735_689_600 * 10**9  # 2025-01-01T00:00:00Z
    s = read(_write(tmp_path / "s.mcap", epoch_ns=epoch))
    assert s.epoch_ns == epoch
    f = s.frames
    assert f["log_time"].iloc[0] == pd.Timestamp("2025-01-01T00:00:00.1", tz="UTC")
    # rig time recovered from log time is the recorded t, to the nanosecond
    ns = f["image_log_time_ns"].astype("int64")
    assert ((ns - epoch) / 1e9).to_numpy() == pytest.approx(f.index.to_numpy(), abs=1e-9)
    assert (f["image_stamp_ns"] == f["image_log_time_ns"]).all()
    assert s.rig_time(int(ns.iloc[3])) == pytest.approx(f.index[3], abs=1e-9)


def test_a_session_without_a_channel_gets_an_empty_table_with_its_columns(tmp_path):
    w = SessionWriter(tmp_path / "e.mcap")
    w.write(ch.EVENT, 0.0, {"t": 0.0, "kind": "start", "message": ""})
    w.close()
    s = read(tmp_path / "e.mcap")
    assert len(s.events) == 1
    assert s.tilt.empty and "measured_tilt_deg" in s.tilt.columns
    assert s.truth.empty and {"grasp_x", "box_x0", "dish_y_mm"} <= set(s.truth.columns)
    assert s.frames.empty and "image_stamp_ns" in s.frames.columns


def test_an_image_without_its_frame_record_is_still_a_frame(tmp_path):
    w = SessionWriter(tmp_path / "i.mcap")
    w.write_image(1.5, 7, b"abc")
    w.close()
    f = read(tmp_path / "i.mcap", images=True).frames
    assert f["seq"].tolist() == [7] and f.index.tolist() == [1.5]
    assert f["jpeg"].iloc[0] == b"abc" and pd.isna(f["light"].iloc[0])


def test_truncated_session_loads_what_it_holds_and_says_so(tmp_path):
    full = _write(tmp_path / "s.mcap", n=120, flush_every_s=0.2)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.warns(TruncatedSessionWarning, match="truncated"):
        s = read(cut)
    assert s.truncated and s.problem
    whole = read(full)
    n = len(s.frames)
    assert 0 < n < 120
    # what was read is exactly the beginning of the whole session
    pd.testing.assert_frame_equal(s.frames, whole.frames.iloc[:n])
    pd.testing.assert_frame_equal(s.robot, whole.robot.iloc[: len(s.robot)])


def test_read_is_reachable_as_rig_session_read(tmp_path):
    s = rs.read(_write(tmp_path / "s.mcap", n=3))
    assert len(s.frames) == 3


def test_missing_or_foreign_file_is_one_clear_error(tmp_path):
    (tmp_path / "x.mcap").write_text("hello")
    for p, why in ((tmp_path / "none.mcap", "no such"), (tmp_path / "x.mcap", "not an MCAP")):
        r = CliRunner().invoke(main, ["export", str(p), "--to", "csv", str(tmp_path / "o")])
        assert r.exit_code == 1 and why in r.output and "Traceback" not in r.output


def test_export_csv_round_trips(tmp_path):
    src = _write(tmp_path / "s.mcap")
    out = tmp_path / "csv"
    r = CliRunner().invoke(main, ["export", str(src), "--to", "csv", str(out)])
    assert r.exit_code == 0, r.output
    s = read(src)
    for name, df in s.tables().items():
        back = pd.read_csv(out / f"{name}.csv", index_col="t")
        assert len(back) == len(df), name
        assert back.index.to_numpy() == pytest.approx(df.index.to_numpy())
    robot = pd.read_csv(out / "robot.csv", index_col="t")
    assert robot["x_mm"].tolist() == s.robot["x_mm"].tolist()
    truth = pd.read_csv(out / "truth.csv", index_col="t")
    assert json.loads(truth["keypoints_px"].iloc[2]) == [[2.0, 1.0, 2]]
    info = json.loads((out / "metadata.json").read_text())
    assert info["rows"]["frames"] == N and not info["truncated"]
    assert info["metadata"][ch.META_CAMERA]["fps"] == "30"


def test_export_parquet_round_trips(tmp_path):
    pytest.importorskip("pyarrow")
    src = _write(tmp_path / "s.mcap")
    out = tmp_path / "pq"
    r = CliRunner().invoke(main, ["export", str(src), "--to", "parquet", str(out)])
    assert r.exit_code == 0, r.output
    s = read(src)
    for name, df in s.tables().items():
        back = pd.read_parquet(out / f"{name}.parquet")
        pd.testing.assert_index_equal(back.index, df.index)
        assert back.columns.tolist() == df.columns.tolist(), name
    back = pd.read_parquet(out / "truth.parquet")
    assert [list(map(float, p)) for p in back["keypoints_px"].iloc[2]] == [[2.0, 1.0, 2.0]]


def test_export_parquet_without_pyarrow_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    src = _write(tmp_path / "s.mcap", n=2)
    r = CliRunner().invoke(main, ["export", str(src), "--to", "parquet", str(tmp_path / "pq")])
    assert r.exit_code == 1
    assert "rig[parquet]" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "pq").exists()


def test_export_of_a_truncated_session_warns_and_exports_the_rest(tmp_path):
    full = _write(tmp_path / "s.mcap", n=120, flush_every_s=0.2)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the CLI reports it itself, no Python warning
        r = CliRunner().invoke(main, ["export", str(cut), "--to", "csv", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert "truncated" in r.output
    info = json.loads((tmp_path / "o" / "metadata.json").read_text())
    assert info["truncated"] and 0 < info["rows"]["frames"] < 120


def test_export_into_a_folder_that_cannot_be_made_is_one_clear_error(tmp_path):
    src = _write(tmp_path / "s.mcap", n=2)
    (tmp_path / "f").write_text("a file")
    for out in (tmp_path / "f" / "o", Path("/proc/rig-export-test")):
        r = CliRunner().invoke(main, ["export", str(src), "--to", "csv", str(out)])
        assert r.exit_code == 1 and "Traceback" not in r.output, r.output
        assert r.output.startswith(f"Error: {out}") and r.output.count("\n") == 1, r.output
