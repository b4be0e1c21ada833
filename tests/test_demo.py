"""``vinejax demo``: the end-to-end run on the built-in truss, its outputs and its refusal to overwrite.

References: the synthetic truth of the built-in truss (grasp on the true peduncle between true
junctions), forward kinematics of the printed joint angles, and the files written.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from vinejax.cli import main
from vinejax.demo import OUTPUTS, output_dir, run, summary, write_outputs
from vinejax.errors import InputError
from vinejax.evaluate.truth import check_grasp_on_truth
from vinejax.features import TrussFeatures


@pytest.fixture(scope="module")
def demo():
    return run()


def test_demo_plans_the_builtin_truss(demo):
    plan = demo.plan
    assert plan.ok, plan.reason
    assert check_grasp_on_truth(plan.grasp, demo.truss.truth).ok
    from vinejax.kinematics import load_robot

    T = np.asarray(load_robot().chain("px150/ee_gripper_link").fk(plan.targets["grasp"].astype(np.float32)))
    np.testing.assert_allclose(T[:3, 3], plan.pose.position, atol=2e-3)
    text = summary(demo)
    for word in ("tomatoes:", "centre of mass:", "junctions:", "grasp:", "grasp pose (base frame)",
                 "joint targets", "time (warm):"):
        assert word in text
    q = plan.targets["grasp"]
    assert " ".join(f"{v:>+12.4f}" for v in q) in text  # radians as printed
    assert " ".join(f"{math.degrees(v):>+12.2f}" for v in q) in text  # and degrees


def test_demo_outputs(demo, tmp_path):
    paths = write_outputs(demo, tmp_path)
    assert [p.name for p in paths] == list(OUTPUTS)
    img = cv2.imread(str(tmp_path / "demo.png"))
    h, w = demo.image.shape[:2]
    assert img.shape[1] == w and img.shape[0] > h  # the picture plus its caption strip
    assert np.any(img[:h] != demo.image[..., ::-1])  # something was drawn on the image
    strip = img[h:]
    assert strip.mean() > 200 and strip.min() < 50  # white strip with dark text
    feats = TrussFeatures.load(tmp_path / "features.json")
    np.testing.assert_allclose(feats.grasp.xy, demo.plan.grasp.xy)
    assert len(feats.radii) == len(demo.plan.features.radii)
    plan = json.loads((tmp_path / "plan.json").read_text())
    np.testing.assert_allclose(plan["joint_targets"]["grasp"], demo.plan.targets["grasp"])


def test_output_folder_rules(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert output_dir(None, False).name == "vinejax-demo"
    (tmp_path / "vinejax-demo").mkdir()
    (tmp_path / "vinejax-demo" / "demo.png").write_bytes(b"x")
    assert output_dir(None, False).name == "vinejax-demo-2"  # a fresh folder, never overwrite
    with pytest.raises(InputError, match="--force"):
        output_dir(tmp_path / "vinejax-demo", False)
    assert output_dir(tmp_path / "vinejax-demo", True) == tmp_path / "vinejax-demo"
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="not a folder"):
        output_dir(tmp_path / "file", True)


def test_demo_cli(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "joint targets" in text and "wrote" in text
    assert all((out / n).is_file() for n in OUTPUTS)
    before = (out / "demo.png").read_bytes()
    assert main(["demo", "--out", str(out)]) == 2
    assert "already holds" in capsys.readouterr().err
    assert (out / "demo.png").read_bytes() == before  # untouched
    assert main(["demo", "--out", str(out), "--force"]) == 0
