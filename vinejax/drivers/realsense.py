"""The Intel RealSense D435 camera (live or a recording) over pyrealsense2.

It serves :class:`Frame` objects: an RGB colour image, a depth image in metres ALIGNED to the
colour image (pixel ``(x, y)`` of ``depth_m`` is the depth of colour pixel ``(x, y)``; 0 = no
depth), and the colour intrinsics. Depth is the z coordinate in the colour camera's optical frame
(OpenCV convention: z forward, x right, y down), as RealSense defines it.

The RealSense side uses only pyrealsense2: ``rs.pipeline`` + ``rs.align(rs.stream.color)`` for the
frames, the colour stream's intrinsics and the depth sensor's depth scale, and
``rs.rs2_deproject_pixel_to_point`` for deprojection. A recording (``.db3`` written by
pyrealsense2 ≥ 2.57, or a legacy ``.bag``) is played back through
``rs.config.enable_device_from_file`` with ``set_real_time(False)`` so that every frame is served,
in order, whatever the consumer's speed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.camera_model import Intrinsics
from vinejax.errors import CameraError, InputError

#: Colour and depth stream size and rate requested from a live D435.
D435_SIZE = (1280, 720)
D435_FPS = 30


@dataclass
class Frame:
    """One colour image with its aligned depth.

    Attributes:
        rgb: colour image, RGB uint8 ``(H, W, 3)``.
        depth_m: depth aligned to ``rgb``, float32 ``(H, W)`` metres, 0 where unknown; None when
            the source has no depth stream.
        intrinsics: the colour camera's intrinsics (pixels).
        frame_number: the source's frame counter.
        timestamp_ms: the source's timestamp, milliseconds.
    """

    rgb: np.ndarray
    depth_m: np.ndarray | None
    intrinsics: Intrinsics
    frame_number: int = 0
    timestamp_ms: float = 0.0


def _rs():
    """Import pyrealsense2 lazily (it needs libusb at import) and turn a failure into CameraError."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:  # pragma: no cover - depends on the system
        raise CameraError(f"pyrealsense2 is not usable here ({e}); install it and libusb-1.0") from None
    return rs


def rs_intrinsics(intr: Intrinsics):
    """Our :class:`Intrinsics` as a ``pyrealsense2.intrinsics`` (OpenCV's Brown-Conrady distortion)."""
    rs = _rs()
    out = rs.intrinsics()
    out.width, out.height = int(intr.width), int(intr.height)
    out.fx, out.fy, out.ppx, out.ppy = float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    coeffs = [float(c) for c in intr.dist][:5] + [0.0] * max(0, 5 - len(intr.dist))
    out.coeffs = coeffs
    out.model = rs.distortion.none if not any(coeffs) else rs.distortion.brown_conrady
    return out


def intrinsics_from_rs(ri: Any) -> Intrinsics:
    """A ``pyrealsense2.intrinsics`` as our :class:`Intrinsics` (px, 5 distortion coefficients)."""
    return Intrinsics(fx=float(ri.fx), fy=float(ri.fy), cx=float(ri.ppx), cy=float(ri.ppy),
                      width=int(ri.width), height=int(ri.height),
                      dist=tuple(float(c) for c in ri.coeffs))


def deproject_pixel(intrinsics: Intrinsics | Any, xy: Any, depth_m: float) -> np.ndarray:
    """The 3D point seen at pixel ``xy`` with depth ``depth_m``, through ``rs2_deproject_pixel_to_point``.

    Args:
        intrinsics: our :class:`Intrinsics` or a ``pyrealsense2.intrinsics``.
        xy: pixel ``(x, y)`` of the colour image.
        depth_m: depth (optical-frame z) in metres, > 0.

    Returns:
        ``(3,)`` float64 point in the colour camera's optical frame, metres.
    """
    rs = _rs()
    ri = rs_intrinsics(intrinsics) if isinstance(intrinsics, Intrinsics) else intrinsics
    p = np.asarray(xy, dtype=float).reshape(-1)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise InputError(f"deproject: pixel must be a finite (x, y), got {xy!r}")
    d = float(depth_m)
    if not (math.isfinite(d) and d > 0):
        raise InputError(f"deproject: depth must be a positive number of metres, got {depth_m!r}")
    return np.asarray(rs.rs2_deproject_pixel_to_point(ri, [float(p[0]), float(p[1])], d), dtype=float)


