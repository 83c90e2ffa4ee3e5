"""Which robot carries which dish: by weight and by size (the robot must hide under it)."""

from __future__ import annotations

import math

from rig.config import Dish, RobotConfig
from rig.robots.kinematics import BODY_HEIGHT_MM, BODY_RADIUS_MM, TILT_PLATFORM_HEIGHT_MM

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


def dish_base_z_mm(dish: Dish, kind: str, tilt_platform: bool) -> float:
    """Height of the upside-down dish's rim above the platform: a bowl or cup covers its
    robot (rim near the floor, its foot resting on the robot), a plate lies on top."""
    support = BODY_HEIGHT_MM[kind] + (TILT_PLATFORM_HEIGHT_MM if tilt_platform else 0.0)
    return support if dish.shape == "plate" else max(2.0, support - dish.height_mm)


def dish_top_mm(dish: Dish, kind: str, tilt_platform: bool, tilt_deg: float = 0.0) -> float:
    """Highest point of the dish above the platform, tilted by up to tilt_deg."""
    rise = 0.5 * dish.diameter_mm * math.sin(math.radians(tilt_deg))
    return dish_base_z_mm(dish, kind, tilt_platform) + dish.height_mm + rise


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
