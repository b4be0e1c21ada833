"""Set-up mistakes a user can make: each one gives a correct answer within its reported 3σ, or a refusal
(and in "warn" mode a warning) that names the cause. Synthetic data with pinned seeds; the truth is known."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.lie import matrix_to_rotvec
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.calibration.solve import SolveOptions, calibrate
from vinejax.calibration.synthetic import make_samples, synthetic_dataset
from vinejax.errors import CalibrationError

SEEDS = (200, 201)
WARN = SolveOptions(on_mismatch="warn")


@pytest.fixture(scope="module")
def fk():
    return marker_link_fk()[0]


@pytest.fixture(scope="module", params=SEEDS)
def data(request, fk):
    return synthetic_dataset(request.param, fk, n_poses=15) + (request.param,)


def _z(r, truth) -> np.ndarray:
    """Error of T_base_cam in units of its reported std (6,): rotation (base frame), translation."""
    d_rot = np.degrees(matrix_to_rotvec(r.T_base_cam[:3, :3] @ truth.T_base_cam[:3, :3].T))
    d_t = (r.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3]) * 1e3
    return np.r_[d_rot / r.std["T_base_cam"]["rotation_deg"], d_t / r.std["T_base_cam"]["translation_mm"]]


def _with_intrinsics(s: CalibrationSamples, **change) -> CalibrationSamples:
    return dataclasses.replace(s, intrinsics=dataclasses.replace(s.intrinsics, **change))


def test_correct_set_up_is_within_3_sigma_and_quiet(fk, data):
    samples, truth, _, _ = data
    r = calibrate(samples, fk)
    assert np.abs(_z(r, truth)).max() < 3.0
    assert r.warnings == [] and not any(f.matters for f in r.findings)
    assert {f.cause for f in r.findings} == {"marker_size", "focal_length", "principal_point", "joint_offsets"}


@pytest.mark.parametrize("size_mm", [35.0, 43.0])
def test_wrong_marker_size_is_refused_with_the_measured_size(fk, data, size_mm):
    samples, truth, _, _ = data
    wrong = dataclasses.replace(samples, marker=MarkerSpec(size_m=size_mm / 1e3))
    with pytest.raises(CalibrationError, match=f"wrong marker size: the corners fit a 39.[01] ± 0.1 mm marker, "
                                               f"not the {size_mm:.1f} mm given"):
        calibrate(wrong, fk)
    r = calibrate(wrong, fk, WARN)
    assert r.findings[0].cause == "marker_size" and "wrong marker size" in r.warnings[0]
    assert abs(r.findings[0].estimate["marker_size_mm"] - 39.0) < 0.3
    # the answer it warns about is indeed wrong beyond its statistical σ (before the widening)
    assert np.abs(_z(r, truth)).max() * r.mismatch_scale > 3.0


@pytest.mark.parametrize("mistake", ["marker_size", "focal_length", "principal_point"])
def test_accepted_mismatch_widens_the_std_to_cover_its_error(fk, data, mistake):
    samples, truth, _, _ = data
    wrong = {"marker_size": lambda s: dataclasses.replace(s, marker=MarkerSpec(size_m=35e-3)),
             "focal_length": lambda s: _with_intrinsics(s, fx=s.intrinsics.fx * 1.05),
             "principal_point": lambda s: _with_intrinsics(s, cx=s.intrinsics.cx + 40, cy=s.intrinsics.cy - 30),
             }[mistake](samples)
    r = calibrate(wrong, fk, WARN)
    f = r.findings[0]
    assert f.cause == mistake and f.matters
    assert r.mismatch_scale == pytest.approx(max(g.impact_sigma for g in r.findings if g.matters))
    assert r.mismatch_scale > 3.0 and any("widened" in w for w in r.warnings)
    # the widened σ covers the true error; the statistical σ alone did not
    z = np.abs(_z(r, truth))
    assert z.max() < 3.0 and z.max() * r.mismatch_scale > 3.0
    sd = np.sqrt(np.diag(r.covariance))
    np.testing.assert_allclose(np.degrees(sd[:3]), r.std["T_base_cam"]["rotation_deg"], rtol=1e-9)
    np.testing.assert_allclose(sd[3:6] * 1e3, r.std["T_base_cam"]["translation_mm"], rtol=1e-9)


def test_a_correct_set_up_is_not_widened(fk, data):
    samples, _, _, _ = data
    assert calibrate(samples, fk, WARN).mismatch_scale == 1.0


@pytest.mark.parametrize("factor", [1.05, 0.95])
def test_wrong_focal_length_is_refused_with_the_fitted_one(fk, data, factor):
    samples, truth, _, _ = data
    wrong = _with_intrinsics(samples, fx=samples.intrinsics.fx * factor)
    with pytest.raises(CalibrationError, match="wrong intrinsics: the corners fit fx, fy"):
        calibrate(wrong, fk)
    r = calibrate(wrong, fk, WARN)
    est = r.findings[0].estimate
    assert r.findings[0].cause == "focal_length"
    assert abs(est["fx"] / truth.intrinsics.fx - 1) < 0.01 and abs(est["fy"] / truth.intrinsics.fy - 1) < 0.01


def test_wrong_principal_point_is_refused_with_the_fitted_one(fk, data):
    samples, truth, _, _ = data
    wrong = _with_intrinsics(samples, cx=samples.intrinsics.cx + 40, cy=samples.intrinsics.cy - 30)
    with pytest.raises(CalibrationError, match="principal point"):
        calibrate(wrong, fk)
    est = calibrate(wrong, fk, WARN).findings[0].estimate
    assert abs(est["cx"] - truth.intrinsics.cx) < 5 and abs(est["cy"] - truth.intrinsics.cy) < 5


def test_shoulder_offset_is_named_and_joint_offsets_fix_it(fk, data):
    samples, truth, q, seed = data
    truth = dataclasses.replace(truth, joint_offsets=np.radians([0.0, 3.0, 0.0, 0.0, 0.0]))
    off = make_samples(truth, fk, q, np.random.default_rng(seed + 1))
    with pytest.raises(CalibrationError, match=r"joint offsets \(shoulder \+(2\.[6-9]|3\.[0-4])°.*--joint-offsets"):
        calibrate(off, fk)
    warned = calibrate(off, fk, WARN)
    f = warned.findings[0]
    assert f.cause == "joint_offsets" and abs(f.estimate["shoulder_deg"] - 3.0) < 0.3
    assert f.kept == warned.rejected  # the "outliers" of the plain fit were good samples
    r = calibrate(off, fk, SolveOptions(estimate_joint_offsets=True))
    assert r.rejected == [] and r.warnings == []
    assert abs(np.degrees(r.joint_offsets[1]) - 3.0) < 3 * r.std["joint_offsets_deg"][1] + 0.05
    assert np.abs(_z(r, truth)).max() < 3.0


def test_duplicated_samples_do_not_shrink_the_uncertainty(fk, data):
    samples, truth, _, _ = data
    once = calibrate(samples, fk)
    tenfold = CalibrationSamples(samples.intrinsics, samples.marker, np.tile(samples.joints, (10, 1)),
                                 np.tile(samples.corners, (10, 1, 1)))
    r = calibrate(tenfold, fk)
    for key in ("translation_mm", "rotation_deg"):
        np.testing.assert_allclose(r.std["T_base_cam"][key], once.std["T_base_cam"][key], rtol=1e-6)
    assert len(r.names) == 15 and sum(map(len, r.repeats.values())) == 135
    assert "135 samples repeat an earlier pose" in r.warnings[0] and "15 distinct poses" in r.warnings[0]
    assert np.abs(_z(r, truth)).max() < 3.0


def test_joints_in_degrees_are_refused_as_such(fk, data):
    samples = data[0]
    with pytest.raises(CalibrationError, match="look like degrees"):
        calibrate(dataclasses.replace(samples, joints=np.degrees(samples.joints)), fk)


def test_joint_beyond_the_urdf_limits_is_refused(fk, data):
    from vinejax.calibration.fk import marker_link_limits

    samples = data[0]
    q = samples.joints.copy()
    q[3, 1] = 2.5  # shoulder: URDF range about [-1.97, 1.94] rad
    with pytest.raises(CalibrationError, match="shoulder reads 2.50 in 'pose 03', outside its limits"):
        calibrate(dataclasses.replace(samples, joints=q), fk, joint_limits=marker_link_limits())


def test_swapped_corner_coordinates_are_refused_as_such(fk, data):
    samples = data[0]
    with pytest.raises(CalibrationError, match="x and y look swapped"):
        calibrate(dataclasses.replace(samples, corners=samples.corners[..., ::-1].copy()), fk)
    with pytest.raises(CalibrationError, match="counter-clockwise"):  # reversed corner order
        calibrate(dataclasses.replace(samples, corners=samples.corners[:, ::-1].copy()), fk)


def test_corners_outside_the_image_name_the_resolution(fk, data):
    samples = data[0]
    small = _with_intrinsics(samples, width=640, height=360)  # intrinsics of another stream
    with pytest.raises(CalibrationError, match="corners outside the 640×360 image of the intrinsics"):
        calibrate(small, fk)
