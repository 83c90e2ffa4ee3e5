"""Motion compensation alone: each way of carrying the UV markers to the white
frame's time is exact for the motion it models, and a gap never stops it silently."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.annotate.keypoints import Keypoints
from rig.annotate.motion import (
    PairTimes,
    RigState,
    StateModel,
    by_odometry,
    by_silhouette,
    compensate,
)
from rig.sim.geometry import tilt_matrix

P = 1 / 30  # frame period
V = (90.0, -45.0)  # px/s: 3 px and -1.5 px per frame


def at(t: float, offsets=((0.0, 0.0),), visible=None) -> Keypoints:
    """The dish's keypoints at time t moving at V (the grasp point last)."""
    gx, gy = 200 + V[0] * t, 150 + V[1] * t
    pts = [
        (gx + dx, gy + dy, 2 if (visible is None or visible[i]) else 0)
        for i, (dx, dy) in enumerate(offsets)
    ]
    pts = [(x, y, v) if v else (0.0, 0.0, 0) for x, y, v in pts]
    return Keypoints(pts, [1.0 if v else 0.0 for _, _, v in pts])


RING = ((40.0, 0.0), (0.0, -40.0), (-40.0, 0.0), (0.0, 40.0), (0.0, 0.0))


def times(white_seq: int, uv_seq: int) -> PairTimes:
    return PairTimes(white_seq, uv_seq, white_seq * P, uv_seq * P, P, 60.0)


def nothing(_seq: int):
    return None


def lookup_from(frames: dict[int, Keypoints]):
    return lambda s: (s * P, frames[s]) if s in frames else None


def close(a, b, tol=1e-6):
    return all(
        math.hypot(p[0] - q[0], p[1] - q[1]) <= tol and p[2] == q[2]
        for p, q in zip(a, b, strict=True)
    )


def test_interpolates_between_uv_frames_on_both_sides():
    # W4 U5 with U3 on the white frame's other side
    uv = {3: at(3 * P, RING), 5: at(5 * P, RING)}
    c = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    assert c.interp == "interpolated"
    assert close(c.points, at(4 * P, RING).points)


@pytest.mark.parametrize("why", ["hidden", "missed grasp", "mixed (not paired)"])
def test_after_a_gap_it_extrapolates_from_the_next_uv_frame(why):
    # W4 U5: U3 on the other side is hidden ink (no keypoints), lost its grasp
    # marker, or was mixed (no pair, nothing to look up); U7 is the next clean one
    uv = {5: at(5 * P, RING), 7: at(7 * P, RING)}
    if why == "hidden":
        uv[3] = at(3 * P, RING, visible=[False] * 5)
    elif why == "missed grasp":
        uv[3] = at(3 * P, RING, visible=[True, True, True, True, False])
    c = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    assert c.interp == "extrapolated"
    assert close(c.points, at(4 * P, RING).points)


def test_a_helper_missing_some_rim_markers_moves_them_with_the_grasp_point():
    uv = {3: at(3 * P, RING, visible=[False, True, True, True, True]), 5: at(5 * P, RING)}
    c = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    assert c.interp == "interpolated"
    assert close(c.points, at(4 * P, RING).points)


def test_a_jump_further_than_a_dish_moves_is_not_a_helper():
    far = Keypoints([(x + 80, y, v) for x, y, v in at(3 * P, RING).points], [1.0] * 5)
    uv = {3: far, 5: at(5 * P, RING)}
    c = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    assert c.interp == "uncompensated"  # nothing else to go by
    assert c.points == tuple(uv[5].points)


def centre(t: float) -> tuple[float, float]:
    return (200 + V[0] * t + 3.0, 150 + V[1] * t - 2.0)  # the outline's centre: any offset


