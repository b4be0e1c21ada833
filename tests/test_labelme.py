"""LabelMe labels: the paper authors' real label, round trips, malformed files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.labelme import (
    features_to_labelme,
    group_ids,
    labelme_to_features,
    read_labelme,
    read_labelme_trusses,
    read_px_per_mm,
    write_labelme,
)


def test_real_003_label(real_dir):
    f = read_labelme(real_dir / "003.json")
    raw = json.loads((real_dir / "003.json").read_text())
    assert f.centers.shape == (5, 2) and f.junctions.shape == (4, 2) and f.ends.shape == (1, 2)
    assert f.px_per_mm == pytest.approx(json.loads((real_dir / "003_info.json").read_text())["px_per_mm"])
    first = next(s for s in raw["shapes"] if s["label"] == "tomato")
    (cx, cy), (px, py) = first["points"]
    assert np.allclose(f.centers[0], [cx, cy])
    assert f.radii[0] == pytest.approx(np.hypot(px - cx, py - cy))
    # 36-39 mm radius tomatoes at 1.70 px/mm
    assert np.all((f.radii / f.px_per_mm > 34) & (f.radii / f.px_per_mm < 40))
    assert np.allclose(f.ends[0], [560.0, 195.51020408163265])
    assert f.image == "003.png" and f.image_size == (1280, 720)


def _features() -> TrussFeatures:
    ped = np.array([[100.0, 100.0], [200.0, 110.0], [300.0, 150.0], [400.0, 160.0]])
    return TrussFeatures(
        px_per_mm=1.5, centers=np.array([[150.0, 160.0], [320.0, 90.0]]), radii=np.array([40.0, 45.5]),
        peduncle=ped, junctions=np.array([ped[1], ped[2]]), ends=ped[[0, -1]],
        branches=[np.array([ped[1], [150.0, 160.0]]), np.array([ped[2], [320.0, 90.0]])],
        image_size=(640, 480))


def test_write_read_round_trip(tmp_path):
    f = _features()
    write_labelme(tmp_path / "a.json", f)
    (tmp_path / "a_info.json").write_text(json.dumps({"px_per_mm": 1.5}))
    g = read_labelme(tmp_path / "a.json")
    for name in ("centers", "radii", "peduncle", "junctions", "ends"):
        assert np.allclose(getattr(g, name), getattr(f, name)), name
    assert len(g.branches) == 2 and np.allclose(g.branches[1], f.branches[1])
    assert g.px_per_mm == 1.5 and g.image == "a.png" and g.image_size == (640, 480)


def test_paper_style_label_without_stem():
    d = features_to_labelme(_features(), "b.png", with_stem=False)
    assert {s["label"] for s in d["shapes"]} == {"tomato", "junction", "end"}
    g = read_labelme_dict(d)
    assert len(g.peduncle) == 0 and g.junctions.shape == (2, 2)


def read_labelme_dict(d):
    return labelme_to_features(d, 2.0)


def test_junctions_sorted_along_peduncle():
    f = _features()
    d = features_to_labelme(f, "c.png")
    j = [s for s in d["shapes"] if s["label"] == "junction"]
    d["shapes"] = [s for s in d["shapes"] if s["label"] != "junction"] + j[::-1]
    g = read_labelme_dict(d)
    assert np.allclose(g.junctions, f.junctions)


def test_several_trusses_by_group_id(tmp_path):
    f = _features()
    g = TrussFeatures(px_per_mm=1.5, centers=f.centers[:1] + 200.0, radii=f.radii[:1],
                      peduncle=f.peduncle + 200.0, junctions=f.junctions[:1] + 200.0, ends=f.ends + 200.0,
                      branches=[], image_size=(640, 480))
    write_labelme(tmp_path / "two.json", [f, g])
    d = json.loads((tmp_path / "two.json").read_text())
    assert {s["group_id"] for s in d["shapes"]} == {0, 1} and group_ids(d) == [0, 1]
    first, second = read_labelme_trusses(tmp_path / "two.json", px_per_mm=1.5)
    for name in ("centers", "radii", "peduncle", "junctions", "ends"):
        assert np.allclose(getattr(first, name), getattr(f, name)), name
        assert np.allclose(getattr(second, name), getattr(g, name)), name
    assert len(first.branches) == 2 and second.branches == []
    # read as one truss, the file holds everything
    assert len(read_labelme(tmp_path / "two.json", px_per_mm=1.5).centers) == 3
    # a file without group ids is one truss
    write_labelme(tmp_path / "one.json", f)
    (only,) = read_labelme_trusses(tmp_path / "one.json", px_per_mm=1.5)
    assert np.allclose(only.centers, f.centers)


@pytest.mark.parametrize("groups,match", [((0, None), "no group_id"), ((0, "a"), "group_id must be")])
def test_bad_group_ids(groups, match):
    d = features_to_labelme(_features(), "g.png", group_id=groups[0])
    d["shapes"][-1]["group_id"] = groups[1]
    with pytest.raises(InputError, match=match):
        group_ids(d)


@pytest.mark.parametrize("content,match", [
    ("not json", "not valid JSON"),
    (json.dumps({"foo": 1}), "no 'shapes'"),
    (json.dumps({"shapes": [{"label": "tomato", "shape_type": "point", "points": [[1, 2]]}]}), "circle"),
    (json.dumps({"shapes": [{"label": "tomato", "shape_type": "circle", "points": [[1, 2], [1, 2]]}]}), "zero"),
    (json.dumps({"shapes": [{"label": "junction", "points": [[1, "x"]]}]}), "points"),
])
def test_malformed_label(tmp_path, content, match):
    p = tmp_path / "x.json"
    p.write_text(content)
    with pytest.raises(InputError, match=match):
        read_labelme(p, px_per_mm=1.0)


def test_missing_files(tmp_path):
    with pytest.raises(InputError, match="no such label"):
        read_labelme(tmp_path / "none.json", px_per_mm=1.0)
    write_labelme(tmp_path / "y.json", _features())
    with pytest.raises(InputError, match="y_info.json"):
        read_labelme(tmp_path / "y.json")
    (tmp_path / "y_info.json").write_text(json.dumps({"px_per_mm": -1}))
    with pytest.raises(InputError, match="positive"):
        read_px_per_mm(tmp_path / "y_info.json")
    with pytest.raises(InputError, match="positive"):
        read_labelme(tmp_path / "y.json", px_per_mm=float("nan"))
