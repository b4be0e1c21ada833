"""vinejax: geometry-based caging grasps of vine-tomato trusses.

Front-ends in NumPy/OpenCV (:mod:`vinejax.vision`), the maths in JAX (:mod:`vinejax.geometry`,
:mod:`vinejax.kinematics`, :mod:`vinejax.calibration`), hardware at the edge (:mod:`vinejax.drivers`).
"""

from vinejax.errors import VinejaxError
from vinejax.features import Grasp2D, TrussFeatures

__all__ = ["Grasp2D", "TrussFeatures", "VinejaxError"]
__version__ = "0.1.0"
