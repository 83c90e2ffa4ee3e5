"""The emulators share one twin world, and a real-time sweep through the real
drivers closes the loop on it: real transports throughout (TCP, ptys, the tilt
firmware's process, the fake USB backend, the twin world's own process).

Expectations come from kinematics and the pinhole model, not from the renderer:
a dish of rim radius R whose rim plane is at z0, seen from height H, spans an
image radius between fx·R/(H − z0) and fx·R/(H − z0 − h) (its widest ring lies
somewhere on its height h), and a translation by dx moves its box centre by
fx·dx/(H − z) for the same z range."""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.clock import SystemClock
from rig.config import load_config
from rig.devices import DeviceError, Light
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_device, open_real_rig
from rig.robots.select import choose_robot, dish_base_z_mm
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from rig.twin.bus import TwinLink
from tests.simrig import sim_config

DISH = "soup-bowl"  # on the Khepera IV, riding the tilt platform


def _read_truth(path: Path) -> dict[float, dict]:
    out = {}
    for line in path.read_text().splitlines():
        d = json.loads(line)
        out[d["t"]] = d
    return out


class Twin:
    def __init__(self, tmp: Path, separate: bool = False, dish: str = DISH) -> None:
        cfg = load_config(sim_config(tmp, 320, 180, {"guide": {"speed_mm_s": 60, "microsteps": 8}}))
        self.truth = tmp / "truth.jsonl"
        self.em = EmulatedRig(cfg, tmp, separate=separate, dish=dish, truth=self.truth)
        self.em.start()
        path = tmp / "emulated.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, self.em.urls, catalog=cfg.catalog.path))
        self.cfg = load_config(path)
        self.dish = self.cfg.catalog.get(dish)
        self.robot = choose_robot(self.dish, self.cfg.robots)
        self.clock = SystemClock()

    def open(self, kind: str):
        sections = {"camera": self.cfg.camera, "guide": self.cfg.guide, "lights": self.cfg.lights}
        if kind == "robot":
            return open_device(self.robot.kind, self.robot, self.clock)
        if kind == "tilt":
            return open_device("tilt", self.cfg.tilt, self.clock)
        return open_device(kind, sections[kind], self.clock)

    def latest(self, camera, seconds: float = 0.3) -> dict:
        """The truth of the newest frame read over `seconds`."""
        end = time.monotonic() + seconds
        frame = camera.read()
        while time.monotonic() < end:
            frame = camera.read()
        for _ in range(50):  # the sensor writes the truth before it sends the frame
            truth = _read_truth(self.truth).get(frame.t)
            if truth is not None:
                return truth
            time.sleep(0.01)
        raise AssertionError(f"no truth for the frame at t={frame.t}")

    def state(self):
        link = TwinLink(self.cfg.camera.url)
        try:
            return link.state()
        finally:
            link.close()

    def geometry(self, camera_height_mm: float) -> tuple[float, float, float]:
        """fx, and the distances from the camera to the dish's rim and top planes."""
        fx = self.cfg.camera.intrinsics().fx
        z0 = dish_base_z_mm(self.dish, self.robot.kind, self.robot.has_tilt)
        return fx, camera_height_mm - z0, camera_height_mm - z0 - self.dish.height_mm

    def close(self) -> None:
        self.em.close()


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    t = Twin(tmp_path_factory.mktemp("twin"))
    yield t
    t.close()


def _radius_px(truth: dict) -> float:
    x0, y0, x1, y1 = truth["box_px"]
    return ((x1 - x0) + (y1 - y0)) / 4


def test_wheel_commands_move_the_dish_as_kinematics_and_intrinsics_say(twin):
    camera, robot = twin.open("camera"), twin.open("robot")
    try:
        before, odo0 = twin.latest(camera), robot.state()
        for _ in range(10):  # refreshed, as the driver's dead-man timer wants
            robot.set_wheel_speeds(60.0, 60.0)
            time.sleep(0.1)
        robot.stop()
        time.sleep(0.3)
        after, odo1 = twin.latest(camera), robot.state()
    finally:
        robot.close()
        camera.close()
    assert odo1.left_mm_s == 0 and odo1.right_mm_s == 0
    dx = after["dish_xy_mm"][0] - before["dish_xy_mm"][0]
    dy = after["dish_xy_mm"][1] - before["dish_xy_mm"][1]
    travel = ((odo1.left_mm - odo0.left_mm) + (odo1.right_mm - odo0.right_mm)) / 2
    # heading 0 drives along +x; the world moved the dish by what the wheels turned
    assert 40 < dx < 90 and abs(dy) < 0.5
    assert dx == pytest.approx(travel, abs=1.0)
    assert after["heading_deg"] == pytest.approx(before["heading_deg"], abs=0.1)
    fx, d_rim, d_top = twin.geometry(after["camera_height_mm"])
    du = after["centre_px"][0] - before["centre_px"][0]
    dv = after["centre_px"][1] - before["centre_px"][1]
    assert fx * dx / d_rim - 0.5 <= du <= fx * dx / d_top + 0.5
    assert abs(dv) < 0.5


