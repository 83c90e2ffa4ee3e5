"""Phase-locked switching in whole simulated sweeps, scored against the sim's truth
(which frames really saw one light only), with LEDs whose true latency and jitter
are the sim's own ([sim] led_latency_ms, led_jitter_ms)."""

from __future__ import annotations

import pytest

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import sim_config


def _sweep(tmp_path, frames=300, *, true_ms, jitter_ms, told_ms=None, every_n=1, fps=30, **cam):
    lights = {"latency_ms": true_ms if told_ms is None else told_ms, "every_n_frames": every_n}
    sections = {"lights": lights, "camera": {"fps": fps, **cam}}
    path = sim_config(tmp_path, 320, 180, sections)
    keys = f"led_latency_ms = {true_ms}\nled_jitter_ms = {jitter_ms}\n"
    path.write_text(path.read_text().replace("[sim]\n", "[sim]\n" + keys))
    cfg = load_config(path)
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / "s.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
    finally:
        rig.close()
    r = SessionReader(out)
    frames_meta = {m.data["seq"]: m.data for m in r.records([ch.FRAME])}
    truth = {m.data["seq"]: m.data["light"] for m in r.records([ch.TRUTH])}
    return res, frames_meta, truth, r


def _scores(frames_meta, truth, skip=10):
    seqs = sorted(truth)[skip:]  # the first frames lock the phase
    pure = sum(truth[s] != "mixed" for s in seqs) / len(seqs)
    correct = sum(frames_meta[s]["light"] == truth[s] for s in seqs) / len(seqs)
    return pure, correct


@pytest.mark.parametrize("latency_periods", [0.0, 0.5, 1.0, 2.0, 3.0])
def test_pure_and_correct_at_30fps_for_any_latency_with_2ms_jitter(tmp_path, latency_periods):
    res, meta, truth, _ = _sweep(tmp_path, true_ms=latency_periods * 1000 / 30, jitter_ms=2.0)
    pure, correct = _scores(meta, truth)
    assert pure >= 0.98 and correct >= 0.98, (pure, correct)
    assert res.progress.pairs >= 140


def test_60fps_example_timing_keeps_95_percent(tmp_path):
    _, meta, truth, _ = _sweep(
        tmp_path, true_ms=25.0, jitter_ms=2.0, fps=60, exposure_ms=2, readout_ms=6.5
    )
    pure, correct = _scores(meta, truth)
    assert pure >= 0.95 and correct >= 0.95, (pure, correct)


def test_closed_loop_finds_a_latency_it_was_told_wrong_and_records_it(tmp_path):
    _, meta, truth, r = _sweep(tmp_path, 400, true_ms=20.0, jitter_ms=1.0, told_ms=3.0)
    est = [m.data for m in r.records([ch.LIGHT_ESTIMATE])]
    assert est, "no estimate recorded"
    # the loop only sees switches that spill, so once the aim is inside the gap it
    # closes in slowly: within a third of the 9.9 ms gap here (calibrate: 0.3 ms)
    assert abs(est[-1]["latency_s"] * 1e3 - 20.0) < 3.3
    assert est[0]["latency_s"] < est[-1]["latency_s"]
    assert {"jitter_s", "period_s", "measured_s", "samples"} <= set(est[-1])
    assert est[-1]["period_s"] == pytest.approx(1 / 30, rel=1e-6)
    # once locked, the second half is as good as a calibrated sweep
    half = sorted(truth)[200:]
    assert sum(truth[s] != "mixed" for s in half) / len(half) >= 0.97
    assert sum(meta[s]["light"] == truth[s] for s in half) / len(half) >= 0.97


def test_where_the_timestamps_are_wrong_the_image_wins_and_says_so(tmp_path):
    # told one period too little: every switch lands mid-gap, one frame late, so the
    # timestamps predict the other light for every frame; the image sees the truth
    _, meta, truth, _ = _sweep(tmp_path, 120, true_ms=3 + 1000 / 30, jitter_ms=0.5, told_ms=3.0)
    _, correct = _scores(meta, truth)
    assert correct >= 0.98
    overruled = [m for m in meta.values() if m["light_source"] == "image"]
    assert len(overruled) >= 80
    assert all("switch timestamps said" in m["light_reason"] for m in overruled)
    agreed = [m for m in meta.values() if m["light_source"] == "switch_timestamps"]
    assert all("image agrees" in m["light_reason"] for m in agreed)


def test_too_much_jitter_is_warned_about_with_what_fits(tmp_path):
    res, _, _, reader = _sweep(tmp_path, 300, true_ms=10.0, jitter_ms=4.0)
    (w,) = res.light_warnings
    assert "landed inside a frame" in w and "every_n_frames = " in w and "fps <=" in w
    events = [e for e in reader.records([ch.EVENT]) if e.data["kind"] == "light_timing"]
    assert len(events) == 1


def test_every_n_frames_2_switches_half_as_often(tmp_path):
    _, meta, truth, r = _sweep(tmp_path, 200, true_ms=40.0, jitter_ms=2.0, every_n=2)
    pure, correct = _scores(meta, truth)
    assert pure >= 0.98 and correct >= 0.98, (pure, correct)
    switches = sum(1 for _ in r.records([ch.LIGHTS]))
    assert 90 <= switches <= 110