def test_silhouette_track_central_difference_and_one_sided():
    uv5 = at(5 * P, RING)
    track = {2: centre(2 * P), 6: centre(6 * P)}
    cen = lambda s: (s * P, track[s]) if s in track else None  # noqa: E731
    c = by_silhouette(uv5, times(4, 5), None, cen)
    assert c is not None and c.interp == "silhouette"
    assert close(c.points, at(4 * P, RING).points, 1e-6)
    # only one neighbour: this white frame's own outline gives the other end
    one = lambda s: (6 * P, track[6]) if s == 6 else None  # noqa: E731
    c = by_silhouette(uv5, times(4, 5), centre(4 * P), one)
    assert c is not None and close(c.points, at(4 * P, RING).points, 1e-6)
    assert by_silhouette(uv5, times(4, 5), None, one) is None  # one point is no velocity


def test_odometry_translation_and_turn_at_the_camera_scale():
    px_per_mm = 2.5
    turn = 4.0  # degrees counter-clockwise (as seen in the image) between the exposures
    uv5 = at(5 * P, RING)

    def pose(t: float):  # mm on the platform, y down as in the image
        k = (t - 5 * P) / P
        return (10 + V[0] * t / px_per_mm, 20 + V[1] * t / px_per_mm, 30.0 + turn * k)

    c = by_odometry(uv5, times(4, 5), pose, px_per_mm)
    assert c is not None and c.interp == "odometry"
    g = at(4 * P).points[0]
    a = math.radians(-turn)  # white frame one period earlier: turned back by `turn`
    want = []
    for dx, dy in RING:
        # counter-clockwise as seen in the image, with y down
        rx, ry = dx * math.cos(a) + dy * math.sin(a), -dx * math.sin(a) + dy * math.cos(a)
        want.append((g[0] + rx, g[1] + ry, 2))
    assert close(c.points, want, 1e-6)
    # a quarter turn counter-clockwise takes the marker on the right to the top
    q = by_odometry(
        Keypoints([(240.0, 150.0, 2), (200.0, 150.0, 2)], [1, 1]),
        PairTimes(6, 5, 6 * P, 5 * P, P, 400.0),  # white after UV; a big dish (wide bounds)
        lambda t: (0.0, 0.0, 90.0 if t > 5.5 * P else 0.0),
        1.0,
    )
    assert q is not None and close(q.points, [(200.0, 110.0, 2), (200.0, 150.0, 2)], 1e-9)
    assert by_odometry(uv5, times(4, 5), pose, None) is None  # no camera height: no scale


def test_order_of_preference_and_the_last_resort():
    uv = {5: at(5 * P, RING)}
    track = {2: centre(2 * P), 6: centre(6 * P)}
    cen = lambda s: (s * P, track[s]) if s in track else None  # noqa: E731
    still = lambda t: (0.0, 0.0, 0.0)  # noqa: E731
    p = times(4, 5)
    assert compensate(uv[5], p, lookup_from(uv), None, cen, still, 1.0).interp == "silhouette"
    assert compensate(uv[5], p, lookup_from(uv), None, nothing, still, 1.0).interp == "odometry"
    last = compensate(uv[5], p, lookup_from(uv), None, nothing, lambda t: None, 1.0)
    assert last.interp == "uncompensated" and last.points == tuple(uv[5].points)


# --- the recorded rig state's curvature correction ------------------------------------------
# The dish top whirls: the robot turns on the spot with the platform tilted 11 degrees
# and the tilt's direction moving, the camera rising. Truth comes from rig.sim's own
# geometry (the tilt rotation of the dish's up axis), not from the model under test.

FX, CX, CY, TOP = 900.0, 640.0, 360.0, 70.0


def whirl(t: float) -> RigState:
    return RigState(
        -150.0,
        -10.0,
        40.0 + 90.0 * t,  # deg: 3 deg per frame
        11.0 * math.cos(math.radians(200 + 150 * t)),
        11.0 * math.sin(math.radians(200 + 150 * t)),
        460.0 + 23.0 * t,
    )


def true_top_px(t: float) -> tuple[float, float]:
    s = whirl(t)
    tau = math.hypot(s.tilt_x_deg, s.tilt_y_deg)
    phi = math.degrees(math.atan2(s.tilt_y_deg, s.tilt_x_deg)) + s.heading_deg
    top = tilt_matrix(tau, phi) @ np.array([0.0, 0.0, TOP])
    depth = s.camera_height_mm - top[2]
    return CX + FX * (s.x_mm + top[0]) / depth, CY + FX * (s.y_mm + top[1]) / depth