def _park(guide, timeout_s: float = 20.0) -> None:
    """Back at the bottom, and there before the port closes: closing holds the
    carriage where it is, and the next connection (a reset: the emulated GRBL, like
    the real one without homing, counts from wherever the carriage stands) would
    take that for z = 0, so every later test's camera would be higher than its
    driver believes (a 100 mm error scales every camera fix by a quarter)."""
    guide.move_to(0.0)
    deadline = time.monotonic() + timeout_s
    while abs(guide.state().z_mm) > 0.01 or guide.state().status != "Idle":
        assert time.monotonic() < deadline, guide.state()
        time.sleep(0.05)


def test_the_guide_sets_the_camera_height_and_so_the_apparent_radius(twin):
    camera, guide = twin.open("camera"), twin.open("guide")
    radii, heights = [], []
    try:
        for z in (0.0, 100.0):
            guide.move_to(z)
            deadline = time.monotonic() + 15
            while abs(guide.state().z_mm - z) > 0.01 or guide.state().status != "Idle":
                assert time.monotonic() < deadline, guide.state()
                time.sleep(0.05)
            truth = twin.latest(camera)
            assert truth["camera_height_mm"] == pytest.approx(
                twin.cfg.guide.height_at_zero_mm + guide.state().z_mm, abs=0.1
            )
            radii.append(_radius_px(truth))
            heights.append(truth["camera_height_mm"])
    finally:
        _park(guide)
        guide.close()
        camera.close()
    R = twin.dish.diameter_mm / 2
    for r, h in zip(radii, heights, strict=True):
        fx, d_rim, d_top = twin.geometry(h)
        assert fx * R / d_rim - 1.0 <= r <= fx * R / d_top + 1.0
    # higher camera, smaller dish: by the ratio of the distances, whichever ring is widest
    _, rim0, top0 = twin.geometry(heights[0])
    _, rim1, top1 = twin.geometry(heights[1])
    assert (
        min(rim1 / rim0, top1 / top0) - 0.02
        <= radii[0] / radii[1]
        <= max(rim1 / rim0, top1 / top0) + 0.02
    )


def test_the_firmware_fake_servos_tilt_the_platform(twin):
    tilt = twin.open("tilt")
    try:
        tilt.set_tilt(10.0, 90.0)
        deadline = time.monotonic() + 5
        while abs(twin.state().tilt_deg - 10.0) > 0.3:
            assert time.monotonic() < deadline, twin.state()
            time.sleep(0.05)
        time.sleep(0.3)
        s = twin.state()
        measured = tilt.state()
    finally:
        tilt.close()  # levels
    assert s.tilt_deg == pytest.approx(10.0, abs=0.3)
    # the platform turns with the robot: its direction on the arena adds the heading
    assert (s.tilt_direction_deg - (90.0 + s.heading_deg) + 180) % 360 - 180 == pytest.approx(
        0.0, abs=1.0
    )
    assert measured.measured_tilt_deg == pytest.approx(s.tilt_deg, abs=1.5)  # its own IMU agrees
    deadline = time.monotonic() + 5
    while twin.state().tilt_deg > 0.1:
        assert time.monotonic() < deadline, "the platform did not level in the twin world"
        time.sleep(0.05)


def test_the_hub_ports_light_the_scene(twin):
    camera, lights = twin.open("camera"), twin.open("lights")
    seen = {}
    try:
        assert camera.watch_lights(lights)
        for light in (Light.UV, Light.WHITE, Light.OFF):
            lights.set(light)
            time.sleep(0.15)  # past the LEDs' latency
            truth = twin.latest(camera, 0.15)
            frame = camera.read()
            seen[light] = (truth["light"], frame.image.reshape(-1, 3).mean(0))
    finally:
        lights.close()
        camera.close()
    assert [seen[lt][0] for lt in (Light.UV, Light.WHITE, Light.OFF)] == ["uv", "white", "dark"]
    (b_uv, _, r_uv), white, dark = seen[Light.UV][1], seen[Light.WHITE][1], seen[Light.OFF][1]
    assert b_uv > r_uv  # the violet cast of the UV LEDs
    assert dark.mean() < 0.25 * white.mean()


