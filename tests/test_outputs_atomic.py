"""Outputs are written through a temporary file with a unique name beside the target: a user's
``<name>.tmp`` is never replaced or removed, and a failed write leaves nothing behind."""

from __future__ import annotations

import pytest

from vinejax.cli import main
from vinejax.jsonio import atomic_write


def test_atomic_write_keeps_a_users_tmp_file(tmp_path):
    out = tmp_path / "G.csv"
    mine = tmp_path / "G.csv.tmp"
    mine.write_text("my notes")
    with atomic_write(out) as fh:
        fh.write("a,b\n")
    assert out.read_text() == "a,b\n" and mine.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["G.csv", "G.csv.tmp"]
    with pytest.raises(RuntimeError):
        with atomic_write(out) as fh:
            fh.write("half")
            raise RuntimeError("disk full")
    assert out.read_text() == "a,b\n"            # the old file stays whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["G.csv", "G.csv.tmp"]


def test_ik_targets_leaves_a_users_tmp_file_alone(tmp_path):
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z,pitch,roll\n0.2,0,0.1,1.5708,0\n")
    out = tmp_path / "G.csv"
    mine = tmp_path / "G.csv.tmp"
    mine.write_text("keep me")
    assert main(["ik", "--targets", str(targets), "--out", str(out)]) == 0
    assert mine.read_text() == "keep me" and out.read_text().startswith("x,y,z,pitch,roll,waist")


def test_calibration_samples_save_leaves_a_users_tmp_file_alone(tmp_path):
    import numpy as np

    from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
    from vinejax.camera_model import CameraSetup

    samples = CalibrationSamples(CameraSetup.load().intrinsics, MarkerSpec(), np.zeros((2, 5)),
                                 np.full((2, 4, 2), 100.0))
    path = tmp_path / "lab.samples.json"
    mine = tmp_path / "lab.samples.json.tmp"
    mine.write_text("keep me")
    samples.save(path)
    assert mine.read_text() == "keep me"
    assert CalibrationSamples.load(path).joints.shape == (2, 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lab.samples.json", "lab.samples.json.tmp"]


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_write_gives_the_mode_of_a_plain_write(tmp_path, umask):
    import os
    import stat

    from vinejax.jsonio import write_atomic

    old = os.umask(umask)
    try:
        (tmp_path / "plain.json").write_text("{}")
        with atomic_write(tmp_path / "a.json") as fh:
            fh.write("{}")
        write_atomic(tmp_path / "b.json", "{}")
    finally:
        os.umask(old)
    mode = lambda name: stat.S_IMODE((tmp_path / name).stat().st_mode)  # noqa: E731
    assert mode("plain.json") == 0o666 & ~umask
    assert mode("a.json") == mode("b.json") == mode("plain.json")
    assert (tmp_path / "b.json").read_text() == "{}"
