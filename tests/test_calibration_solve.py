"""The eye-on-base solver against synthetic ground truth (and OpenCV's closed forms on the same data)."""

from __future__ import annotations

import numpy as np
import pytest
from jax_compiles import assert_no_recompile
from reference_px150_fk import LOWER, UPPER, px150_ar_tag_fk

from vinejax.calibration.fk import marker_link_fk, marker_link_limits
from vinejax.calibration.handeye import all_closed_form
from vinejax.calibration.lie import invert, make_transform, matrix_to_rotvec, transform_error
from vinejax.calibration.marker import marker_pose_pnp
from vinejax.calibration.samples import CalibrationSamples
from vinejax.calibration.solve import SolveOptions, calibrate, predicted_covariance
from vinejax.calibration.synthetic import TICK_RAD, make_samples, random_truth, synthetic_dataset
from vinejax.errors import CalibrationError, InputError

N_TRIALS = 20


@pytest.fixture(scope="module")
def fk():
    return marker_link_fk()[0]


@pytest.fixture(scope="module")
def trials(fk):
    """20 data sets: 15 poses, 0.5 px corner noise, one-tick encoder noise."""
    return [synthetic_dataset(100 + k, fk, n_poses=15) for k in range(N_TRIALS)]


def _fk_batch(fk, q):
    import jax

    return np.asarray(jax.vmap(fk)(np.asarray(q, np.float32)), float)


def test_reference_fk_matches_urdf_chain(fk):
    q = np.random.default_rng(0).uniform(-1.5, 1.5, (64, 5))
    np.testing.assert_allclose(_fk_batch(fk, q), _fk_batch(px150_ar_tag_fk, q), atol=2e-6)
    # the published home-pose position of ar_tag_link: ee_arm at x = 0.05+0.15+0.065+0.043, tag −0.017 / +0.04155
    np.testing.assert_allclose(_fk_batch(fk, np.zeros((1, 5)))[0, :3, 3], [0.291, 0.0, 0.29612], atol=1e-6)
    # the limits the calibration reads from the URDF match the published table
    lower, upper = marker_link_limits()
    np.testing.assert_allclose(lower, LOWER, atol=1e-4)
    np.testing.assert_allclose(upper, UPPER, atol=1e-4)


def test_noiseless_samples_give_the_truth_exactly(fk):
    samples, truth, _ = synthetic_dataset(7, fk, n_poses=12, pixel_noise_px=0.0, joint_noise_rad=0.0)
    r = calibrate(samples, fk)
    dt, dr = transform_error(r.T_base_cam, truth.T_base_cam)
    assert dt < 1e-5 and dr < 1e-5
    dt, dr = transform_error(r.T_ee_marker, truth.T_ee_marker)
    assert dt < 1e-5 and dr < 1e-5
    assert r.rms_px < 1e-3 and r.rejected == []


def test_15_poses_within_1mm_0p1deg_and_better_than_every_opencv_method(fk, trials):
    ours, cv = [], {}
    for samples, truth, _ in trials:
        r = calibrate(samples, fk)
        assert r.rejected == []
        ours.append(transform_error(r.T_base_cam, truth.T_base_cam))
        T_be = _fk_batch(fk, samples.joints)
        T_cm = np.array([marker_pose_pnp(c, samples.intrinsics, samples.marker).T_cam_marker for c in samples.corners])
        for name, (T_bc, _) in all_closed_form(T_be, T_cm).items():
            cv.setdefault(name, []).append(transform_error(T_bc, truth.T_base_cam))
    med_t, med_r = np.median(np.array(ours), axis=0)
    assert med_t < 1e-3 and np.degrees(med_r) < 0.1
    assert set(cv) >= {"tsai", "park", "horaud", "andreff", "daniilidis", "rw_shah", "rw_li"}
    for name, errs in cv.items():
        errs = np.array(errs) if len(errs) == N_TRIALS else np.full((N_TRIALS, 2), np.inf)
        cv_t, cv_r = np.median(errs, axis=0)
        assert med_t < cv_t and med_r < cv_r, name


def test_reported_std_matches_the_actual_errors(fk, trials):
    """Errors normalised by the reported std devs have an RMS near 1 (covariance is calibrated)."""
    z = []
    for samples, truth, _ in trials:
        r = calibrate(samples, fk)
        # left-increment rotation error in the base frame, as the std devs are reported
        d_rot = np.degrees(matrix_to_rotvec(r.T_base_cam[:3, :3] @ truth.T_base_cam[:3, :3].T))
        d_t = (r.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3]) * 1e3
        z.append(np.r_[d_rot / r.std["T_base_cam"]["rotation_deg"], d_t / r.std["T_base_cam"]["translation_mm"]])
    rms = np.sqrt(np.mean(np.square(z)))
    assert 0.6 < rms < 1.6, rms


