"""Click parameter types shared by the commands."""

from __future__ import annotations

import math
from typing import Any

import click


class PositiveFinite(click.ParamType):
    """A float that is finite and above `min`: click's FloatRange lets nan and inf
    through (every comparison with nan is false), and `--seconds nan` then runs
    without end."""

    name = "seconds"

    def __init__(self, min: float = 0.0, unit: str = "") -> None:
        self.min = min
        self.unit = unit

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if v <= self.min:
            self.fail(f"{value!r} must be greater than {self.min:g}{self.unit}", param, ctx)
        return v
