"""Camera driver tests through pyrealsense2 itself: a software device is recorded to a ``.db3``
file by ``rs.recorder`` and played back by :class:`RealSenseCamera` (no mock of the library).

References: the pushed pixels (bit-exact playback), the pinhole closed form for deprojection, and a
forward projection of the depth image into the colour camera for the aligned depth.
"""

from __future__ import annotations

import gc
import time
from types import SimpleNamespace

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2")

from vinejax.camera_model import (  # noqa: E402
    CameraSetup,
    Intrinsics,
    nominal_px_per_mm,  # noqa: E402
)
from vinejax.drivers.realsense import RealSenseCamera, deproject_pixel  # noqa: E402
from vinejax.errors import CameraError  # noqa: E402
from vinejax.sim.camera import SimTrussCamera  # noqa: E402

W, H = 320, 240
COLOUR = dict(fx=300.0, fy=300.0, ppx=160.0, ppy=120.0)
DEPTH = dict(fx=250.0, fy=250.0, ppx=158.0, ppy=121.0)
TX = 0.015  # depth -> colour translation along x, metres (a D435 has ~15 mm)
Z_NEAR, Z_FAR = 0.5, 0.8  # left / right half of the depth image, metres
DEPTH_UNITS = 0.001
N_FRAMES = 3


def _rs_intr(p: dict) -> "rs.intrinsics":
    i = rs.intrinsics()
    i.width, i.height = W, H
    i.fx, i.fy, i.ppx, i.ppy = p["fx"], p["fy"], p["ppx"], p["ppy"]
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _stream(kind, uid: int, fmt, bpp: int, intr: dict) -> "rs.video_stream":
    s = rs.video_stream()
    s.type, s.index, s.uid = kind, 0, uid
    s.width, s.height, s.fps, s.bpp, s.fmt = W, H, 30, bpp, fmt
    s.intrinsics = _rs_intr(intr)
    return s


