"""The fault suite's own arithmetic: frames missing from a session are either
reported by the sweep (outage `resume` events count them) or unaccounted, and
an outage at the very start of a sweep must not be subtracted from a span that
never held its frames. Checked on a real session: a simulated sweep whose robot
reports stale states from its first frame, and again later, so the real outage
control pauses, counts and resumes (rig.sweep.outage)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.faults.harness import NOT_RECORDED, skipped_in_span, stream_of, unaccounted
from tests.simrig import sim_config


class StaleRobot:
    """The simulated robot, whose state is a second old on the given calls (a link
    that stalled): stale past the robot's health limit, so those frames pause."""

    def __init__(self, inner: Any, stale: set[int]) -> None:
        self._inner = inner
        self._stale = stale
        self.calls = 0

    def state(self) -> Any:
        s = self._inner.state()
        self.calls += 1
        return replace(s, t=s.t - 1.0) if self.calls in self._stale else s

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def _session(tmp: Path, stale: set[int]) -> list[tuple[str, dict[str, Any]]]:
    cfg = load_config(sim_config(tmp, 160, 90))
    dish = cfg.catalog.get("sauce-dish")
    robot = choose_robot(dish, cfg.robots)
    rig = open_sim_rig(cfg, dish, robot, use_tilt=True)
    rig.robot = StaleRobot(rig.robot, stale)  # type: ignore[assignment]
    out = tmp / "s.mcap"
    try:
        run_sweep(rig, cfg, dish, robot, out, frames=60, sim=True, track=False)
    finally:
        rig.close()
    return stream_of(out)


def test_an_outage_at_the_very_start_is_not_subtracted_from_the_recorded_span(tmp_path):
    # the first snapshots stale (the sweep's very first frames), and a stall mid-sweep
    stream = _session(tmp_path, set(range(1, 6)) | set(range(30, 34)))
    frames = [d for topic, d in stream if topic == ch.FRAME]
    resumes = [d for topic, d in stream if topic == ch.EVENT and d["kind"] == "resume"]
    counts = [int(NOT_RECORDED.search(d["message"]).group(1)) for d in resumes]  # type: ignore[union-attr]
    assert len(counts) == 2 and all(n > 0 for n in counts), counts
    end = frames[-1]["t"] + 1.0
    # the first outage's frames came before the first recorded one: its seq is past them
    assert frames[0]["seq"] >= counts[0]
    assert skipped_in_span(stream, end) == counts[1]  # only the one inside the span
    assert unaccounted(stream, end) == 0
    # ... where subtracting every reported count would have found frames "extra"
    seqs = [f["seq"] for f in frames]
    assert seqs[-1] - seqs[0] + 1 - len(seqs) - sum(counts) == -counts[0]


def test_a_frame_lost_silently_is_unaccounted(tmp_path):
    stream = _session(tmp_path, set(range(1, 6)))
    frames = [i for i, (topic, _) in enumerate(stream) if topic == ch.FRAME]
    end = stream[frames[-1]][1]["t"] + 1.0
    assert unaccounted(stream, end) == 0
    after = stream[frames[11]][1]
    del stream[frames[10]]  # one frame the sweep never said it skipped
    assert unaccounted(stream, end) == 1
    after["dropped_before"] = (after.get("dropped_before") or 0) + 1  # ...or the camera lost
    assert unaccounted(stream, end) == 0
