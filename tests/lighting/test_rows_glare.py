"""Glare is not a light: lamp reflections (local spots of added grey, saturating at
their core) added anywhere to a pure UV frame never make the row check call it
white or mixed, and a frame a light switch really crossed is still mixed with them.

The frames are made here with numpy: a UV scene (the violet cast) and a white
scene, blended row by row by the rolling-shutter model written out below, glare
discs drawn by hand; nothing comes from rig.sim or tests.photorig."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.devices import Light
from rig.lighting.rows import RowCheck, row_means

H, W = 240, 320
E, R = 0.005, 0.0184  # exposure and readout (s)
STRIP = W / 8  # the row check's strips: a spot is local when it spans at most one


def _scenes(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """BGR float scenes of the same view under white and under UV."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.3, 1.0, (H, W, 1))
    white = base * np.array([40.0, 150.0, 60.0])  # green cloth
    white[50:170, 90:250] = base[50:170, 90:250] * np.array([225.0, 228.0, 230.0])  # a dish
    uv = base * np.array([120.0, 25.0, 75.0])  # every surface violet
    uv[50:170, 90:250] = base[50:170, 90:250] * np.array([230.0, 80.0, 165.0])
    uv[108:114, 168:174] = (60, 250, 90)  # the ink glows
    return white, uv


def _blend(t_change: float, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Row r exposed over [r·R/H, r·R/H + E]; the light changes at t_change."""
    w = np.clip((np.arange(H) * R / H + E - t_change) / E, 0, 1)[:, None, None]
    return (1 - w) * before + w * after


Spot = tuple[float, float, float, float]  # x, y, radius px, grey added at the core

spots = st.lists(
    st.tuples(
        st.floats(-10, W + 10),
        st.floats(-10, H + 10),
        st.floats(3.0, STRIP / 2),
        st.floats(60.0, 255.0),
    ),
    min_size=1,
    max_size=3,
)


def _glare(img: np.ndarray, glare: list[Spot]) -> np.ndarray:
    """Each spot: a flat core of radius r (added grey, saturating) fading out over a
    third of r more."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    out = img.copy()
    for x, y, r, a in glare:
        d = np.hypot(xx - x, yy - y)
        out += (a * np.clip((1.33 * r - d) / (0.33 * r), 0, 1))[:, :, None]
    return out


def _u8(img: np.ndarray, seed: int, noise: float = 2.0) -> np.ndarray:
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _checker(white: np.ndarray, uv: np.ndarray) -> RowCheck:
    rc = RowCheck()
    rc.reference(Light.WHITE, row_means(_u8(white, 9)))
    rc.reference(Light.UV, row_means(_u8(uv, 8)))
    return rc


FAST = settings(
    max_examples=60, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


@FAST
@given(glare=spots, seed=st.integers(0, 3))
def test_glare_anywhere_leaves_a_pure_uv_frame_uv(glare: list[Spot], seed: int) -> None:
    white, uv = _scenes(seed)
    frame = row_means(_u8(_glare(uv, glare), seed + 100))
    for rc in (RowCheck(), _checker(white, uv)):  # without and with references
        v = rc.check(frame)
        assert v.light == "uv", (glare, v.reason)


@FAST
@given(glare=spots, seed=st.integers(0, 3))
def test_glare_anywhere_leaves_a_pure_white_frame_white(glare: list[Spot], seed: int) -> None:
    white, uv = _scenes(seed)
    frame = row_means(_u8(_glare(white, glare), seed + 100))
    for rc in (RowCheck(), _checker(white, uv)):
        v = rc.check(frame)
        assert v.light == "white", (glare, v.reason)


@FAST
@given(
    glare=spots,
    seed=st.integers(0, 3),
    into_uv=st.booleans(),
    t=st.floats(0.0015, R + E - 0.0015),
)
def test_a_switch_inside_the_frame_is_still_mixed_with_glare(
    glare: list[Spot], seed: int, into_uv: bool, t: float
) -> None:
    white, uv = _scenes(seed)
    a, b = (white, uv) if into_uv else (uv, white)
    frame = row_means(_u8(_glare(_blend(t, a, b), glare), seed + 100))
    want = (Light.WHITE, Light.UV) if into_uv else (Light.UV, Light.WHITE)
    v = _checker(white, uv).check(frame)
    assert v.light == "mixed", (t, glare, v.reason)
    assert v.edge is not None and (v.edge.before, v.edge.after) == want
    # where the light changed: the half row of the model above, to a few rows
    assert abs(v.edge.row - (t - E / 2) * H / R) < 3.0, (t, v.edge)
    # without references the row colours alone still see both lights, once the
    # other light has a band of rows to itself
    band = min(t - E, R - t) * H / R
    if band > 0.03 * H:
        v = RowCheck().check(frame)
        assert v.light == "mixed" and v.edge is not None, (t, glare, v.reason)
        assert (v.edge.before, v.edge.after) == want


@FAST
@given(glare=spots, seed=st.integers(0, 3))
def test_glare_anywhere_leaves_a_dark_frame_dark(glare: list[Spot], seed: int) -> None:
    """Lights off, a lamp's reflection still in view: a spot lights the rows it covers in
    one strip of eight at most, which no LED does (an LED lights every column of a row),
    so a spot at the top or bottom edge is no band of rows lit by another light."""
    white, uv = _scenes(seed)
    frame = row_means(_u8(_glare(white * 0.02, glare), seed + 100))
    for rc in (RowCheck(), _checker(white, uv)):
        v = rc.check(frame)
        assert v.light == "dark", (glare, v.reason)