def _depth_image() -> np.ndarray:
    d = np.full((H, W), round(Z_FAR / DEPTH_UNITS), np.uint16)
    d[:, : W // 2] = round(Z_NEAR / DEPTH_UNITS)
    return d


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A .db3 recording of a software D435 look-alike: N_FRAMES random colour frames + a two-plane depth."""
    path = tmp_path_factory.mktemp("rs") / "truss.db3"
    dev = rs.software_device()
    depth_sensor, colour_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    dprof = depth_sensor.add_video_stream(_stream(rs.stream.depth, 0, rs.format.z16, 2, DEPTH))
    cprof = colour_sensor.add_video_stream(_stream(rs.stream.color, 1, rs.format.rgb8, 3, COLOUR))
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    ex = rs.extrinsics()
    ex.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    ex.translation = [TX, 0.0, 0.0]
    dprof.register_extrinsics_to(cprof, ex)
    recorder = rs.recorder(str(path), dev)
    sync = rs.syncer()
    depth_sensor.open(dprof)
    colour_sensor.open(cprof)
    depth_sensor.start(sync)
    colour_sensor.start(sync)
    rng = np.random.default_rng(7)
    images, depth = [], _depth_image()
    for k in range(N_FRAMES):
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        images.append(rgb)
        for sensor, prof, pix, bpp in ((depth_sensor, dprof, depth, 2), (colour_sensor, cprof, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = pix, W * bpp, bpp
            f.timestamp, f.frame_number = k * 33.3, k
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = DEPTH_UNITS
            sensor.on_video_frame(f)
        sync.wait_for_frames(2000)
    for s in (depth_sensor, colour_sensor):
        s.stop()
        s.close()
    del recorder, dev
    gc.collect()
    time.sleep(0.2)
    assert path.is_file() and path.stat().st_size > 0
    return SimpleNamespace(path=path, images=images, depth=depth)


def test_playback_is_bit_exact_with_intrinsics_and_scale(recording):
    with RealSenseCamera(recording=recording.path, timeout_s=10.0) as cam:
        assert cam.intrinsics == Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=W, height=H,
                                            dist=(0.0,) * 5)
        assert cam.depth_scale == pytest.approx(DEPTH_UNITS, rel=1e-6)
        for k in range(N_FRAMES):
            frame = cam.get_frame()
            assert frame.frame_number == k
            assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (H, W, 3)
            np.testing.assert_array_equal(frame.rgb, recording.images[k])
            assert frame.depth_m.shape == (H, W) and frame.depth_m.dtype == np.float32


def test_depth_is_aligned_to_colour(recording):
    """Aligned depth vs a forward projection of the two planes into the colour camera."""
    with RealSenseCamera(recording=recording.path, timeout_s=10.0) as cam:
        depth = cam.get_frame().depth_m
    # Right edge of the near plane (depth column W/2 - 1/2) seen in colour: u = fx (X + tx) / Z + cx.
    x_edge = (W / 2 - 0.5 - DEPTH["ppx"]) / DEPTH["fx"] * Z_NEAR
    u_edge = COLOUR["fx"] * (x_edge + TX) / Z_NEAR + COLOUR["ppx"]
    u = np.arange(W)[None, :].repeat(H, 0)
    expected = np.where(u < u_edge, Z_NEAR, Z_FAR)
    away = np.abs(u - u_edge) > 3
    valid = depth > 0
    assert valid[away].mean() > 0.95  # rs.align leaves a few hole columns
    np.testing.assert_allclose(depth[away & valid], expected[away & valid], atol=DEPTH_UNITS)
    # Without alignment the depth image comes back as recorded (edge at column W/2).
    with RealSenseCamera(recording=recording.path, timeout_s=10.0, align=False) as cam:
        raw = cam.get_frame().depth_m
    np.testing.assert_allclose(raw, recording.depth * np.float32(DEPTH_UNITS), rtol=1e-6)


def test_frames_stop_raise_camera_error(recording):
    cam = RealSenseCamera(recording=recording.path, timeout_s=10.0)  # generous: a loaded machine
    for _ in range(N_FRAMES):
        cam.get_frame()
    cam.timeout_s = 0.5
    with pytest.raises(CameraError, match="no frame within"):
        cam.get_frame()
    cam.close()
    with pytest.raises(CameraError, match="closed"):
        cam.get_frame()


def test_deprojection_matches_pinhole(recording):
    rng = np.random.default_rng(1)
    with RealSenseCamera(recording=recording.path, timeout_s=10.0) as cam:
        for _ in range(20):
            x, y, z = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(0.2, 2.0)
            expected = [(x - 160.0) / 300.0 * z, (y - 120.0) / 300.0 * z, z]
            np.testing.assert_allclose(cam.deproject((x, y), z), expected, rtol=1e-5, atol=1e-7)
            np.testing.assert_allclose(deproject_pixel(cam.intrinsics, (x, y), z), expected,
                                       rtol=1e-5, atol=1e-7)
    with pytest.raises(Exception, match="depth"):
        deproject_pixel(cam.intrinsics, (1.0, 2.0), 0.0)


def test_bad_sources_give_clear_errors(tmp_path):
    with pytest.raises(CameraError, match="no such recording"):
        RealSenseCamera(recording=tmp_path / "missing.db3")
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a recording" * 10)
    with pytest.raises(CameraError, match="cannot start"):
        RealSenseCamera(recording=junk)
    if rs.context().query_devices().size() == 0:
        with pytest.raises(CameraError, match="no RealSense camera found"):
            RealSenseCamera()
    else:  # pragma: no cover - only with a camera attached
        with pytest.raises(CameraError, match="no RealSense camera with serial"):
            RealSenseCamera("000000000000")


def _fake_truss(setup: CameraSetup, seed: int) -> SimpleNamespace:
    """A stand-in truss (image + masks) to test the camera alone; the generator has its own tests."""
    rng = np.random.default_rng(seed)
    w, h = setup.intrinsics.width, setup.intrinsics.height
    stem = np.zeros((h, w), bool)
    stem[300:304, 400:900] = True
    tom = np.zeros((h, w), bool)
    tom[400:480, 500:580] = True
    return SimpleNamespace(image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), stem_mask=stem, tomato_mask=tom)


def test_sim_camera_depth_matches_calibration():
    setup = CameraSetup.load()
    cam = SimTrussCamera(setup, source=lambda k: _fake_truss(setup, k), stop_after=2)
    T = setup.T_base_cam
    cam_height = T[2, 3] - setup.table_height_m
    ped_h = setup.peduncle_z_m
    # Straight-down camera: the plane z = h is at depth (camera height - h) everywhere.
    np.testing.assert_allclose(setup.plane_depth(0.0), cam_height, rtol=1e-6)
    assert nominal_px_per_mm(setup) == pytest.approx(910.0 / ((T[2, 3] - ped_h) * 1000.0))
    frame = cam.get_frame()
    truss = cam.last_truss
    np.testing.assert_array_equal(frame.rgb, truss.image)
    assert frame.intrinsics == setup.intrinsics
    on = truss.stem_mask | truss.tomato_mask
    np.testing.assert_allclose(frame.depth_m[on], T[2, 3] - ped_h, rtol=1e-6)
    np.testing.assert_allclose(frame.depth_m[~on], cam_height, rtol=1e-6)
    # A stem pixel lifted with its depth lands on the peduncle plane in the base frame.
    y, x = np.argwhere(truss.stem_mask)[0]
    p_cam = cam.deproject((x, y), frame.depth_m[y, x])
    p_base = T[:3, :3] @ p_cam + T[:3, 3]
    assert p_base[2] == pytest.approx(ped_h, abs=1e-6)
    cam.get_frame()
    with pytest.raises(CameraError, match="unplugged"):
        cam.get_frame()