def grasp_at(t: float) -> Keypoints:
    x, y = true_top_px(t)
    return Keypoints([(x, y, 2)], [1.0])


def model(top_mm: float = TOP, state=whirl) -> StateModel:
    return StateModel(state, FX, FX, CX, CY, top_mm, 0.0)


def test_recorded_state_corrects_interpolation_of_a_whirling_dish():
    uv = {3: grasp_at(3 * P), 5: grasp_at(5 * P)}
    want = true_top_px(4 * P)
    plain = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    fixed = compensate(
        uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None, model()
    )
    assert plain.interp == fixed.interp == "interpolated"
    e_plain = math.dist(plain.points[0][:2], want)
    e_fixed = math.dist(fixed.points[0][:2], want)
    assert e_plain > 0.2  # the curvature interpolation in time misses
    assert e_fixed < 0.05 * e_plain
    # the model's geometry 30 % off still removes most of it (a difference of itself)
    rough = compensate(
        uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None, model(0.7 * TOP)
    )
    assert math.dist(rough.points[0][:2], want) < 0.4 * e_plain


def test_extrapolation_after_a_gap_is_corrected_too():
    uv = {5: grasp_at(5 * P), 7: grasp_at(7 * P)}
    want = true_top_px(4 * P)
    plain = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    fixed = compensate(
        uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None, model()
    )
    assert fixed.interp == "extrapolated"
    assert math.dist(fixed.points[0][:2], want) < 0.1 * math.dist(plain.points[0][:2], want)


def test_no_recorded_state_leaves_plain_interpolation():
    uv = {3: grasp_at(3 * P), 5: grasp_at(5 * P)}
    plain = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    none = compensate(
        uv[5],
        times(4, 5),
        lookup_from(uv),
        None,
        nothing,
        lambda t: None,
        None,
        model(state=lambda t: None),
    )
    assert none == plain


def test_odometry_with_the_recorded_state_follows_the_whirl():
    """No UV frame and no outline nearby: the recorded pose alone misses the tilt's lean,
    the whole recorded state carries it."""
    uv5 = grasp_at(5 * P)
    want = true_top_px(4 * P)
    s = lambda t: (whirl(t).x_mm, whirl(t).y_mm, whirl(t).heading_deg)  # noqa: E731
    k = FX / (whirl(4 * P).camera_height_mm - TOP)
    pose_only = by_odometry(uv5, times(4, 5), s, k)
    full = compensate(uv5, times(4, 5), nothing, None, nothing, s, k, model())
    assert pose_only is not None and full.interp == "odometry"
    e_pose = math.dist(pose_only.points[0][:2], want)
    assert e_pose > 0.5
    assert math.dist(full.points[0][:2], want) < 0.02 * e_pose


def test_a_state_that_does_not_predict_the_seen_motion_is_not_used():
    """Odometry in a frame turned against the image's (a robot's own start frame): its
    'curvature' is no evidence, and the label is left to plain interpolation."""

    def turned(t: float) -> RigState:
        s = whirl(t)
        x, y = s.x_mm + 120.0 * t, s.y_mm - 60.0 * t  # driving, seen turned a quarter
        return RigState(-y, x, s.heading_deg, s.tilt_x_deg, s.tilt_y_deg, s.camera_height_mm)

    def driving(t: float) -> tuple[float, float]:
        s = whirl(t)
        k = FX / (s.camera_height_mm - TOP)
        x, y = true_top_px(t)
        return x + k * 120.0 * t, y - k * 60.0 * t

    uv = {
        s: Keypoints([(*driving(s * P), 2)], [1.0])  # type: ignore[list-item]
        for s in (3, 5)
    }
    plain = compensate(uv[5], times(4, 5), lookup_from(uv), None, nothing, lambda t: None, None)
    wrong = compensate(
        uv[5],
        times(4, 5),
        lookup_from(uv),
        None,
        nothing,
        lambda t: None,
        None,
        model(state=turned),
    )
    assert wrong == plain
