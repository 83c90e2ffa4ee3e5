"""Photo-based test material, independent of rig.sim's renderer.

Sessions rendered from real photographs (scikit-image's bundled CC0 photos) and
written through the documented session format alone, for the detection tests
(small crops) and benchmarks/bench_labels.py (whole sessions).
"""

from .photos import BACKGROUNDS, DISHES, background, dish_texture, photo
from .scene import Frame, PhotoRig, Scene
from .session import write_session

__all__ = [
    "BACKGROUNDS",
    "DISHES",
    "Frame",
    "PhotoRig",
    "Scene",
    "background",
    "dish_texture",
    "photo",
    "write_session",
]
