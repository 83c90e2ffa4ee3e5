"""What the marker property tests on photograph crops (test_markers_local,
test_seeds_local) share: the ink's colour model, the Hypothesis settings and the
detector's size limits for a marker of a given radius, and the crops of a marker on a
dish's surface the gain, offset and locality properties draw."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from photorig.crops import Crop

from rig.annotate.markers import ColourModel, MarkerLimits

GREEN = ColourModel.from_catalog((90, 255, 120))

# derandomized, so that a run is the same run everywhere (CI included); a crop's render
# is slow for Hypothesis's taste, and the properties assume() away many draws
FAST = settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


def limits(radius: float) -> MarkerLimits:
    """The blob areas a marker of `radius` px may show: 8 % of its area to 12 times it
    plus 8 radii, expecting its area."""
    a = math.pi * radius * radius
    return MarkerLimits(0.08 * a, 12 * a + 8 * radius, a)


# gravel (stoneware with stone-sized grain) is in the 5x recall property (found on the
# marker), not in the 1 px ones (see docs/detection.md, Limits)
DISH_SURFACES = ("cup", "red", "dark-red", "brass", "wood")

crops = st.builds(
    Crop,
    surface=st.sampled_from(DISH_SURFACES),
    pick=st.integers(0, 50),
    x=st.floats(36, 44),
    y=st.floats(36, 44),
    radius=st.floats(2.0, 4.5),
    contrast=st.floats(8.0, 30.0),
    halo=st.booleans(),
    noise=st.sampled_from([0.0, 1.0, 2.0, 4.0]),
)
