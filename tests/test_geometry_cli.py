"""``vinejax plan``: fills 'grasp', refuses to overwrite, plots, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np

from vinejax.cli import main
from vinejax.features import TrussFeatures
from vinejax.geometry.toy import random_truss


def _write(tmp_path, n=3):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(n):
        f = random_truss(i)
        f.image = f"{i:03d}.png"
        f.save(src / f"{i:03d}.json")
    (src / "000_info.json").write_text(json.dumps({"px_per_mm": 1.7}))            # skipped
    (src / "label.json").write_text(json.dumps({"shapes": [], "px_per_mm": 1.0}))  # LabelMe: skipped
    return src


def test_plan_fills_grasp_and_plots(tmp_path, capsys):
    src = _write(tmp_path)
    img = np.full((720, 1280, 3), 200, np.uint8)
    cv2.imwrite(str(src / "001.png"), img)
    out = tmp_path / "out"
    assert main(["plan", str(src), "--out", str(out), "--plot"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    for i in range(3):
        d = json.loads((out / f"{i:03d}.json").read_text())
        f = TrussFeatures.from_json(d)
        assert f.grasp is not None and "grasp" in f.timing_ms
        if f.grasp.found:
            assert np.all(np.isfinite(f.grasp.xy)) and -np.pi / 2 < f.grasp.angle <= np.pi / 2
        else:
            assert f.grasp.reason
        png = cv2.imread(str(out / f"{i:03d}_grasp.png"))
        assert png is not None and png.shape == (720, 1280, 3)
    # drawn on the image that was found (grey background kept), blank canvas otherwise (white)
    assert tuple(cv2.imread(str(out / "001_grasp.png"))[0, 0]) == (200, 200, 200)
    assert tuple(cv2.imread(str(out / "000_grasp.png"))[0, 0]) == (255, 255, 255)
    # the red box of a found grasp is drawn
    found = [i for i in range(3) if json.loads((out / f"{i:03d}.json").read_text())["grasp"]["found"]]
    for i in found:
        im = cv2.imread(str(out / f"{i:03d}_grasp.png"))
        assert np.sum((im[..., 2] > 200) & (im[..., 1] < 60) & (im[..., 0] < 60)) > 20
    # inputs untouched
    assert json.loads((src / "000.json").read_text())["grasp"] == {"found": False, "reason": "not planned"}


def test_plan_refuses_to_overwrite_and_reports_errors(tmp_path, capsys):
    src = _write(tmp_path, n=1)
    out = tmp_path / "out"
    assert main(["plan", str(src / "000.json"), "--out", str(out)]) == 0
    assert main(["plan", str(src / "000.json"), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["plan", str(src / "000.json"), "--out", str(out), "--force"]) == 0
    # without --out nothing is written; --force updates in place
    before = (src / "000.json").read_text()
    assert main(["plan", str(src / "000.json")]) == 0
    assert (src / "000.json").read_text() == before
    assert main(["plan", str(src / "000.json"), "--force"]) == 0
    assert json.loads((src / "000.json").read_text())["grasp"] != {"found": False, "reason": "not planned"}
    bad = tmp_path / "bad.json"
    d = random_truss(0).to_json()
    d["tomatoes"][0]["radius"] = -3.0
    bad.write_text(json.dumps(d))
    capsys.readouterr()
    assert main(["plan", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vinejax: error:") and "radii" in err and len(err.splitlines()) == 1
    assert main(["plan", str(tmp_path / "missing.json")]) == 2
    # in a batch, the bad file costs one line and the good ones are still planned (exit 1)
    capsys.readouterr()
    out2 = tmp_path / "out2"
    assert main(["plan", str(src / "000.json"), str(bad), "--out", str(out2)]) == 1
    err = capsys.readouterr().err
    assert "failed: bad.json" in err and "1 unreadable" in err
    assert json.loads((out2 / "000.json").read_text())["grasp"]["found"] in (True, False)
    assert not (out2 / "bad.json").exists()


def test_plan_command_line_entry_point(tmp_path):
    src = _write(tmp_path, n=1)
    r = subprocess.run([sys.executable, "-m", "vinejax.cli", "plan", str(src / "000.json"), "--plot"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--plot needs --out" in r.stderr and "Traceback" not in r.stderr


def test_plan_plot_checks_the_png_before_writing_anything(tmp_path, capsys):
    src = _write(tmp_path, n=1)
    out = tmp_path / "out"
    out.mkdir()
    (out / "000_grasp.png").write_bytes(b"a user's picture")
    assert main(["plan", str(src), "--out", str(out), "--plot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "000_grasp.png exists" in err[0]
    assert not (out / "000.json").exists()                         # nothing written
    assert (out / "000_grasp.png").read_bytes() == b"a user's picture"
