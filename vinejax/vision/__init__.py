"""vinejax.vision: one RGB image of a truss → :class:`~vinejax.features.TrussFeatures`.

``detect(image_rgb, px_per_mm)`` segments the image by hue and a* (k-means thresholds per
image), crops the truss with a rotated rectangle, finds tomatoes with a circle Hough transform
and the peduncle and its junctions on the stem skeleton's branch graph.
"""

from vinejax.vision.detect import detect, load_image
from vinejax.vision.params import VisionParams
from vinejax.vision.plot import draw_features

__all__ = ["detect", "load_image", "VisionParams", "draw_features"]
