"""`vinejax ik` / `vinejax fk` and warm-started tracking (track_ik)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from vinejax.cli import main
from vinejax.kinematics import load_robot
from vinejax.kinematics.track import track_ik

TOOL = "px150/ee_gripper_link"
JOINTS = ["waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate"]


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    # the CLI would switch on JAX's on-disk compilation cache, a process-wide setting
    monkeypatch.setenv("VINEJAX_CACHE", "off")


def _fk64(q):
    import jax
    with jax.enable_x64(True):
        return np.asarray(load_robot().chain(TOOL).fk(np.asarray(q, np.float64)))


def test_fk_command_prints_home_pose(capsys):
    assert main(["fk", "0", "0", "0", "0", "0"]) == 0
    out = capsys.readouterr().out
    assert "x  0.358575" in out and "z  0.254570" in out
    assert main(["fk", "0", "0", "0", "0", "0", "--link", "px150/ar_tag_link"]) == 0
    out = capsys.readouterr().out
    assert f"x  {0.358575 - 0.027575 - 0.023 - 0.017:.6f}" in out  # ar_tag: −0.017 from ee_arm_link


def test_ik_command_single_target(capsys):
    assert main(["ik", "0.25", "0.1", "0.05", "--pitch", str(np.pi / 2), "--roll", "0.3"]) == 0
    out = capsys.readouterr().out
    q = [float(line.split()[1]) for line in out.splitlines() if line.split()[0] in JOINTS]
    assert len(q) == 5 and "reached" in out
    np.testing.assert_allclose(_fk64(np.array(q))[:3, 3], [0.25, 0.1, 0.05], atol=1e-4)
    assert main(["ik", "2", "0", "0"]) == 1  # unreachable: nearest configuration, exit 1
    assert "NOT reached" in capsys.readouterr().out


def test_ik_command_batch_csv(tmp_path, capsys):
    rng = np.random.default_rng(21)
    ch = load_robot().chain(TOOL)
    q = rng.uniform(ch.lower, ch.upper, size=(16, 5))
    q[:, 0] = rng.uniform(-1.0, 1.0, 16)
    q[:, 1] = rng.uniform(-0.5, 1.0, 16)  # tool in front of the waist axis
    q[:, 2] = rng.uniform(-0.8, 0.8, 16)
    T = _fk64(q)
    src = tmp_path / "targets.csv"
    with open(src, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "x", "y", "z", "pitch", "roll"])
        for i, (Ti, qi) in enumerate(zip(T, q)):
            w.writerow([f"t{i}", *Ti[:3, 3], qi[1] + qi[2] + qi[3], qi[4]])
    out = tmp_path / "solved.csv"
    assert main(["ik", "--targets", str(src), "--out", str(out)]) == 0
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["id", "x", "y", "z", "pitch", "roll", *JOINTS, "success", "pos_err_m", "rot_err_rad"]
    assert [r["id"] for r in rows] == [f"t{i}" for i in range(16)]
    q_out = np.array([[float(r[j]) for j in JOINTS] for r in rows])
    assert all(r["success"] == "1" for r in rows)
    np.testing.assert_allclose(_fk64(q_out)[:, :3, 3], T[:, :3, 3], atol=1e-4)
    # an existing output is never overwritten silently
    before = out.read_bytes()
    assert main(["ik", "--targets", str(src), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["ik", "--targets", str(src), "--out", str(out), "--force"]) == 0


@pytest.mark.parametrize("content,message", [
    ("x,y,z,pitch\n0.2,0,0.1,0\n", "lacks column(s) roll"),
    ("x,y,z,pitch,roll\n0.2,0,0.1,0,abc\n", "line 2: roll = 'abc' is not a number"),
    ("x,y,z,pitch,roll\n0.2,0,0.1,0,0\n0.2,nan,0.1,0,0\n", "line 3: y = 'nan' is not finite"),
    ("x,y,z,pitch,roll\n", "has no targets"),
])
def test_ik_command_bad_csv(tmp_path, capsys, content, message):
    src = tmp_path / "bad.csv"
    src.write_text(content)
    assert main(["ik", "--targets", str(src), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vinejax: error:") and message in err
    assert not (tmp_path / "o.csv").exists()


def test_cli_usage_errors(tmp_path, capsys, caplog):
    assert main(["ik", "0.2", "0.1"]) == 2
    assert "X Y Z" in capsys.readouterr().err
    assert main(["fk", "0", "0", "0"]) == 2
    assert "has 5 joints" in capsys.readouterr().err
    assert main(["fk", "0", "0", "0", "0", "0", "--link", "px150/nope"]) == 2
    assert "unknown link 'px150/nope'" in capsys.readouterr().err
    bad = tmp_path / "bad.urdf"
    bad.write_text("not xml at all")
    assert main(["fk", "0", "--robot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "cannot parse URDF" in err and len(err.strip().splitlines()) == 1, err
    assert not [r for r in caplog.records if r.name.startswith("yourdfpy")]  # no extra stderr lines
    assert main(["fk", "0", "--robot", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z,pitch,roll\n0.2,0,0.1,1.5708,0\n")
    assert main(["ik", "--targets", str(targets), "--out", str(tmp_path), "--force"]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["ik", "--targets", str(targets), "--out", str(targets), "--force"]) == 2
    assert "is the targets file" in capsys.readouterr().err
    assert targets.read_text() == "x,y,z,pitch,roll\n0.2,0,0.1,1.5708,0\n"
    bom = tmp_path / "bom.csv"  # as a spreadsheet saves it: UTF-8 byte-order mark, CRLF
    bom.write_bytes(b"\xef\xbb\xbfx,y,z,pitch,roll\r\n0.2,0,0.1,1.5708,0\r\n")
    assert main(["ik", "--targets", str(bom), "--out", str(tmp_path / "bom_out.csv")]) == 0
    capsys.readouterr()
    assert main(["fk", "nan", "0", "0", "0", "0"]) == 2
    out, err = capsys.readouterr()
    assert "finite" in err and "nan" not in out


def test_track_ik_follows_a_smooth_path():
    ch = load_robot().chain(TOOL)
    t = np.linspace(0, 2 * np.pi, 120)
    qpath = np.stack([0.6 * np.sin(t), -0.3 + 0.3 * np.sin(2 * t), 0.4 + 0.3 * np.cos(t),
                      0.8 + 0.2 * np.sin(3 * t), 0.5 * np.sin(t)], 1)  # ~8 mm between targets
    T = _fk64(qpath)
    res = track_ik(ch, T[:, :3, 3], qpath[:, 1] + qpath[:, 2] + qpath[:, 3], qpath[:, 4], qpath[0])
    assert res.q.shape == (120, 5) and ch.within_limits(res.q).all()
    T_got = _fk64(res.q)
    pos = np.linalg.norm(T_got[:, :3, 3] - T[:, :3, 3], axis=1)
    np.testing.assert_allclose(res.pos_err_m, pos, atol=1e-5)
    assert np.median(pos) < 2e-4 and pos.max() < 1e-3
    assert res.success.all()
    # warm start keeps the branch: the joints follow the generating path
    assert np.abs(res.q - qpath).max() < 0.05