def test_a_real_time_sweep_tracks_the_dish_where_the_emulated_robot_put_it(twin, tmp_path):
    rig = open_real_rig(twin.cfg, twin.robot, use_tilt=True)
    out = tmp_path / "closed.mcap"
    try:
        run_sweep(rig, twin.cfg, twin.dish, twin.robot, out, seconds=3.0)
    finally:
        problems = rig.close()
    assert problems == []
    r = SessionReader(out)
    frame_t = {m.data["seq"]: m.data["t"] for m in r.records([ch.FRAME])}
    # each tracked frame's own truth line: by its seq's exact stamp, from the sweep's
    # camera (the file holds every camera's frames since `rig emulate` started)
    truth = {d["t"]: d for d in _truth_of_camera(_read_truth(twin.truth), list(frame_t.values()))}
    errors, moved = [], []
    for m in r.records([ch.TRACK]):
        d = m.data
        if not d["found"]:
            continue
        tr = truth[frame_t[d["seq"]]]
        u, v = d["centre_px"]
        errors.append(((u - tr["centre_px"][0]) ** 2 + (v - tr["centre_px"][1]) ** 2) ** 0.5)
        moved.append((*tr["dish_xy_mm"], tr["heading_deg"]))
    assert len(errors) >= 5, "the tracker found the dish in the sweep's white frames"
    assert statistics.median(errors) < 1.5
    assert sorted(errors)[int(0.9 * (len(errors) - 1))] < 3.0, sorted(errors)
    # ...and the dish it found was moving: the sweep drove the emulated robot (or
    # turned it on the spot towards its first goal: the dish rides on its centre)
    (x0, y0, h0), (x1, y1, h1) = moved[0], moved[-1]
    turned = abs(math.remainder(h1 - h0, 360.0))
    assert math.hypot(x1 - x0, y1 - y0) > 5.0 or turned > 10.0, moved


def _truth_of_camera(truth: dict[float, dict], frame_ts: list[float]) -> list[dict]:
    """The truth lines of the camera that delivered these frames, in time order."""
    cams = {truth[t]["camera"] for t in frame_ts if t in truth}
    assert len(cams) == 1, "every recorded frame has its truth line, from one camera"
    cam = cams.pop()
    return sorted((d for d in truth.values() if d["camera"] == cam), key=lambda d: d["t"])


