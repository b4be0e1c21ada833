"""Samples JSON I/O and validation, result files (JSON that CameraSetup loads, easy_handeye YAML)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vinejax.calibration.lie import make_transform, rotvec_to_matrix
from vinejax.calibration.result import easy_handeye_yaml
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import CameraSetup, Intrinsics
from vinejax.errors import InputError

INTR = {"fx": 615.0, "fy": 615.0, "cx": 640.0, "cy": 360.0, "dist": [0, 0, 0, 0, 0], "width": 1280, "height": 720}
MARKER = {"dictionary": "DICT_4X4_50", "id": 26, "size_m": 0.039}


def _doc(n=3):
    rng = np.random.default_rng(0)
    return {"intrinsics": dict(INTR), "marker": dict(MARKER),
            "samples": [{"joints": rng.uniform(-1, 1, 5).tolist(), "corners": rng.uniform(0, 700, (4, 2)).tolist()}
                        for _ in range(n)]}


def test_round_trip(tmp_path):
    doc = _doc()
    doc["samples"][1]["corners"] = None  # a frame where the marker was not found
    s = CalibrationSamples.from_json(doc)
    assert len(s) == 3 and s.seen.tolist() == [True, False, True]
    p = s.save(tmp_path / "s.json")
    t = CalibrationSamples.load(p)
    np.testing.assert_array_equal(t.joints, s.joints)
    np.testing.assert_array_equal(t.corners[[0, 2]], s.corners[[0, 2]])
    assert np.isnan(t.corners[1]).all() and t.names == ["sample 0", "sample 1", "sample 2"]
    assert len(t.only_seen()) == 2
    assert t.intrinsics == Intrinsics.from_json(INTR) and t.marker == MarkerSpec()


def test_design_md_example_parses():
    doc = {"intrinsics": INTR, "marker": MARKER,
           "samples": [{"joints": [0.1, -0.3, 0.4, 0.2, 0.0], "corners": [[1, 2], [3, 4], [5, 6], [7, 8]]}]}
    s = CalibrationSamples.from_json(doc)
    assert s.corners.shape == (1, 4, 2) and s.joints[0, 2] == 0.4


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("marker"), "missing key 'marker'"),
    (lambda d: d["samples"][0].update(joints=[0, 0, 0]), "5 finite angles"),
    (lambda d: d["samples"][0].update(joints=[0, 0, float("nan"), 0, 0]), "5 finite angles"),
    (lambda d: d["samples"][0].update(corners=[[0, 0]] * 3), "4 finite"),
    (lambda d: d["samples"][0].update(corners="abc"), "non-numeric"),
    (lambda d: d["marker"].update(dictionary="DICT_NOPE"), "unknown ArUco dictionary"),
    (lambda d: d["marker"].update(size_m=-1), "size_m"),
    (lambda d: d["intrinsics"].update(fx=-3), "fx, fy must be positive"),
    (lambda d: d.update(samples={"a": 1}), "must be a list"),
])
def test_bad_documents_are_input_errors(mutate, message):
    doc = _doc()
    mutate(doc)
    with pytest.raises(InputError, match=message):
        CalibrationSamples.from_json(doc)


def test_malformed_json_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"intrinsics": {')
    with pytest.raises(InputError, match="not valid JSON"):
        CalibrationSamples.load(p)
    with pytest.raises(InputError, match="no such samples file"):
        CalibrationSamples.load(tmp_path / "missing.json")
    with pytest.raises(InputError, match="is a folder"):
        CalibrationSamples.load(tmp_path)


def test_easy_handeye_yaml_matches_the_transform():
    yaml = pytest.importorskip("yaml")
    from scipy.spatial.transform import Rotation

    T = make_transform(rotvec_to_matrix([2.9, 0.3, -0.2]), [0.22, -0.01, 0.57])
    d = yaml.safe_load(easy_handeye_yaml(T))
    assert d["parameters"]["eye_on_hand"] is False
    tr = d["transformation"]
    R = Rotation.from_quat([tr["qx"], tr["qy"], tr["qz"], tr["qw"]]).as_matrix()
    np.testing.assert_allclose(R, T[:3, :3], atol=1e-8)
    np.testing.assert_allclose([tr["x"], tr["y"], tr["z"]], T[:3, 3], atol=1e-9)


def test_d435_intrinsics_file_loads():
    from vinejax.paths import CALIB_DIR

    d = json.loads((CALIB_DIR / "d435_color_1280x720.json").read_text())
    intr = Intrinsics.from_json(d["intrinsics"])
    assert (intr.width, intr.height) == (1280, 720) and 850 < intr.fx < 960
    default = CameraSetup.load()
    assert default.intrinsics.width == intr.width
