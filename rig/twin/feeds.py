"""What each emulator physically drives, in the twin world's units.

Each function wires one emulator to a TwinSink: the robot models report their
wheel speed changes in their firmware's units (e-puck2 steps/s, Khepera IV
speed units), converted here with the robots' published wheel geometry, i.e.
the real robot's, not the driver's calibration; GRBL reports its carriage's
physical position; the tilt firmware's fake plant its true pose."""

from __future__ import annotations

from typing import Any

from rig.twin.world import TwinSink


def feed_epuck2(model: Any, sink: TwinSink, name: str) -> None:
    from rig.robots.epuck2.driver import epuck2_units

    k = epuck2_units().mm_s_per_unit
    model.on_speed = lambda t, left, right: sink.wheels(name, t, left * k, right * k)


def feed_khepera4(model: Any, sink: TwinSink, name: str) -> None:
    from rig.robots.khepera4 import codec

    k = codec.mm_s_per_unit()
    model.on_motor = lambda t, left, right: sink.wheels(name, t, left * k, right * k)


def feed_robot(kind: str, model: Any, sink: TwinSink, name: str) -> None:
    (feed_epuck2 if kind == "epuck2" else feed_khepera4)(model, sink, name)


def feed_guide(grbl: Any, sink: TwinSink) -> None:
    grbl.on_position = sink.guide