def test_a_sweep_that_starts_where_odometry_does_not_assume_re_anchors_on_the_camera(tmp_path):
    """The robot was moved and turned before the sweep (by hand, or by an earlier
    sweep: the world keeps it where it was left), so the sweep's odometry starts
    from the wrong corner and heading. The camera fixes agree with each other, not
    with that start: the pose filter moves to them, uses the fixes from then on, and
    the fused pose follows the twin's truth; the sweep's coverage, counted by the
    fused pose, is the coverage the truth gives."""
    from rig.coverage import PoseSample, SweepEstimate, spec_from_config

    t = Twin(tmp_path)
    try:
        robot = t.open("robot")
        try:
            for left, right, n in ((60.0, 60.0, 12), (-40.0, 40.0, 6)):  # forward, then turn
                for _ in range(n):
                    robot.set_wheel_speeds(left, right)
                    time.sleep(0.1)
            robot.stop()
            time.sleep(0.3)
        finally:
            robot.close()
        s0 = t.state()
        assert s0.x_mm > -140 and abs(s0.heading_deg) > 20  # the corner is (-165, -75), 0°
        rig = open_real_rig(t.cfg, t.robot, use_tilt=True)
        out = tmp_path / "moved.mcap"
        try:
            run_sweep(rig, t.cfg, t.dish, t.robot, out, seconds=4.0)
        finally:
            problems = rig.close()
        assert problems == []
        r = SessionReader(out)
        frames = [m.data for m in r.records([ch.FRAME])]
        truth = _truth_of_camera(_read_truth(t.truth), [f["t"] for f in frames])
    finally:
        t.close()
    tracks = [m.data for m in r.records([ch.TRACK]) if m.data["found"]]
    used = [d["used"] for d in tracks]
    assert len(used) >= 10
    first = used.index(True)
    assert first <= 8, f"the first {first} fixes rejected: no anchor on consistent fixes"
    assert sum(used[first:]) >= len(used[first:]) - 2, used  # ...and used from then on
    # the fused pose against the truth of the world at the same rig time (the
    # state's own time: mid-exposure plus however late the sensor sampled it)
    span = (frames[0]["exposure_s"] + frames[0]["readout_s"]) / 2
    tt = [d["t"] + span + d["sampled_late_s"] for d in truth]
    tx = [d["dish_xy_mm"][0] for d in truth]
    ty = [d["dish_xy_mm"][1] for d in truth]
    settled = tracks[first]["t"] + 0.5
    errors = [
        math.hypot(f["x_mm"] - np.interp(f["t"], tt, tx), f["y_mm"] - np.interp(f["t"], tt, ty))
        for f in (m.data for m in r.records([ch.FUSED]))
        if settled <= f["t"] <= tt[-1]
    ]
    assert len(errors) >= 30
    assert max(errors) < 5.0, max(errors)
    # coverage as the sweep counts it (its fused pose, rig inspect's figure) against
    # the same count from the truth of each recorded frame, from the anchor on (the
    # frames before it were counted where odometry believed the robot was)
    spec = spec_from_config(t.cfg, t.dish, t.robot.kind, True)
    by_t = {d["t"]: d for d in truth}
    fused = [(m.data["t"], m.data) for m in r.records([ch.FUSED])]
    sweep_est, truth_est = SweepEstimate(spec), SweepEstimate(spec)
    for f in (f for f in frames if f["t"] > tracks[first]["t"]):
        d = by_t[f["t"]]
        fz = max((x for x in fused if x[0] <= f["t"] + span), key=lambda x: x[0], default=fused[0])[
            1
        ]
        tilt = (d["tilt_deg"], d["tilt_direction_deg"])
        h = d["camera_height_mm"]
        hd = math.radians(d["heading_deg"])
        x, y = d["dish_xy_mm"]
        truth_est.frame(f["light"], PoseSample(x, y, hd, h, *tilt))
        fx, fy = fz["x_mm"], fz["y_mm"]
        sweep_est.frame(f["light"], PoseSample(fx, fy, math.radians(fz["heading_deg"]), h, *tilt))
    a, b = sweep_est.count, truth_est.count
    assert b.n >= 8  # unique pairs (fewer on a loaded machine: frames are lost)
    agree = int(np.minimum(a.counts, b.counts).sum())
    fa, fb = a.figures(), b.figures()
    why = f"{agree} of {b.n} pairs in the same bin; sweep {fa}, truth {fb}"
    assert agree >= 0.8 * b.n, why  # the same bins, up to a cell edge here and there
    assert abs(fa.view - fb.view) <= 0.05, why
    assert fa.path == pytest.approx(fb.path, abs=0.05), why


def test_separate_emulator_processes_move_the_same_world(tmp_path):
    twin = Twin(tmp_path, separate=True, dish="sauce-dish")  # the e-puck2, its own process
    try:
        assert twin.robot.kind == "epuck2"
        robot, guide = twin.open("robot"), twin.open("guide")
        try:
            s0, odo0 = twin.state(), robot.state()
            guide.move_to(20.0)
            for _ in range(8):
                robot.set_wheel_speeds(40.0, 40.0)
                time.sleep(0.1)
            robot.stop()
            deadline = time.monotonic() + 10
            while guide.state().status != "Idle" or guide.state().z_mm < 19.99:
                assert time.monotonic() < deadline
                time.sleep(0.05)
            time.sleep(0.2)
            s1, odo1 = twin.state(), robot.state()
        finally:
            robot.close()
            guide.close()
    finally:
        twin.close()
    travel = ((odo1.left_mm - odo0.left_mm) + (odo1.right_mm - odo0.right_mm)) / 2
    assert travel > 15
    assert s1.x_mm - s0.x_mm == pytest.approx(travel, abs=1.0)
    assert s1.camera_height_mm - s0.camera_height_mm == pytest.approx(20.0, abs=0.1)


def test_a_camera_url_without_a_twin_world_is_one_clear_error(tmp_path):
    cfg = load_config(sim_config(tmp_path))
    from dataclasses import replace

    from rig.camera import open_camera

    with pytest.raises(DeviceError, match="rig emulate"):
        open_camera(replace(cfg.camera, url="twin://127.0.0.1:9"))
    with pytest.raises(DeviceError, match="unknown option"):
        open_camera(replace(cfg.camera, url="twin://127.0.0.1:9?fps=3"))


def test_emulate_help_names_the_truth_record():
    r = CliRunner().invoke(main, ["emulate", "--help"])
    assert r.exit_code == 0
    assert "--truth" in r.output and "docs/emulate.md" in r.output and "--dish" in r.output


def _world(tmp: Path, **sim):
    from rig.twin.world import LiveWorld
    from tests.simrig import small_config

    cfg = load_config(small_config(tmp, **sim))
    dish = cfg.catalog.get("sauce-dish")
    return LiveWorld(cfg, dish, choose_robot(dish, cfg.robots), now=lambda: 0.0)