def test_std_grows_with_noise_larger_than_assumed(fk, trials):
    """Corner noise 1.5 px against an assumed 0.5 px: χ²/dof near 9, std scaled ×3, still calibrated."""
    z, scale = [], []
    for k, (_, truth, q) in enumerate(trials[:10]):
        samples = make_samples(truth, fk, q, np.random.default_rng(700 + k), pixel_noise_px=1.5)
        r = calibrate(samples, fk)
        d_rot = np.degrees(matrix_to_rotvec(r.T_base_cam[:3, :3] @ truth.T_base_cam[:3, :3].T))
        d_t = (r.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3]) * 1e3
        z.append(np.r_[d_rot / r.std["T_base_cam"]["rotation_deg"], d_t / r.std["T_base_cam"]["translation_mm"]])
        scale.append(r.noise_scale)
        assert "corner noise" in " ".join(r.warnings)  # the misfit is reported, no cause is blamed
        assert not any(f.matters for f in r.findings)
    assert 2.4 < np.median(scale) < 3.6, scale
    assert 0.6 < np.sqrt(np.mean(np.square(z))) < 1.6


def test_ten_percent_outliers_stay_within_2mm_0p2deg_and_are_named(fk, trials):
    errs = []
    for k, (_, truth, q) in enumerate(trials):
        samples = make_samples(truth, fk, q, np.random.default_rng(500 + k), outlier_fraction=0.1)
        assert len(truth.outliers) == 2
        r = calibrate(samples, fk)
        assert sorted(r.rejected) == truth.outliers
        assert all(r.residuals_px[r.names.index(n)] > 2.0 for n in r.rejected)
        errs.append(transform_error(r.T_base_cam, truth.T_base_cam))
    med_t, med_r = np.median(np.array(errs), axis=0)
    assert med_t < 2e-3 and np.degrees(med_r) < 0.2


def test_outliers_hurt_the_closed_forms_but_not_ours(fk, trials):
    """The outlier sets are hard: every OpenCV closed form ends worse than our robust solve."""
    _, truth, q = trials[0]
    samples = make_samples(truth, fk, q, np.random.default_rng(3), outlier_fraction=0.2)
    ours = transform_error(calibrate(samples, fk).T_base_cam, truth.T_base_cam)
    T_be = _fk_batch(fk, samples.joints)
    T_cm = np.array([marker_pose_pnp(c, samples.intrinsics, samples.marker).T_cam_marker for c in samples.corners])
    for name, (T_bc, _) in all_closed_form(T_be, T_cm).items():
        theirs = transform_error(T_bc, truth.T_base_cam)
        assert theirs[0] > 2 * ours[0] and theirs[1] > ours[1], name
    assert ours[0] < 2e-3


def test_joint_offsets_are_recovered(fk):
    rng = np.random.default_rng(11)
    truth = random_truth(rng)
    truth.joint_offsets = np.radians([0.0, 1.0, -0.8, 0.6, 0.0])
    from vinejax.calibration.poses import generate_poses
    from vinejax.camera_model import CameraSetup

    q = generate_poses(fk, CameraSetup(truth.intrinsics, truth.T_base_cam), 16, T_ee_marker=truth.T_ee_marker, seed=11)
    samples = make_samples(truth, fk, q, rng, pixel_noise_px=0.3, joint_noise_rad=TICK_RAD)
    with pytest.raises(CalibrationError, match="--joint-offsets"):  # ignoring the offsets is refused
        calibrate(samples, fk)
    plain = calibrate(samples, fk, SolveOptions(on_mismatch="warn"))
    assert plain.findings[0].cause == "joint_offsets" and "encoder zero offsets" in plain.warnings[0]
    r = calibrate(samples, fk, SolveOptions(estimate_joint_offsets=True))
    err_off = np.degrees(np.abs(r.joint_offsets - truth.joint_offsets))
    assert err_off.max() < 0.15, err_off
    assert np.all(np.array(r.std["joint_offsets_deg"])[1:4] > 0)
    assert transform_error(r.T_base_cam, truth.T_base_cam)[0] < 1.5e-3
    assert plain.rms_px > 1.5 * r.rms_px  # ignoring the offsets leaves a visible misfit


def test_predicted_covariance_shrinks_with_more_poses(fk, trials):
    _, truth, q = trials[0]
    c8 = predicted_covariance(q[:8], fk, truth.intrinsics, truth.marker, truth.T_base_cam, truth.T_ee_marker)
    c15 = predicted_covariance(q, fk, truth.intrinsics, truth.marker, truth.T_base_cam, truth.T_ee_marker)
    assert np.trace(c15) < np.trace(c8)


# -- bad input -----------------------------------------------------------------------------------

def test_too_few_samples(fk, trials):
    samples = trials[0][0]
    few = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints[:4], samples.corners[:4])
    with pytest.raises(CalibrationError, match="record at least"):
        calibrate(few, fk)


