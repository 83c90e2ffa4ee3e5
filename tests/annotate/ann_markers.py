"""What the marker property tests on photograph crops (test_markers_local,
test_seeds_local) share: the ink's colour model, the Hypothesis settings and the
detector's size limits for a marker of a given radius."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, settings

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
