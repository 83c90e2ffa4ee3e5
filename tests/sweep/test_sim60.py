"""examples/sim60.toml end to end: in simulation and against the emulators."""

from __future__ import annotations

import json
import re
import shutil
import threading

from rig.config import load_config
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_real_rig, open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep, timing_warnings
from rig.sweep.steps import Progress
from rig.twin import camera as twin_camera
from tests.simrig import ROOT


def _sim60(tmp_path, patient: bool = False):
    text = (ROOT / "examples" / "sim60.toml").read_text()
    if patient:  # see test_sim60_against_the_emulators
        text = text.replace("[sweep]\n", "[sweep]\nreconnect_s = 600\n")
        text += "\n[health]\nrobot_s = 5\nguide_s = 5\ntilt_s = 5\ncamera_periods = 300\n"
    text = re.sub(r"(?m)^width = \d+", "width = 320", text)
    text = re.sub(r"(?m)^height = \d+", "height = 180", text)
    shutil.copy(ROOT / "examples" / "dishes.toml", tmp_path / "dishes.toml")
    path = tmp_path / "rig60.toml"
    path.write_text(text)
    return load_config(path)


def _labels(out):
    return [m.data["light"] for m in SessionReader(out).records([ch.FRAME])]


def test_sim60_in_simulation(tmp_path):
    cfg = _sim60(tmp_path)
    assert cfg.camera.fps == 60 and timing_warnings(cfg) == []
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / "s.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=240, sim=True)
    finally:
        rig.close()
    truth = [m.data["light"] for m in SessionReader(out).records([ch.TRUTH])]
    labels = _labels(out)
    assert sum(t != "mixed" for t in truth) / len(truth) >= 0.95
    assert sum(a == b for a, b in zip(labels, truth, strict=True)) / len(truth) >= 0.95
    assert res.progress.pairs >= 100


def test_sim60_against_the_emulators(tmp_path, monkeypatch):
    """At 60 fps through the real drivers against the emulators: the frames come on
    the camera's 60 fps clock, each frame is labelled with the light the emulated
    LEDs really lit it with (the twin world's truth, frame by frame), both lights
    alternate, and the sweep's pairs are the pairs those lights made.

    A loaded machine costs frames (the emulated sensor misses frame times: gaps in
    seq; the sweep pauses while the camera's state is older than its limit) and
    lands some switches inside exposures (truly mixed frames); so the sweep runs
    until it has recorded 120 frames, not for 2 s, and the labels and pairs are
    checked against the truth of the same frames rather than against counts that
    only an idle machine reaches (2 s of it under load gave 27 frames, 4 pairs).
    Under a load of 40 the emulated sensor, starved of CPU, sent no frame for over
    2 s (the twin camera driver's read timeout), the sweep paused on most frames (a
    frame read later than 3 periods after its exposure is not recorded, `[health]`)
    and then gave up (an outage past `[sweep] reconnect_s`). A camera that slow
    would be broken on a rig; an emulator sharing a loaded machine is not, and how
    the sweep copes with a late or dead camera is what the outage tests prove, not
    this one: here all of them are patient."""
    monkeypatch.setattr(twin_camera, "READ_TIMEOUT_S", 60.0)
    cfg = _sim60(tmp_path, patient=True)
    assert cfg.sweep.reconnect_s == 600 and cfg.health.camera_periods == 300
    truth_file = tmp_path / "truth.jsonl"
    with EmulatedRig(cfg, tmp_path, truth=truth_file) as em:
        path = tmp_path / "emulated60.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        ecfg = load_config(path)
        d = ecfg.catalog.get("sauce-dish")
        robot = choose_robot(d, ecfg.robots)
        rig = open_real_rig(ecfg, robot, use_tilt=False)
        out = tmp_path / "e.mcap"
        enough = threading.Event()  # 120 frames recorded (outages record none)

        def recorded(p: Progress) -> None:
            if p.frames >= 120:
                enough.set()

        try:
            res = run_sweep(rig, ecfg, d, robot, out, seconds=600.0, stop=enough, progress=recorded)
        finally:
            problems = rig.close()
    assert problems == [] and res.stopped_by == "interrupt"  # by `enough`, not the cap
    frames = [m.data for m in SessionReader(out).records([ch.FRAME])]
    assert len(frames) == 120
    # the camera's own clock runs at 60 fps: every stamp on its grid, in order
    ticks = [(f["t"] - frames[0]["t"]) * 60 for f in frames]
    assert all(abs(k - round(k)) < 0.01 for k in ticks)
    steps = [round(k) for k in ticks]
    assert steps == sorted(set(steps))
    truth = {}
    for line in truth_file.read_text().splitlines():
        row = json.loads(line)
        truth[row["t"]] = row["light"]
    lit = [truth[f["t"]] for f in frames]
    labels = [f["light"] for f in frames]
    # the emulated LEDs follow the real driver's switching, and the sweep knows how
    assert sum(a == b for a, b in zip(labels, lit, strict=True)) >= 0.95 * len(frames)
    pure = [x for x in lit if x in ("white", "uv")]
    assert pure.count("white") >= len(pure) // 4 and pure.count("uv") >= len(pure) // 4
    # pairs as the true lights make them (a white frame next to a UV one, never across
    # a frame the camera dropped)
    made = Progress()
    for f, x in zip(frames, lit, strict=True):
        made.count(x, f["dropped_before"])
    assert made.pairs > 0 and abs(res.progress.pairs - made.pairs) <= 0.05 * made.pairs + 1
