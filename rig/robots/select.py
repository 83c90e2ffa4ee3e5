"""Which robot carries which dish: by weight and by size (the robot must hide under it)."""

from __future__ import annotations

from rig.config import Dish, RobotConfig
from rig.robots.kinematics import BODY_RADIUS_MM

PAYLOAD_G = {"epuck2": 150.0, "khepera4": 2000.0}
HIDE_MARGIN_MM = 3.0


class NoRobotForDish(ValueError):
    pass


def fits(dish: Dish, kind: str) -> str | None:
    """None if `kind` can carry `dish`, else the reason it cannot."""
    if dish.weight_g > PAYLOAD_G[kind]:
        return f"{dish.weight_g:g} g is over the {kind}'s {PAYLOAD_G[kind]:g} g payload"
    need = 2 * (BODY_RADIUS_MM[kind] + HIDE_MARGIN_MM)
    if dish.diameter_mm < need:
        return f"a {dish.diameter_mm:g} mm dish does not hide a {kind} (needs ≥ {need:g} mm)"
    return None


def choose_robot(
    dish: Dish, robots: tuple[RobotConfig, ...], tilt: bool | None = None
) -> RobotConfig:
    """Prefer the smallest robot that carries and hides the dish (E-puck2 up to 150 g,
    else Khepera IV); tilting needs the Khepera with the tilt platform.
    tilt=None: tilt if the chosen robot has the platform."""
    reasons = []
    order = {"epuck2": 0, "khepera4": 1}
    for r in sorted(robots, key=lambda r: (order[r.kind], not r.has_tilt)):
        why = fits(dish, r.kind)
        if why is None and tilt and not r.has_tilt:
            why = "it has no tilt platform"
        if why is None:
            return r
        reasons.append(f"{r.name} ({r.kind}): {why}")
    raise NoRobotForDish(f"no configured robot can carry {dish.name!r}: " + "; ".join(reasons))
