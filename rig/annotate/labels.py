"""The label of one pair: its box, its keypoints clipped to the image, the rig
state at the white frame's time; the record every exporter and report reads."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rig.annotate.boxes import Box, contain_points, square_box, square_side_px

Point = tuple[float, float, int]


@dataclass(frozen=True)
class Label:
    session: str
    white_seq: int
    uv_seq: int
    t: float  # white frame exposure start, s since the session's first frame
    class_id: int
    class_name: str
    width: int
    height: int
    grasp: tuple[float, float] | None
    grasp_conf: float
    keypoints: list[tuple[float, float, int]]  # K entries, v in {0, 2}
    kp_conf: list[float]
    box: Box
    box_mode: str  # tight | square
    box_note: str = ""
    camera_height_mm: float | None = None
    tilt_deg: float | None = None
    tilt_dir_deg: float | None = None
    interp: str = "none"  # how the UV markers were carried to the white frame's time
    keep_reason: str = ""
    split: str = ""
    image: str = ""  # path relative to the dataset root
    extra: dict[str, object] = field(default_factory=dict)

    def stem(self) -> str:
        return f"{self.session}_{self.white_seq:06d}"


@dataclass(frozen=True)
class BoxChoice:
    box: Box | None  # None: the box lies outside the image
    mode: str  # tight | square
    note: str  # why not tight, when tight was asked for
    square: Box | None  # the catalog's square box (for comparison against truth)


def choose_box(
    want_tight: bool,
    tight: Box | None,
    tight_reason: str,
    grasp: tuple[float, float],
    box_mm: float,
    fx: float,
    camera_height_mm: float | None,
    size: tuple[int, int],
    points: list[Point] | tuple[Point, ...] = (),
) -> BoxChoice:
    """The tight box when asked for and found, else the square box at the camera height;
    grown to hold every visible point of `points` (the label's keypoints, at the white
    frame's time) with its pixel, so that a box always contains its keypoints."""
    h = camera_height_mm
    side = square_side_px(box_mm, fx, h if h else 500.0)
    square = square_box(grasp, side, size[0], size[1])
    seen = [(x, y) for x, y, v in points if v > 0]
    if want_tight and tight is not None:
        return BoxChoice(contain_points(tight, seen, size[0], size[1]), "tight", "", square)
    note = f"tight box failed: {tight_reason}; square box" if want_tight else ""
    box = contain_points(square, seen, size[0], size[1]) if square is not None else None
    return BoxChoice(box, "square", note, square)


def in_image(points: tuple[Point, ...] | list[Point], width: int, height: int) -> list[Point]:
    """Keypoints outside the image become not seen (0, 0, 0)."""
    return [
        (x, y, v) if (0 <= x <= width - 1 and 0 <= y <= height - 1) else (0.0, 0.0, 0)
        for x, y, v in points
    ]


def tilt_angles(tilt: tuple[float, ...] | None) -> tuple[float | None, float | None]:
    """(tilt in degrees, its direction in degrees) from the tilt vector."""
    if not tilt:
        return None, None
    deg = math.hypot(*tilt)
    return deg, (math.degrees(math.atan2(tilt[1], tilt[0])) % 360) if deg else 0.0