def _to_rgb(data: np.ndarray, fmt_name: str) -> np.ndarray:
    """Colour frame data in a RealSense format as RGB uint8 (H, W, 3)."""
    if fmt_name == "rgb8":
        return np.array(data, dtype=np.uint8, copy=True)
    if fmt_name == "bgr8":
        return np.ascontiguousarray(data[..., ::-1])
    if fmt_name == "rgba8":
        return np.ascontiguousarray(data[..., :3])
    if fmt_name == "bgra8":
        return np.ascontiguousarray(data[..., 2::-1])
    raise CameraError(f"colour format {fmt_name} is not supported (need rgb8, bgr8, rgba8 or bgra8)")


class RealSenseCamera:
    """A D435 (or any RealSense with colour + depth), live or from a recording.

    Args:
        serial: serial number of the camera to open; None = the only/first one connected.
        recording: path of a recording (``.db3`` / ``.bag``) to play instead of a live camera.
        size: colour (and depth) stream size ``(width, height)`` for a live camera.
        fps: frame rate of a live camera.
        timeout_s: how long :meth:`get_frame` waits for a frame before raising CameraError.
        align: align depth to colour (``rs.align``); False serves the raw depth (not aligned).

    Raises:
        CameraError: no camera, a serial that is not connected, a missing or unusable recording,
            or a stream the device cannot give.
    """

    def __init__(self, serial: str | None = None, *, recording: str | Path | None = None,
                 size: tuple[int, int] = D435_SIZE, fps: int = D435_FPS, timeout_s: float = 5.0,
                 align: bool = True):
        rs = self._rs = _rs()
        self.timeout_s = float(timeout_s)
        self.recording = None if recording is None else Path(recording)
        self._frames_served = 0
        self._pipeline = rs.pipeline()
        config = rs.config()
        if self.recording is not None:
            if not self.recording.is_file():
                raise CameraError(f"{self.recording}: no such recording")
            config.enable_device_from_file(str(self.recording), repeat_playback=False)
            source = f"recording {self.recording}"
        else:
            serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
            if not serials:
                raise CameraError("no RealSense camera found: is the D435 plugged in (USB 3)?")
            if serial:
                if serial not in serials:
                    raise CameraError(f"no RealSense camera with serial {serial} (connected: {', '.join(serials)})")
                config.enable_device(serial)
            w, h = size
            config.enable_stream(rs.stream.color, w, h, rs.format.rgb8, fps)
            config.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
            source = f"camera {serial or serials[0]}"
        try:
            if self.recording is not None:
                # serve every frame, in order, at our pace: switch the playback device out of real
                # time BEFORE the pipeline starts it (else frames are dropped on a busy machine)
                resolved = config.resolve(rs.pipeline_wrapper(self._pipeline))
                resolved.get_device().as_playback().set_real_time(False)
            profile = self._pipeline.start(config)
        except RuntimeError as e:
            raise CameraError(f"cannot start {source}: {e}") from None
        self.source = source
        device = profile.get_device()
        self._playback = device.as_playback() if device.is_playback() else None
        if self._playback is not None and self._playback.is_real_time():
            self._playback.set_real_time(False)
        streams = {s.stream_type(): s for s in profile.get_streams()}
        if rs.stream.color not in streams:
            self._pipeline.stop()
            raise CameraError(f"{source} has no colour stream")
        self._rs_intrinsics = streams[rs.stream.color].as_video_stream_profile().get_intrinsics()
        self.intrinsics = intrinsics_from_rs(self._rs_intrinsics)
        self.has_depth = rs.stream.depth in streams
        #: metres per depth unit of the depth sensor (None without depth).
        self.depth_scale: float | None = None
        if self.has_depth:
            self.depth_scale = float(device.first_depth_sensor().get_depth_scale())
        self._align = rs.align(rs.stream.color) if (align and self.has_depth) else None
        self._open = True

    def get_frame(self) -> Frame:
        """The next colour frame with its aligned depth.

        Raises:
            CameraError: no complete frame within ``timeout_s`` (camera unplugged, stream stopped,
                recording ended).
        """
        if not self._open:
            raise CameraError(f"{self.source} is closed")
        deadline = time.monotonic() + self.timeout_s
        while True:
            left_ms = int(max(1.0, (deadline - time.monotonic()) * 1000))
            try:
                ok, frames = self._pipeline.try_wait_for_frames(left_ms)
            except RuntimeError as e:
                raise CameraError(f"{self.source}: frames stopped ({e})") from None
            if not ok:
                what = ("the recording ended" if self._playback is not None
                        else "camera unplugged or stream stopped?")
                raise CameraError(f"{self.source}: no frame within {self.timeout_s:g} s after "
                                  f"{self._frames_served} frames ({what})")
            if self._align is not None:
                frames = self._align.process(frames)
            colour = frames.get_color_frame()
            depth = frames.get_depth_frame() if self.has_depth else None
            if colour and (depth or not self.has_depth):
                break
            if time.monotonic() > deadline:
                raise CameraError(f"{self.source}: no complete colour+depth frame within {self.timeout_s:g} s")
        fmt = str(colour.profile.format()).split(".")[-1]
        rgb = _to_rgb(np.asanyarray(colour.get_data()), fmt)
        depth_m = None
        if depth:
            depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        self._frames_served += 1
        return Frame(rgb, depth_m, self.intrinsics, int(colour.get_frame_number()),
                     float(colour.get_timestamp()))

    def deproject(self, xy: Any, depth_m: float) -> np.ndarray:
        """The point at colour pixel ``xy`` and depth ``depth_m`` (m), ``(3,)`` in the colour optical frame."""
        return deproject_pixel(self._rs_intrinsics, xy, depth_m)

    def close(self) -> None:
        """Stop the stream (idempotent)."""
        if self._open:
            self._open = False
            try:
                self._pipeline.stop()
            except RuntimeError:  # already stopped by the library (device gone)
                pass

    def __enter__(self) -> "RealSenseCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_recording(path: str | Path, frames: list[Frame], *, depth_scale: float = 0.001,
                    fps: int = D435_FPS) -> Path:
    """Record frames to a RealSense recording (``.db3``) through ``rs.software_device`` + ``rs.recorder``.

    The recording holds a colour (rgb8) and a depth (z16) stream with the frames' intrinsics and
    identity extrinsics, so that playing it back (``RealSenseCamera(recording=path)``) serves the
    same RGB images bit-exactly and the depth quantised to ``depth_scale``. Useful to replay a
    simulated or captured scene through the real camera path.

    Args:
        path: output file; pyrealsense2 2.59 writes rosbag2 SQLite, so it should end in ``.db3``.
        frames: frames of one size, each with a depth image (m).
        depth_scale: metres per depth unit.

    Raises:
        InputError: no frames, mixed sizes, missing depth, or an existing file.
    """
    rs = _rs()
    path = Path(path)
    if path.exists():
        raise InputError(f"{path} exists; not overwriting a recording")
    if not frames or any(f.depth_m is None for f in frames):
        raise InputError("write_recording needs at least one frame, each with depth")
    intr = frames[0].intrinsics
    h, w = frames[0].rgb.shape[:2]
    if any(f.rgb.shape != (h, w, 3) or f.depth_m.shape != (h, w) for f in frames):
        raise InputError("write_recording: all frames must have the same size")
    dev = rs.software_device()
    depth_sensor, colour_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")

    def stream(kind, uid, fmt, bpp):
        st = rs.video_stream()
        st.type, st.index, st.uid, st.width, st.height, st.fps, st.bpp, st.fmt = kind, 0, uid, w, h, fps, bpp, fmt
        st.intrinsics = rs_intrinsics(intr)
        return st

    dprof = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, rs.format.z16, 2))
    cprof = colour_sensor.add_video_stream(stream(rs.stream.color, 1, rs.format.rgb8, 3))
    depth_sensor.add_read_only_option(rs.option.depth_units, float(depth_scale))
    ex = rs.extrinsics()
    ex.rotation, ex.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    dprof.register_extrinsics_to(cprof, ex)
    recorder = rs.recorder(str(path), dev)
    sync = rs.syncer()
    depth_sensor.open(dprof)
    colour_sensor.open(cprof)
    depth_sensor.start(sync)
    colour_sensor.start(sync)
    try:
        for k, f in enumerate(frames):
            raw = np.clip(np.round(np.asarray(f.depth_m, float) / depth_scale), 0, 65535).astype(np.uint16)
            for sensor, prof, pix, bpp in ((depth_sensor, dprof, raw, 2),
                                           (colour_sensor, cprof, np.ascontiguousarray(f.rgb, np.uint8), 3)):
                vf = rs.software_video_frame()
                vf.pixels, vf.stride, vf.bpp = pix, w * bpp, bpp
                vf.timestamp, vf.frame_number = k * 1000.0 / fps, k
                vf.domain = rs.timestamp_domain.hardware_clock
                vf.profile = prof.as_video_stream_profile()
                if bpp == 2:
                    vf.depth_units = float(depth_scale)
                sensor.on_video_frame(vf)
            sync.wait_for_frames(5000)
    finally:
        for sensor in (depth_sensor, colour_sensor):
            sensor.stop()
            sensor.close()
        del recorder, dev  # the recorder finalises the file when released
        import gc

        gc.collect()
    return path