def test_the_world_integrates_each_reported_wheel_speed_from_its_own_time(tmp_path):
    w = _world(tmp_path)
    name, axle = w.robot.name, w.world.axle_mm
    s0 = w.state(0.0)
    w.wheels(name, 1.0, 50.0, 50.0)
    w.wheels("another-robot", 1.5, -80.0, 80.0)  # carries no dish: moves nothing seen
    w.wheels(name, 2.0, 0.0, 0.0)
    s1 = w.state(3.0)
    assert s1.x_mm - s0.x_mm == pytest.approx(50.0, abs=1e-9) and s1.y_mm == s0.y_mm
    w.wheels(name, 3.0, -10.0, 10.0)  # turning on the spot, CCW seen from above
    w.wheels(name, 4.0, 0.0, 0.0)
    s2 = w.state(5.0)
    assert s2.heading_deg - s1.heading_deg == pytest.approx(math.degrees(20.0 / axle), abs=1e-6)
    assert (s2.x_mm, s2.y_mm) == pytest.approx((s1.x_mm, s1.y_mm), abs=1e-9)
    w.guide(5.0, 123.0)
    assert w.state(5.0).camera_height_mm == w.cfg.guide.height_at_zero_mm + 123.0


def test_with_wheel_slip_the_dish_moves_by_the_slipping_wheels_not_the_odometry(tmp_path):
    w = _world(tmp_path, wheel_slip=0.05)
    s0 = w.state(0.0)
    w.wheels(w.robot.name, 0.0, 40.0, 40.0)
    s1 = w.state(5.0)
    travelled = math.hypot(s1.x_mm - s0.x_mm, s1.y_mm - s0.y_mm)
    assert travelled != pytest.approx(200.0, abs=0.5)  # the wheels slipped...
    assert travelled == pytest.approx(200.0, rel=0.25)  # ...by a few per cent
    assert s1.heading_deg != pytest.approx(0.0, abs=0.01)  # unequally: the heading drifts


def test_rig_emulate_then_rig_sweep_close_the_loop_from_the_command_line(tmp_path):
    import subprocess
    import sys

    from tests.simrig import small_config

    config, emulated, truth = small_config(tmp_path), tmp_path / "E.toml", tmp_path / "t.jsonl"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "emulate",
            "--config",
            str(config),
            "--write",
            str(emulated),
            "--dish",
            "sauce-dish",
            "--truth",
            str(truth),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if line.startswith("config written"):
                break
        out = tmp_path / "s.mcap"
        r = CliRunner().invoke(
            main,
            [
                "sweep",
                "--config",
                str(emulated),
                "--dish",
                "sauce-dish",
                "--seconds",
                "2",
                "--out",
                str(out),
            ],
        )
        assert r.exit_code == 0, r.output
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0
    frames = [m.data["t"] for m in SessionReader(out).records([ch.FRAME])]
    seen = _read_truth(truth)
    assert len(frames) >= 20 and all(t in seen for t in frames)  # every frame has its truth
    xy = [seen[t]["dish_xy_mm"] for t in frames]
    assert math.dist(xy[0], xy[-1]) > 5.0  # the sweep's wheel commands moved the dish


def test_a_moment_already_passed_gets_that_moments_state_not_the_present(tmp_path):
    """A sensor woken late asks for its mid-exposure after another emulator's report
    has carried the world on: it gets the world as it was then, the same as a world
    never carried past it."""
    late, fresh = _world(tmp_path / "a"), _world(tmp_path / "b")
    for w in (late, fresh):
        w.wheels(w.robot.name, 1.0, 50.0, 30.0)  # an arc
        w.guide(1.0, 40.0)
    late.guide(1.2, 45.0)
    late.wheels(late.robot.name, 1.3, 0.0, 0.0)  # reported after the moment asked for
    past = late.state(1.1234)
    now = fresh.state(1.1234)
    assert past.t == now.t == 1.1234
    assert math.hypot(past.x_mm - now.x_mm, past.y_mm - now.y_mm) < 0.01
    assert past.heading_deg == pytest.approx(now.heading_deg, abs=1e-3)
    assert past.camera_height_mm == now.camera_height_mm == fresh.cfg.guide.height_at_zero_mm + 40
    assert (past.left_mm_s, past.right_mm_s) == (50.0, 30.0)  # the speeds in effect then
    assert late.state(1.4).t == pytest.approx(1.4)  # ...and the present moves on from the latest
    assert late.state(1.25).left_mm_s == 50.0 and late.state(1.35).left_mm_s == 0.0
