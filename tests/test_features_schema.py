"""The features JSON schema: a wrong type is a one-line InputError naming the field; a bad file in
a `vinejax plan` batch costs one line and the good ones are still planned."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

from vinejax.cli import main
from vinejax.errors import InputError
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry.toy import random_truss


@pytest.fixture(scope="module")
def good() -> dict:
    return random_truss(0).to_json()


def _with(d: dict, path: str, value) -> dict:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node = d
    for key in head:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return d


BAD = [
    ("peduncle", [[1.0, 2.0], [3.0, 4.0]], "peduncle: expected an object"),
    ("image_size", [5], "image_size: expected [width, height]"),
    ("image_size", [640, "480"], "image_size"),
    ("timing_ms", [1.0, 2.0], "timing_ms: expected an object"),
    ("timing_ms", {"detect": "fast"}, "timing_ms.detect: expected a finite number"),
    ("grasp", {"found": True}, "grasp: a found grasp needs 'xy'"),
    ("grasp", {"found": "yes"}, "grasp.found: must be true or false"),
    ("grasp", [1, 2], "grasp: expected an object"),
    ("tomatoes", {"center": [1, 2]}, "tomatoes: expected a list"),
    ("tomatoes.0", {"center": [1, 2]}, "tomatoes[0]: needs 'center'"),
    ("tomatoes.0.radius", "12", "tomatoes[0].radius: expected a finite number"),
    ("tomatoes.0.center", [1.0], "tomatoes[0].center: expected [x, y]"),
    ("tomatoes.0.center", [], "tomatoes[0].center"),
    ("peduncle.path", "abc", "peduncle.path: expected numbers"),
    ("peduncle.path", [[1, 2], [3]], "peduncle.path"),
    ("peduncle.branches", {"a": 1}, "peduncle.branches: expected a list"),
    ("peduncle.branches", [[[0, 0], [1, float("nan")]]], "peduncle.branches[0]: contains NaN"),
    ("px_per_mm", 1e-9, "px_per_mm = 1e-09 is outside the plausible range"),
    ("px_per_mm", 0.05, "outside the plausible range"),
    ("px_per_mm", "2", "px_per_mm"),
    ("px_per_mm", None, "'px_per_mm' is missing"),
    ("status", 3, "status: expected a string"),
    ("image", 7, "image: must be a file name"),
    ("trusses", {"a": 1}, "trusses: expected a list"),
    ("trusses", [{"px_per_mm": 1.5, "peduncle": []}], "trusses[0]: peduncle: expected an object"),
]


@pytest.mark.parametrize("path,value,match", BAD, ids=[f"{p}={json.dumps(v)}" for p, v, _ in BAD])
def test_wrong_type_is_one_line_naming_the_field(good, path, value, match):
    with pytest.raises(InputError, match=re.escape(match)) as e:
        TrussFeatures.from_json(_with(good, path, value))
    assert "\n" not in str(e.value)


def test_good_record_round_trips_and_null_means_absent(good):
    f = TrussFeatures.from_json(good)
    g = TrussFeatures.from_json(f.to_json())
    np.testing.assert_array_equal(f.centers, g.centers)
    np.testing.assert_array_equal(f.peduncle, g.peduncle)
    assert len(g.branches) == len(f.branches)
    bare = TrussFeatures.from_json({"px_per_mm": 1.5, "tomatoes": None, "peduncle": None, "grasp": None,
                                    "timing_ms": None, "image_size": None, "trusses": None})
    assert bare.centers.shape == (0, 2) and bare.peduncle.shape == (0, 2) and bare.branches == []
    several = _with(good, "trusses", [good, good])
    assert TrussFeatures.from_json(several).extra["trusses"] == [good, good]  # kept as given
    grasp = Grasp2D.from_json({"found": True, "xy": [3, 4], "angle": 0.5, "score": 1})
    assert grasp.found and grasp.extra == {"score": 1} and np.allclose(grasp.xy, [3, 4])


def test_plan_batch_goes_on_after_a_bad_file(good, tmp_path, capsys):
    (tmp_path / "good.json").write_text(json.dumps(good))
    (tmp_path / "bad.json").write_text(json.dumps(_with(good, "peduncle", [[1.0, 2.0]])))
    (tmp_path / "tiny.json").write_text(json.dumps(_with(good, "px_per_mm", 0.05)))
    (tmp_path / "empty.json").write_text(json.dumps(_with(good, "status", "no_truss")))
    out = tmp_path / "out"
    files = [str(tmp_path / n) for n in ("good.json", "bad.json", "tiny.json", "empty.json")]
    assert main(["plan", *files, "--out", str(out)]) == 1
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.startswith("failed:")]
    assert len(err) == 3, err
    assert "bad.json" in err[0] and "peduncle" in err[0]
    assert "tiny.json" in err[1] and "px_per_mm" in err[1]
    assert "empty.json" in err[2] and "no_truss" in err[2]
    assert json.loads((out / "good.json").read_text())["grasp"]["found"] in (True, False)
    assert not (out / "bad.json").exists() and not (out / "empty.json").exists()
    # one bad file alone: the one-line error and exit status 2
    assert main(["plan", str(tmp_path / "bad.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vinejax: error:") and len(err.splitlines()) == 1