def test_marker_never_seen(fk, trials):
    samples = trials[0][0]
    blind = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints, np.full((15, 4, 2), np.nan))
    with pytest.raises(CalibrationError, match="never seen"):
        calibrate(blind, fk)


def test_pure_translations_are_degenerate(fk):
    """Marker moved without turning: the camera/marker translations cannot be separated."""
    rng = np.random.default_rng(5)
    truth = random_truth(rng)
    T_be = make_transform(np.eye(3), [0.25, 0.0, 0.2])
    # poses of the marker link that differ only by a translation (synthesised directly)
    offsets = rng.uniform(-0.05, 0.05, (12, 3))
    T = np.array([make_transform(np.eye(3), T_be[:3, 3] + o) for o in offsets])
    corners = []
    for Ti in T:
        T_cm = invert(truth.T_base_cam) @ Ti @ truth.T_ee_marker
        p = (T_cm[:3, :3] @ truth.marker.object_points().T).T + T_cm[:3, 3]
        corners.append(np.c_[910 * p[:, 0] / p[:, 2] + 640, 910 * p[:, 1] / p[:, 2] + 360])
    # a FK whose rotation never changes: q[:3] is the position
    import jax.numpy as jnp

    def translating_fk(q):
        eye = jnp.eye(4, dtype=q.dtype)
        return eye.at[:3, 3].set(q[:3])

    samples = CalibrationSamples(truth.intrinsics, truth.marker, np.c_[T[:, :3, 3], np.zeros((12, 2))], corners)
    with pytest.raises(CalibrationError, match="degenerate poses"):
        calibrate(samples, translating_fk)


def test_rotations_about_one_axis_are_degenerate(fk, trials):
    samples = trials[0][0]
    q = np.zeros((10, 5))
    q[:, 0] = np.linspace(-0.5, 0.5, 10)  # waist only
    q[:, 1:4] = [0.2, 0.2, -0.4]
    one_axis = CalibrationSamples(samples.intrinsics, samples.marker, q, np.full((10, 4, 2), 300.0))
    with pytest.raises(CalibrationError, match="one axis"):
        calibrate(one_axis, fk)


def test_bad_option_is_a_clear_error(fk, trials):
    with pytest.raises(CalibrationError, match="unknown loss"):
        calibrate(trials[0][0], fk, SolveOptions(loss="bogus"))


def test_no_nan_for_garbage_corners(fk, trials):
    samples = trials[0][0]
    junk = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints,
                              np.random.default_rng(0).uniform(0, 1280, (15, 4, 2)))
    try:
        r = calibrate(junk, fk)
    except CalibrationError:
        return
    assert np.all(np.isfinite(r.T_base_cam)) and np.all(np.isfinite(r.residuals_px))


def test_fewer_samples_or_rejections_do_not_recompile(fk, trials):
    samples = trials[1][0]
    calibrate(samples, fk)
    sub = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints[:11], samples.corners[:11])
    with assert_no_recompile("fewer samples"):
        calibrate(sub, fk)
        calibrate(sub, fk, SolveOptions(estimate_joint_offsets=True))


def test_batched_solve_is_the_one_set_up_solve(fk, trials):
    """The vmapped LM of several set-ups (what calibrate_many runs on several devices) gives each
    set-up's own solve: every row stops by its own rule."""
    import jax

    from vinejax.calibration import model
    from vinejax.calibration.solve import SolveOptions, _calibrate, _stacked

    opts = SolveOptions()
    with jax.enable_x64(True):
        requests = [next(_calibrate(s, fk, opts, None, None)) for s, *_ in trials[:3]]
        solved = model.levenberg_marquardt_many(*_stacked(requests), fk, opts.loss, opts.iterations)
        for i, (state, prob) in enumerate(requests):
            one = model.levenberg_marquardt(state, prob, fk, opts.loss, opts.iterations)
            for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(solved)):
                assert np.allclose(np.asarray(a), np.asarray(b)[i], rtol=0, atol=1e-9)


def test_calibrate_many_returns_each_set_ups_result_or_error(fk, trials):
    from vinejax.calibration.solve import calibrate_many

    few = CalibrationSamples(trials[0][0].intrinsics, trials[0][0].marker, trials[0][0].joints[:4],
                             trials[0][0].corners[:4])
    got = calibrate_many([trials[1][0], few, trials[2][0]], fk)
    assert isinstance(got[1], CalibrationError) and "distinct samples" in str(got[1])
    for r, (s, *_) in zip((got[0], got[2]), (trials[1], trials[2])):
        assert np.allclose(r.T_base_cam, calibrate(s, fk).T_base_cam, rtol=0, atol=1e-12)
    with pytest.raises(InputError):
        calibrate_many([trials[1][0]], fk, initials=[None, None])
