"""Rolling-shutter row weights: the event search is a shortcut, not a change."""

from __future__ import annotations

import math

import numpy as np

from rig.clock import SimClock
from rig.config import load_config
from rig.devices import Light
from rig.robots.select import choose_robot
from rig.sim.world import LightEvent, TwinWorld
from tests.simrig import small_config


def _every_event(world: TwinWorld, t0: float, exposure: float, readout: float, rows: int):  # type: ignore[no-untyped-def]
    """The weights from a scan of every light event (the definition)."""
    start = t0 + np.arange(rows) * (readout / rows)
    end = start + exposure
    out: dict[Light, np.ndarray] = {}
    ev = world.light_events
    for i, e in enumerate(ev):
        s1 = ev[i + 1].t_effective if i + 1 < len(ev) else math.inf
        ov = np.clip(np.minimum(end, s1) - np.maximum(start, e.t_effective), 0, None) / exposure
        if np.any(ov > 0):
            out[e.light] = out.get(e.light, 0) + ov
    return out


def test_row_weights_equal_a_scan_of_every_event(tmp_path):
    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get("sauce-dish")
    world = TwinWorld(cfg, d, choose_robot(d, cfg.robots), SimClock())
    rng = np.random.default_rng(2)
    t = 0.0
    for _ in range(400):  # switches at random gaps, some at the same instant
        t += float(rng.choice([0.0, rng.exponential(0.01)]))
        world.light_events.append(LightEvent(t, Light(rng.choice(["white", "uv", "off"]))))
    for t0 in rng.uniform(-0.05, t + 0.05, 300):
        got = world.row_weights(t0, 0.005, 0.0184, 90)
        want = _every_event(world, t0, 0.005, 0.0184, 90)
        assert got.keys() == want.keys()
        assert all(np.array_equal(got[k], want[k]) for k in want)
