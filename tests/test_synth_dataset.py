"""write_dataset and the ``vinejax synth`` command."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vinejax.cli import main
from vinejax.errors import InputError
from vinejax.labelme import read_labelme
from vinejax.synth import generate_truss, write_dataset


def test_write_dataset_files_match_generator(tmp_path):
    paths = write_dataset(tmp_path / "d", 2, seed0=40, progress=False)
    assert [p.name for p in paths] == ["000040.png", "000041.png"]
    for p, seed in zip(paths, (40, 41)):
        t = generate_truss(seed)
        img = cv2.imread(str(p))[..., ::-1]
        assert np.array_equal(img, t.image)              # PNG is lossless
        info = json.loads(p.with_name(p.stem + "_info.json").read_text())
        assert info["px_per_mm"] == t.px_per_mm
        f = read_labelme(p.with_suffix(".json"))
        assert np.allclose(f.centers, t.truth.centers) and np.allclose(f.junctions, t.truth.junctions)
        assert f.px_per_mm == t.px_per_mm


def test_refuses_to_overwrite_unless_forced(tmp_path):
    write_dataset(tmp_path, 1, seed0=3, progress=False)
    before = (tmp_path / "000003.json").read_text()
    (tmp_path / "000003.json").write_text("mine")
    with pytest.raises(InputError, match="exists"):
        write_dataset(tmp_path, 1, seed0=3, progress=False)
    assert (tmp_path / "000003.json").read_text() == "mine"
    write_dataset(tmp_path, 1, seed0=3, progress=False, force=True)
    assert (tmp_path / "000003.json").read_text() == before


def test_cli_synth(tmp_path, capsys):
    rc = main(["synth", "--n", "2", "--seed", "9", "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "000009.json", "000009.png", "000009_info.json", "000010.json", "000010.png", "000010_info.json"]
    assert "wrote 2 images" in capsys.readouterr().out


@pytest.mark.parametrize("make_bad", ["file", "exists", "zero"])
def test_cli_synth_bad_input_one_line_error(tmp_path, capsys, make_bad):
    out = tmp_path / "o"
    n = "1"
    if make_bad == "file":
        out.write_text("x")
    elif make_bad == "exists":
        main(["synth", "--n", "1", "--out", str(out), "--no-progress"])
        capsys.readouterr()
    else:
        n = "0"
    rc = main(["synth", "--n", n, "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and err.startswith("vinejax: error:") and len(err.splitlines()) == 1


def test_write_dataset_scenes_match_generate_scene(tmp_path):
    from vinejax.synth import generate_scene

    paths = write_dataset(tmp_path, 2, seed0=70, progress=False, width=640, height=480,
                          background="crate", light="uneven", palette="varied", n_trusses=2)
    for p, seed in zip(paths, (70, 71)):
        sc = generate_scene(seed, width=640, height=480, background="crate", light="uneven",
                            palette="varied", n_trusses=2)
        assert np.array_equal(cv2.imread(str(p))[..., ::-1], sc.image)
        info = json.loads(p.with_name(p.stem + "_info.json").read_text())
        assert info["px_per_mm"] == sc.px_per_mm and info["background"] == "crate" and info["n_trusses"] == 2
        label = json.loads(p.with_suffix(".json").read_text())
        groups = {s["group_id"] for s in label["shapes"]}
        assert groups == {0, 1}
        f = read_labelme(p.with_suffix(".json"))           # all trusses read as one image's truth
        assert len(f.radii) == sum(len(t.radii) for t in sc.trusses)


def test_mixed_kinds_vary_per_image(tmp_path):
    write_dataset(tmp_path, 12, seed0=0, progress=False, width=320, height=240,
                  background="mixed", light="mixed", n_trusses=0)
    infos = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("*_info.json"))]
    assert len({i["background"] for i in infos}) >= 3 and len({i["light"] for i in infos}) >= 2
    for p in sorted(tmp_path.glob("0000??.json")):
        assert json.loads(p.read_text())["shapes"] == []


def test_cli_synth_scene_options(tmp_path, capsys):
    rc = main(["synth", "--n", "1", "--seed", "3", "--out", str(tmp_path), "--no-progress", "--width", "640",
               "--height", "480", "--background", "white_paper", "--light", "corner", "--trusses", "2",
               "--touching", "--palette", "varied"])
    assert rc == 0
    info = json.loads((tmp_path / "000003_info.json").read_text())
    assert info["background"] == "white_paper" and info["touching"] is True and info["n_trusses"] == 2


@pytest.mark.parametrize("extra", [["--trusses", "7"], ["--touching"], ["--trusses", "0", "--border"],
                                   ["--px-per-mm", "-2"]])
def test_cli_synth_bad_scene_options_one_line_error(tmp_path, capsys, extra):
    rc = main(["synth", "--n", "1", "--out", str(tmp_path / "o"), "--no-progress", *extra])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and err.startswith("vinejax: error:") and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
