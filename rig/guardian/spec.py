"""What the guardian needs to reach each device, passed once at start as JSON."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class RobotSpec:
    name: str
    kind: str  # "epuck2" | "khepera4"
    url: str


@dataclass(frozen=True)
class LightsSpec:
    url: str
    white_port: int = 1
    uv_port: int = 2


@dataclass(frozen=True)
class GuardSpec:
    robots: tuple[RobotSpec, ...] = ()
    guide_url: str | None = None
    lights: LightsSpec | None = None
    log_path: str | None = None  # JSON lines of what it did; None: stderr only
    give_up_s: float = 10.0  # how long to keep trying to reach a device
    label: str = field(default="rig")  # what it guards, for its messages

    def to_json(self) -> str:
        return json.dumps(asdict(self), separators=(",", ":"))

    @staticmethod
    def from_json(text: str) -> GuardSpec:
        d: dict[str, Any] = json.loads(text)
        lights = d.get("lights")
        return GuardSpec(
            robots=tuple(RobotSpec(**r) for r in d.get("robots", ())),
            guide_url=d.get("guide_url"),
            lights=LightsSpec(**lights) if lights else None,
            log_path=d.get("log_path"),
            give_up_s=float(d.get("give_up_s", 10.0)),
            label=str(d.get("label", "rig")),
        )

    @property
    def empty(self) -> bool:
        return not self.robots and self.guide_url is None and self.lights is None


def log_path_for(session: str | Path) -> Path:
    """Where the guardian of a session writes: beside it, `<session>.guardian.jsonl`."""
    p = Path(session)
    return p.with_name(p.name + ".guardian.jsonl")


def _real(url: str | None) -> bool:
    return url is not None and url != "sim"


def spec_for_rig(
    robots: list[RobotSpec],
    guide_url: str | None,
    lights: LightsSpec | None,
    log_path: str | Path | None,
    label: str = "rig",
    give_up_s: float = 10.0,
) -> GuardSpec:
    """A spec for the real devices among these (simulated ones need no guardian)."""
    return GuardSpec(
        robots=tuple(r for r in robots if _real(r.url)),
        guide_url=guide_url if _real(guide_url) else None,
        lights=lights if lights is not None and _real(lights.url) else None,
        log_path=str(log_path) if log_path is not None else None,
        give_up_s=max(1.0, give_up_s),
        label=label,
    )
