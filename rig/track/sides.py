"""Which sides of the dish's box a camera fix can trust, and the fix from those.

The tracker (rig.track.dish) finds the dish's outline by its colour edges. Where
the outline runs along a guard rail, the rail's own straight edges, a few pixels
off, can take the outline's place: the bowl's shaded wall against a brushed
aluminium rail has almost no contrast, while the cloth-to-rail and rail-to-bench
edges are strong. Measured on the simulated rig (`benchmarks/bench_fusion.py`,
320 px, soup bowl, rice bowl, sauce dish, 4,500 fixes each): a box side within 3
pixels of a rail's image was off by up to 3.8 px (the tracker's outline stopped at
the rail's inner edge or ran on to its outer one), every side farther away within
1 px of the truth; the box centre, halfway between two sides, then moved up to
2.3 px (8 mm at the rice bowl's camera height), toward the arena's middle or
away from it, for as long as the robot drove along the rail, and the fused pose
followed it. The image border would cut an outline likewise (not seen there: the
dish stayed at least 31 px inside it).

So a side is trusted only where it is more than `reach` from a rail's image (the
rail's strip at the platform, `[arena]` guard_mm wide at the arena's edge, the
optical axis over the arena's origin) and from the image border, by the box the
tracker measured and by the box the pose predicts. On an axis with one trusted
side, the centre is that side plus half the outline's extent there, which the
outline model (rig.track.silhouette) predicts, scaled by how the tracker's
extents compare with the model's where both sides are trusted (the tracker's
edges sit a fraction of a pixel outside the silhouette's, the catalog's diameter
and the guide's height are not exact: the scale takes all three). An axis with
no trusted side (a dish whose image spans from one rail to the other) has only
the box centre; the sweep gives it to the filter with a wide uncertainty
(rig.sweep.tracking).
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.track.silhouette import Camera, Silhouette

Box = tuple[float, float, float, float]  # x0, y0, x1, y1, image px
Sides = tuple[bool, bool, bool, bool]  # per side of a Box: trusted

# a side this many tracker work pixels from a rail's image or the image border is
# trusted; 3 measured the reach of the rail's edges (module docstring), 1 more spare
REACH_WORK_PX = 4.0


@dataclass(frozen=True)
class Rails:
    """The arena's guard rails: `guard_mm` wide strips along the inside of its edge,
    on the platform, the arena's origin under the optical axis (rig.config.ArenaConfig)."""

    width_mm: float
    depth_mm: float
    guard_mm: float

    def strips_px(
        self, camera_height_mm: float, cam: Camera
    ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]:
        """The rails' images, (from, to) px across each: left, top, right, bottom."""
        h = max(1.0, camera_height_mm)
        hw, hd, g = self.width_mm / 2, self.depth_mm / 2, self.guard_mm

        def u(x: float) -> float:
            return cam.cx + cam.fx * x / h

        def v(y: float) -> float:
            return cam.cy + cam.fy * y / h

        return (u(-hw), u(-hw + g)), (v(-hd), v(-hd + g)), (u(hw - g), u(hw)), (v(hd - g), v(hd))


def trusted_sides(
    boxes: list[Box],
    rails: Rails | None,
    camera_height_mm: float,
    cam: Camera,
    image_size: tuple[int, int],
    reach_px: float,
) -> Sides:
    """Per side, True when that side of every box in `boxes` (the measured one, the
    predicted one) is more than `reach_px` from the rails' images and the image border."""
    w, h = image_size
    strips = rails.strips_px(camera_height_mm, cam) if rails is not None else None
    limits = (w - 1.0, h - 1.0, w - 1.0, h - 1.0)
    out = []
    for i in range(4):
        near = False
        for b in boxes:
            s = b[i]
            # the border: beyond it nothing is seen, so near it or past it
            if i < 2:
                near |= s < reach_px
            else:
                near |= s > limits[i] - reach_px
            # the left and right rails bound the x sides, the top and bottom ones y
            for lo, hi in (strips or ())[i % 2 :: 2]:
                near |= lo - reach_px <= s <= hi + reach_px
        out.append(not near)
    return out[0], out[1], out[2], out[3]


def locate(
    silhouette: Silhouette,
    box: Box,
    sides: Sides,
    camera_height_mm: float,
    cam: Camera,
    tilt_deg: float,
    tilt_direction_deg: float,
    extent_scale: float,
    start: tuple[float, float],
    iterations: int = 4,
) -> tuple[float | None, float | None]:
    """The platform position whose predicted box matches the trusted sides of `box`
    (None on an axis with no trusted side), from `start` (fixed-point iteration, as
    Silhouette.locate: the model is nearly a scaling)."""
    depth = camera_height_mm - silhouette.rim_z_mm
    step = (depth / cam.fx, depth / cam.fy)
    pos = [start[0], start[1]]
    seen = [sides[0] or sides[2], sides[1] or sides[3]]
    for _ in range(iterations):
        p = silhouette.box_px(pos[0], pos[1], camera_height_mm, cam, tilt_deg, tilt_direction_deg)
        for a in (0, 1):
            lo, hi = a, a + 2
            half = extent_scale * (p[hi] - p[lo]) / 2
            if sides[lo] and sides[hi]:
                want = (box[lo] + box[hi]) / 2
            elif sides[lo]:
                want = box[lo] + half
            elif sides[hi]:
                want = box[hi] - half
            else:
                continue
            pos[a] += (want - (p[lo] + p[hi]) / 2) * step[a]
    return (pos[0] if seen[0] else None, pos[1] if seen[1] else None)


def extent_ratio(
    silhouette: Silhouette,
    box: Box,
    sides: Sides,
    at: tuple[float, float],
    camera_height_mm: float,
    cam: Camera,
    tilt_deg: float,
    tilt_direction_deg: float,
) -> float | None:
    """The measured box's extent over the model's at `at`, on the axes where both
    sides are trusted (their mean), or None."""
    p = silhouette.box_px(at[0], at[1], camera_height_mm, cam, tilt_deg, tilt_direction_deg)
    ratios = [
        (box[a + 2] - box[a]) / (p[a + 2] - p[a])
        for a in (0, 1)
        if sides[a] and sides[a + 2] and p[a + 2] - p[a] > 1.0
    ]
    return sum(ratios) / len(ratios) if ratios else None
