"""``vinejax calibrate``: files written (or not), errors as one line, the --sim chain end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.lie import transform_error
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.calibration.synthetic import synthetic_dataset
from vinejax.camera_model import CameraSetup
from vinejax.cli import main


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    samples, truth, _ = synthetic_dataset(42, marker_link_fk()[0], n_poses=15, outlier_fraction=0.1)
    path = tmp_path_factory.mktemp("cal") / "samples.json"
    samples.save(path)
    return path, samples, truth


def test_calibrate_from_samples_writes_result_and_yaml(dataset, tmp_path, capsys):
    path, _, truth = dataset
    out, yml = tmp_path / "lab.json", tmp_path / "lab.yaml"
    assert main(["calibrate", "--samples", str(path), "--out", str(out), "--yaml", str(yml)]) == 0
    text = capsys.readouterr().out
    assert "rejected as outliers: " + ", ".join(truth.outliers) in text
    setup = CameraSetup.load(out)  # the result is a usable set-up file
    dt, dr = transform_error(setup.T_base_cam, truth.T_base_cam)
    assert dt < 2e-3 and np.degrees(dr) < 0.2
    d = json.loads(out.read_text())
    assert sorted(d["rejected"]) == truth.outliers
    assert set(d["residuals_px"]) == {f"pose {i:02d}" for i in range(15)}
    assert d["rms_px"] < 1.0 and len(d["std"]["T_base_cam"]["translation_mm"]) == 3
    assert d["warnings"] == [] and not any(t["matters"] for t in d["mismatch_tests"])
    assert np.asarray(d["T_ee_marker"]).shape == (4, 4)
    assert "transformation:" in yml.read_text()


def test_existing_output_is_not_overwritten_without_force(dataset, tmp_path, capsys):
    path, _, _ = dataset
    out = tmp_path / "keep.json"
    out.write_text("precious")
    assert main(["calibrate", "--samples", str(path), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_text() == "precious"
    assert main(["calibrate", "--samples", str(path), "--out", str(out), "--force"]) == 0
    assert "T_base_cam" in json.loads(out.read_text())


def _fails_without_output(args, tmp_path, capsys, message):
    out = tmp_path / "r.json"
    assert main(["calibrate", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vinejax: error: ") and message in err and "Traceback" not in err
    assert err.count("\n") == 1
    assert not out.exists()


def test_malformed_json(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    _fails_without_output(["--samples", str(bad)], tmp_path, capsys, "not valid JSON")


def test_samples_path_is_a_folder(tmp_path, capsys):
    folder = tmp_path / "samples_dir"
    folder.mkdir()
    _fails_without_output(["--samples", str(folder)], tmp_path, capsys, "is a folder")


@pytest.mark.parametrize("content, message", [(None, "is a folder"), ("[1, 2]", "expected a JSON object"),
                                              ('{"intrinsics": 3, "T_base_cam": []}', "intrinsics"),
                                              ("\x89PNG", "not valid JSON")])
def test_bad_setup_file(tmp_path, capsys, content, message):
    setup = tmp_path / "setup.json"
    if content is None:
        setup.mkdir()
    else:
        setup.write_text(content)
    _fails_without_output(["--sim", "--quiet", "--setup", str(setup)], tmp_path, capsys, message)


def test_result_never_replaces_the_samples_even_with_force(dataset, tmp_path, capsys):
    _, samples, _ = dataset
    path = tmp_path / "s.json"
    samples.save(path)
    before = path.read_text()
    assert main(["calibrate", "--samples", str(path), "--out", str(path), "--force", "--quiet"]) == 2
    assert "same file" in capsys.readouterr().err
    assert path.read_text() == before


def test_marker_never_seen(dataset, tmp_path, capsys):
    _, samples, _ = dataset
    blind = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints, np.full((15, 4, 2), np.nan))
    p = blind.save(tmp_path / "blind.json")
    _fails_without_output(["--samples", str(p)], tmp_path, capsys, "never seen")


def test_too_few_samples(dataset, tmp_path, capsys):
    _, samples, _ = dataset
    few = CalibrationSamples(samples.intrinsics, samples.marker, samples.joints[:3], samples.corners[:3])
    p = few.save(tmp_path / "few.json")
    _fails_without_output(["--samples", str(p)], tmp_path, capsys, "record at least")


def test_wrong_marker_size_is_refused_naming_it_and_accepted_on_request(dataset, tmp_path, capsys):
    _, samples, truth = dataset
    wrong = CalibrationSamples(samples.intrinsics, MarkerSpec(size_m=0.035), samples.joints, samples.corners,
                               samples.names)
    p = wrong.save(tmp_path / "wrong_size.json")
    _fails_without_output(["--samples", str(p)], tmp_path, capsys, "wrong marker size: the corners fit a 39")
    out = tmp_path / "accepted.json"
    assert main(["calibrate", "--samples", str(p), "--out", str(out), "--accept-mismatch"]) == 0
    err = capsys.readouterr().err
    assert "vinejax: warning: set-up mismatch" in err and "wrong marker size" in err
    d = json.loads(out.read_text())
    assert "wrong marker size" in d["warnings"][0] and d["reduced_chi2"] > 4
    assert d["mismatch_tests"][0]["cause"] == "marker_size" and d["mismatch_tests"][0]["matters"]


def test_joints_in_degrees_are_refused_naming_it(dataset, tmp_path, capsys):
    _, samples, _ = dataset
    deg = CalibrationSamples(samples.intrinsics, samples.marker, np.degrees(samples.joints), samples.corners)
    p = deg.save(tmp_path / "degrees.json")
    _fails_without_output(["--samples", str(p)], tmp_path, capsys, "look like degrees")


def test_camera_needs_arm_and_missing_port(dataset, tmp_path, capsys):
    path, _, _ = dataset
    _fails_without_output(["--samples", str(path), "--camera", "123"], tmp_path, capsys, "--camera goes with --arm")
    _fails_without_output(["--arm", "/dev/does-not-exist"], tmp_path, capsys, "")


@pytest.mark.slow
def test_sim_end_to_end(tmp_path, capsys):
    """Emulated servos (dynamixel-sdk over a pty) + rendered frames → samples file → result near the truth."""
    out = tmp_path / "sim.json"
    assert main(["calibrate", "--sim", "--poses", "8", "--seed", "3", "--quiet", "--out", str(out)]) == 0
    samples = CalibrationSamples.load(tmp_path / "sim.samples.json")
    assert len(samples) == 8 and samples.seen.sum() >= 7  # planned with the nominal set-up, not the truth
    d = json.loads(out.read_text())
    dt, dr = transform_error(np.asarray(d["T_base_cam"]), np.asarray(d["sim_truth"]["T_base_cam"]))
    assert dt < 2e-3 and np.degrees(dr) < 0.2, (dt, np.degrees(dr))
    assert "error against the simulated truth" in capsys.readouterr().out
