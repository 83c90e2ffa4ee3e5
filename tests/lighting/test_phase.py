"""The phase-locked schedule's timing logic, alone (no devices, no clock)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rig.clock import SystemClock
from rig.devices import Frame, Light, LightSwitch
from rig.lighting.phase import (
    CameraTiming,
    FrameClock,
    LatencyTracker,
    PhaseLockedSchedule,
    gap_advice,
    pure_fraction,
    spill_probability,
)
from rig.lighting.schedule import FrameLight

TIMING = CameraTiming(1 / 30, 0.005, 0.0184)  # the example: a 9.93 ms gap


def test_frame_clock_fits_period_and_phase_through_jitter_and_counts_drops():
    rng = np.random.default_rng(3)
    fc = FrameClock(1 / 30)
    true_p, t0 = 1 / 29.97, 100.0
    dropped = []
    seq = 0
    for k in range(200):
        if k in (50, 120, 121):  # the camera drops these (no sequence gap reported)
            continue
        dropped.append(fc.observe(seq, t0 + k * true_p + rng.normal(0, 0.0003)))
        seq += 1
    assert sum(dropped) == 3 and dropped.count(2) == 1 and dropped.count(1) == 1
    assert fc.k == 199
    assert fc.period_s == pytest.approx(true_p, rel=1e-4)
    assert fc.predict(250) == pytest.approx(t0 + 250 * true_p, abs=0.0005)


def test_sequence_gap_counts_as_a_drop_even_on_time():
    fc = FrameClock(0.1)
    assert fc.observe(0, 0.0) == 0
    assert fc.observe(3, 0.1) == 2  # the camera says it skipped two


@pytest.mark.parametrize("latency_periods", [0.0, 0.4, 1.0, 1.7, 3.0])
def test_requests_land_mid_gap_for_any_latency(latency_periods):
    p = TIMING.period_s
    lat = latency_periods * p
    sched = PhaseLockedSchedule(TIMING, 1, LatencyTracker(lat, 0.001), warmup=0)
    sched.start()
    landed: list[tuple[int, float, Light]] = []
    now = 0.0
    for k in range(40):
        t_k = 5.0 + k * p
        now = t_k + TIMING.exposure_s + TIMING.readout_s + 0.001  # frame k delivered
        sched.frame(k, t_k)
        horizon = t_k + p + TIMING.exposure_s + TIMING.readout_s + 0.001
        while (req := sched.next_request(now)) is not None and req.t < horizon:
            sched.sent(req, req.t)
            landed.append((req.frame, req.t + lat, req.light))
            now = req.t
    assert len(landed) >= 30
    for frame, t, light in landed[3:]:
        t_frame = 5.0 + frame * p
        gap_start = t_frame - TIMING.gap_s
        # in the middle of the gap before the frame it is for, with that frame's light
        assert t == pytest.approx((gap_start + t_frame) / 2, abs=1e-6)
        assert light == (Light.WHITE if frame % 2 == 0 else Light.UV)


def test_a_request_too_late_is_given_up_rather_than_sent_into_a_frame():
    sched = PhaseLockedSchedule(TIMING, 1, LatencyTracker(0.0, 0.001), warmup=0)
    sched.start()
    sched.frame(0, 1.0)
    late = 1.0 + TIMING.period_s  # frame 1 already exposing: its switch can't land
    req = sched.next_request(late)
    assert req is not None and req.frame == 3 and req.light == Light.UV
    assert sched.skipped == 1


def test_every_n_frames_switches_once_per_n():
    sched = PhaseLockedSchedule(TIMING, 3, LatencyTracker(0.01, 0.001), warmup=0)
    sched.start()
    sched.frame(0, 0.0)
    frames = []
    now = 0.0
    while (req := sched.next_request(now)) is not None and req.frame < 20:
        sched.sent(req, req.t)
        frames.append((req.frame, req.light))
        now = req.t
    assert frames[:4] == [(3, Light.UV), (6, Light.WHITE), (9, Light.UV), (12, Light.WHITE)]


def test_measurements_pull_the_latency_to_the_truth_and_clip_wild_ones():
    sched = PhaseLockedSchedule(TIMING, 1, LatencyTracker(0.010, 0.001), warmup=0)
    sched.start()
    sched.frame(0, 0.0)
    truth = 0.016
    for _ in range(80):
        req = sched.next_request(0.0 if not sched.issued else sched.issued[-1][0])
        assert req is not None
        sched.sent(req, req.t)
        sched.measured(req.t + truth, req.light)
    assert sched.latency.mean_s == pytest.approx(truth, abs=2e-4)
    before = sched.latency.mean_s
    # a change no request explains (not the light any request switched to) is ignored
    assert sched.measured(sched.issued[-1][0] + 0.5, Light.OFF) is None
    assert sched.latency.mean_s == before


def test_spill_arithmetic():
    assert spill_probability(0.010, 0.0) == 0.0
    assert spill_probability(0.010, 0.002) == pytest.approx(2 * 0.00621, rel=0.01)  # ±2.5σ
    assert spill_probability(-0.001, 0.001) == 1.0
    assert pure_fraction(TIMING, 0.002, 2) > pure_fraction(TIMING, 0.002, 1)


def test_gap_advice_names_what_fits_and_each_fits():
    adv = gap_advice(TIMING, 0.003, 1)
    assert adv is not None and "every_n_frames = " in adv and "exposure_ms <=" in adv
    n = int(adv.split("every_n_frames = ")[2].split(",")[0])
    e = float(adv.split("exposure_ms <= ")[1].split(",")[0]) / 1e3
    fps = float(adv.split("fps <= ")[1]) if "fps <= " in adv else None
    assert pure_fraction(TIMING, 0.003, n) >= 0.98
    assert (
        pure_fraction(CameraTiming(TIMING.period_s, e - 5e-5, TIMING.readout_s), 0.003, 1) >= 0.98
    )
    assert fps is not None
    assert pure_fraction(CameraTiming(1 / (fps - 0.05), 0.005, 0.0184), 0.003, 1) >= 0.98
    assert gap_advice(TIMING, 0.001, 1) is None


class _Hub:
    def __init__(self, clock: SystemClock) -> None:
        self.clock = clock
        self.sent: list[LightSwitch] = []

    def set(self, light: Light) -> LightSwitch:
        sw = LightSwitch(self.clock.now(), light)
        self.sent.append(sw)
        return sw

    def current(self) -> Light:
        return self.sent[-1].light if self.sent else Light.OFF

    def close(self) -> None:
        pass


def test_thread_driver_sends_on_time_and_the_caller_never_waits():
    from rig.sweep.lights import PhaseLockedLights

    clock = SystemClock()
    hub = _Hub(clock)
    timing = CameraTiming(0.05, 0.01, 0.02)  # a 20 ms gap: generous for a loaded machine
    lat = 0.03
    ctl = PhaseLockedLights(
        hub, clock, timing, 1, lat, 0.001, lambda sw: None, None, realtime=True, warmup=0
    )
    ctl.begin()
    t0 = clock.now() + 0.01
    slowest = 0.0
    try:
        for k in range(16):
            t_k = t0 + k * timing.period_s
            time.sleep(max(0.0, t_k + 0.03 - clock.now()))
            frame = Frame(k, t_k, 0.01, 0.02, np.zeros((2, 2, 3), np.uint8))
            a = time.perf_counter()
            ctl.frame_read(frame)
            ctl.after_frame(k, frame, FrameLight("white", ""))
            slowest = max(slowest, time.perf_counter() - a)
    finally:
        ctl.close()
    sent = len(hub.sent)
    time.sleep(0.2)
    assert len(hub.sent) == sent  # nothing goes out once closed (the safe stop follows)
    assert slowest < 0.05  # generous: a shared machine deschedules threads for ms
    late = []
    for sw in hub.sent[1:]:
        k = round((sw.t + lat - t0) / timing.period_s)
        target = t0 + k * timing.period_s - timing.gap_s / 2
        late.append(sw.t + lat - target)
    assert len(late) >= 10
    # a thread's wake-up is late by scheduling noise only (generous: a shared machine)
    assert np.median(late) < 0.004 and min(late) > -0.0005


def test_warm_up_holds_each_light_before_alternating():
    sched = PhaseLockedSchedule(TIMING, 1, LatencyTracker(0.040, 0.001), warmup=4)
    sched.start()
    sched.frame(0, 0.0)
    sched.begin_warmup()
    a = sched.warmup_at
    assert a == 0 + 2 + 2  # beyond what a request sent now can still reach (40 ms ahead)
    lights = [sched.light_for(k).value for k in range(a - 2, a + 11)]
    assert lights == ["white", "uv"] + ["white"] * 4 + ["uv"] * 4 + ["white", "uv", "white"]


class _SlowHub(_Hub):
    def set(self, light: Light) -> LightSwitch:
        time.sleep(0.3)  # a hub that takes its time over a transfer
        return super().set(light)


def test_a_slow_hub_never_holds_up_the_capture_thread():
    from rig.sweep.lights import PhaseLockedLights

    clock = SystemClock()
    hub = _SlowHub(clock)
    timing = CameraTiming(0.05, 0.01, 0.02)
    ctl = PhaseLockedLights(
        hub, clock, timing, 1, 0.0, 0.001, lambda sw: None, None, realtime=True, warmup=0
    )
    ctl.begin()
    t0 = clock.now()
    slowest = 0.0
    try:
        for k in range(12):
            t_k = t0 + k * timing.period_s
            time.sleep(max(0.0, t_k + 0.03 - clock.now()))
            frame = Frame(k, t_k, 0.01, 0.02, np.zeros((2, 2, 3), np.uint8))
            a = time.perf_counter()
            ctl.frame_read(frame)
            ctl.after_frame(k, frame, FrameLight("white", ""))
            slowest = max(slowest, time.perf_counter() - a)
    finally:
        ctl.close()
    assert len(hub.sent) >= 2  # the thread was busy sending all along
    assert slowest < 0.15  # never the 0.3 s of a transfer
