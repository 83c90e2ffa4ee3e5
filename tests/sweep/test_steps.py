"""Each step of the capture loop alone, with hand-made devices."""

from __future__ import annotations

from typing import Any

import numpy as np

from rig.clock import SimClock
from rig.devices import Frame, GuideState, Light, LightSwitch, RobotState, TiltState
from rig.lighting.schedule import FrameLight, SwitchLog
from rig.robots.kinematics import Pose
from rig.session import channels as ch
from rig.sweep.lights import FrameLockedLights
from rig.sweep.record import SessionLog
from rig.sweep.steps import Progress, Snapshot, label_frame


def _frame(seq: int, t: float) -> Frame:
    return Frame(seq, t, 0.005, 0.018, np.zeros((4, 6, 3), np.uint8))


def test_progress_pairs_each_frame_at_most_once():
    p = Progress()
    for label in ["white", "uv", "uv", "white", "white", "mixed", "uv", "dark", "uv", "white"]:
        p.count(label)
    # (w,u) (u,w) then mixed breaks, (u) dark breaks, (u,w)
    assert p.pairs == 3
    assert p.frames == 10
    assert p.by_light == {"white": 4, "uv": 4, "mixed": 1, "dark": 1}


def test_label_reads_the_switch_log_over_the_exposure_window():
    log = SwitchLog(latency_s=0.003)
    log.add(0.0, Light.WHITE)
    log.add(0.040, Light.UV)  # effective at 0.043
    assert label_frame(_frame(0, 0.010), log).label == "white"
    assert label_frame(_frame(1, 0.030), log).label == "mixed"  # 0.030 .. 0.053
    assert label_frame(_frame(2, 0.050), log).label == "uv"


class _Lights:
    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.calls: list[Light] = []

    def set(self, light: Light) -> LightSwitch:
        self.calls.append(light)
        return LightSwitch(self.clock.now(), light)

    def current(self) -> Light:
        return self.calls[-1] if self.calls else Light.OFF

    def close(self) -> None:
        pass


def test_frame_locked_lights_request_only_changes_for_the_next_frame():
    clock = SimClock()
    hub = _Lights(clock)
    seen: list[LightSwitch] = []
    lights = FrameLockedLights(hub, every_n_frames=2, latency_s=0.004, on_switch=seen.append)
    lights.begin()
    for i in range(6):
        clock.sleep(1 / 30)
        lights.after_frame(i, _frame(i, clock.now()))
    # frames 0,1 white, 2,3 uv, 4,5 white, 6 uv: switches before 0, after 1, 3 and 5
    assert hub.calls == [Light.WHITE, Light.UV, Light.WHITE, Light.UV]
    assert [s.light for s in seen] == hub.calls
    assert lights.switches.latency_s == 0.004
    assert lights.switches.light_at(seen[1].t + 0.0041) is Light.UV
    assert lights.switches.light_at(seen[1].t + 0.0039) is Light.WHITE


class _Recorder:
    def __init__(self) -> None:
        self.items: list[tuple[str, Any]] = []

    def message(self, topic: str, t: float, data: Any) -> None:
        self.items.append((topic, dict(data)))

    def image(self, seq: int, t: float, image: Any) -> None:
        self.items.append(("image", seq))


def test_record_writes_states_before_their_frame_then_image_then_truth():
    rec = _Recorder()
    log = SessionLog(
        rec,  # type: ignore[arg-type]
        SimClock(),
        "k4",
        "khepera4",
        400.0,
        truth=lambda seq: {"seq": seq},
    )
    snap = Snapshot(
        RobotState(1.0, 10.0, 12.0, 50.0, 55.0, 7.4),
        Pose(100.0, 200.0, 30.0),
        GuideState(1.0, 25.0, "Run"),
        TiltState(1.0, 5.0, 90.0, 4.9, 91.0),
    )
    log.frame(_frame(7, 1.0), FrameLight("uv", "uv throughout"), snap)
    topics = [t for t, _ in rec.items]
    assert topics == [ch.ROBOT, ch.GUIDE, ch.TILT, ch.FRAME, "image", ch.TRUTH]
    robot, guide, _, frame = (d for _, d in rec.items[:4])
    assert (robot["x_mm"], robot["y_mm"], robot["robot"]) == (100.0, 200.0, "k4")
    assert guide["camera_height_mm"] == 425.0
    assert (frame["seq"], frame["light"], frame["width"], frame["height"]) == (7, "uv", 6, 4)
    assert rec.items[-1] == (ch.TRUTH, {"seq": 7})
