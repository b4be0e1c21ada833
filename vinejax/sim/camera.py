"""A simulated camera serving synthetic truss images with the depth the set-up implies."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.drivers.realsense import D435_FPS, Frame, deproject_pixel
from vinejax.errors import CameraError
from vinejax.synth import SynthTruss, generate_truss


class SimTrussCamera:
    """A camera that serves synthetic truss images for ``--sim`` and tests.

    Frame ``k`` shows ``source(k)``; its depth is the table plane of the set-up
    (``setup.table_height_m``) with the truss (stem and tomatoes) as a flat layer on the peduncle
    plane (``setup.peduncle_z_m``), both through ``CameraSetup.plane_depth`` (lens distortion
    included), so that lifting a grasp pixel with that depth lands on the peduncle. The served
    truss (with its ground truth) is kept in :attr:`last_truss`.

    Args:
        setup: camera set-up (default ``calib/default.json``); the image size is its intrinsics'.
        source: ``k -> SynthTruss``; default ``generate_truss(seed + k)`` at the set-up's scale.
        seed: first seed of the default source.
        stop_after: serve this many frames, then raise CameraError as an unplugged camera does.
        with_depth: serve depth (False: ``Frame.depth_m`` is None).
    """

    def __init__(self, setup: CameraSetup | None = None, *,
                 source: Callable[[int], Any] | None = None, seed: int = 0,
                 stop_after: int | None = None, with_depth: bool = True):
        self.setup = setup if setup is not None else CameraSetup.load()
        self.intrinsics = self.setup.intrinsics
        self.px_per_mm = self.setup.px_per_mm()
        self.seed = int(seed)
        self._source = source if source is not None else self._default_source
        self.stop_after = stop_after
        self.with_depth = with_depth
        self._table = self.setup.plane_depth(self.setup.table_height_m)
        self._truss_layer = self.setup.plane_depth(self.setup.peduncle_z_m)
        self.frames_served = 0
        self.last_truss: Any = None
        self._open = True

    def _default_source(self, k: int) -> SynthTruss:
        return generate_truss(self.seed + k, width=self.intrinsics.width, height=self.intrinsics.height,
                              px_per_mm=self.px_per_mm)

    def depth_for(self, truss: Any) -> np.ndarray:
        """The depth image (float32 ``(H, W)``, m) served with ``truss``."""
        on_truss = np.asarray(truss.stem_mask, bool) | np.asarray(truss.tomato_mask, bool)
        return np.where(on_truss, self._truss_layer, self._table).astype(np.float32)

    def get_frame(self) -> Frame:
        """The next synthetic frame; CameraError once ``stop_after`` frames were served or after close."""
        if not self._open:
            raise CameraError("simulated camera is closed")
        if self.stop_after is not None and self.frames_served >= self.stop_after:
            raise CameraError(f"simulated camera: no frame after {self.frames_served} frames (unplugged)")
        truss = self._source(self.frames_served)
        rgb = np.asarray(truss.image)
        h, w = self.intrinsics.height, self.intrinsics.width
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise CameraError(f"simulated camera: truss image is {rgb.shape} {rgb.dtype}, need ({h}, {w}, 3) uint8")
        self.last_truss = truss
        depth = self.depth_for(truss) if self.with_depth else None
        k = self.frames_served
        self.frames_served += 1
        return Frame(rgb, depth, self.intrinsics, k, k * 1000.0 / D435_FPS)

    def deproject(self, xy: Any, depth_m: float) -> np.ndarray:
        """The point at pixel ``xy`` and depth ``depth_m`` (m), ``(3,)`` in the optical frame."""
        return deproject_pixel(self.intrinsics, xy, depth_m)

    def close(self) -> None:
        self._open = False

    def __enter__(self) -> "SimTrussCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
