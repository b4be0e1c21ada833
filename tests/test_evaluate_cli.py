"""``vinejax evaluate``: folders, missing files, outputs, and one-line errors for bad input."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from vinejax.cli import main
from vinejax.evaluate.metrics import summarize
from vinejax.evaluate.report import format_table, save_boxplot, summary_json
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.labelme import read_labelme
from vinejax.synth import write_dataset


@pytest.fixture(scope="module")
def truth_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("truth")
    write_dataset(d, 3, seed0=100, progress=False)
    return d


def _predict(truth_dir, pred_dir, ids, shift_mm=2.0, drop_junction=True):
    """Predictions = labels shifted by a known amount, one junction dropped, a grasp found."""
    pred_dir.mkdir(exist_ok=True)
    for i in ids:
        f = read_labelme(truth_dir / f"{i}.json")
        f.centers = f.centers + np.array([shift_mm, 0.0]) * f.px_per_mm
        if drop_junction:
            f.junctions = f.junctions[1:]
        f.grasp = Grasp2D(True, f.centers[0], 0.0)
        f.save(pred_dir / f"{i}.json")


def _err_line(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("vinejax: error:") and len(err.splitlines()) == 1, err
    return err


def test_cli_evaluate_tables_and_outputs(truth_dir, tmp_path, capsys):
    _predict(truth_dir, tmp_path / "pred", ["000100", "000101"])
    (tmp_path / "pred" / "999999.json").write_text(json.dumps({"px_per_mm": 1.0}))
    rc = main(["evaluate", "--pred", str(tmp_path / "pred"), "--truth", str(truth_dir),
               "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "tomato 15 mm" in out and "junction 10 mm" in out and "000102" in out
    res = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    n_tom = [len(read_labelme(truth_dir / f"{i}.json").radii) for i in ("000100", "000101", "000102")]
    n_jun = [len(read_labelme(truth_dir / f"{i}.json").junctions) for i in ("000100", "000101", "000102")]
    assert res["detection"]["tomatoes"] == {"tp": n_tom[0] + n_tom[1], "fp": 0, "fn": n_tom[2],
                                            "tpr": pytest.approx((n_tom[0] + n_tom[1]) / sum(n_tom)),
                                            "fdr": 0.0}
    assert res["detection"]["junctions"]["tp"] == n_jun[0] + n_jun[1] - 2
    assert res["errors_mm"]["center"]["mean"] == pytest.approx(2.0)
    assert res["errors_mm"]["com"]["mean"] == pytest.approx(2.0)
    assert res["missing"] == ["000102"] and res["unlabelled"] == ["999999"]
    assert res["grasp_found_share"] == pytest.approx(2 / 3)
    png = cv2.imread(str(tmp_path / "out" / "errors_boxplot.png"))
    assert png is not None and png.shape[0] > 200
    # Existing outputs are not overwritten without --force.
    rc = main(["evaluate", "--pred", str(tmp_path / "pred"), "--truth", str(truth_dir),
               "--out", str(tmp_path / "out")])
    assert rc == 2 and "exists" in _err_line(capsys)
    assert main(["evaluate", "--pred", str(tmp_path / "pred"), "--truth", str(truth_dir),
                 "--out", str(tmp_path / "out"), "--force"]) == 0


@pytest.mark.parametrize("case", ["no_pred_dir", "pred_is_file", "no_truth_dir", "empty_truth",
                                  "no_overlap", "bad_pred_json", "negative_radius", "missing_info",
                                  "info_is_folder", "absurd_scale", "pred_json_is_folder",
                                  "bad_threshold"])
def test_cli_evaluate_bad_input(truth_dir, tmp_path, capsys, case):
    pred, truth = tmp_path / "pred", truth_dir
    extra = []
    _predict(truth_dir, pred, ["000100"])
    if case == "no_pred_dir":
        pred = tmp_path / "nothing"
    elif case == "pred_is_file":
        pred = pred / "000100.json"
    elif case == "no_truth_dir":
        truth = tmp_path / "nothing"
    elif case == "empty_truth":
        truth = tmp_path / "empty"
        truth.mkdir()
    elif case == "no_overlap":
        (pred / "000100.json").rename(pred / "x.json")
    elif case == "bad_pred_json":
        (pred / "000100.json").write_text("{")
    elif case == "negative_radius":
        d = json.loads((pred / "000100.json").read_text())
        d["tomatoes"][0]["radius"] = -5.0
        (pred / "000100.json").write_text(json.dumps(d))
    elif case == "missing_info":
        truth = tmp_path / "t2"
        truth.mkdir()
        shutil.copy(truth_dir / "000100.json", truth / "000100.json")
    elif case in ("info_is_folder", "absurd_scale"):
        truth = tmp_path / "t3"
        shutil.copytree(truth_dir, truth)
        (truth / "000100_info.json").unlink()
        if case in ("info_is_folder", "pred_json_is_folder"):
            (truth / "000100_info.json").mkdir()
        else:
            (truth / "000100_info.json").write_text('{"px_per_mm": 1e6}')
    elif case == "pred_json_is_folder":
        (pred / "000100.json").unlink()
        (pred / "000100.json").mkdir()
    elif case == "bad_threshold":
        extra = ["--tomato-mm", "-1"]
    rc = main(["evaluate", "--pred", str(pred), "--truth", str(truth), *extra])
    assert rc == 2
    line = _err_line(capsys)
    if case == "negative_radius":
        assert "radius must be positive" in line
    if case in ("info_is_folder", "pred_json_is_folder"):
        assert "is a folder" in line
    if case == "absurd_scale":
        assert "plausible range" in line


def test_report_functions(tmp_path):
    t = TrussFeatures(px_per_mm=2.0, centers=np.array([[10.0, 10.0]]), radii=np.array([40.0]),
                      junctions=np.array([[50.0, 50.0]]))
    p = TrussFeatures(px_per_mm=2.0, centers=np.array([[14.0, 10.0]]), radii=np.array([42.0]))
    s = summarize([("a", p, t)])
    table = format_table(s)
    assert "15 mm" in table and "10 mm" in table
    assert "    2.00 ±  0.00" in table          # centre error 4 px = 2 mm
    assert "grasp found: 0/1" in table
    js = summary_json(s)
    assert js["detection"]["junctions"]["fdr"] is None     # no predicted junction: undefined, not NaN
    json.dumps(js, allow_nan=False)
    out = save_boxplot(s, tmp_path / "b.png")
    assert cv2.imread(str(out)) is not None


def test_features_load_of_a_folder_is_an_input_error(tmp_path):
    from vinejax.errors import InputError

    with pytest.raises(InputError, match="is a folder"):
        TrussFeatures.load(tmp_path)
