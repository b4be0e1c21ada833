"""A non-editable install works outside the checkout: the wheel carries robots/ and calib/.

Builds the wheel from this checkout (without build isolation where this interpreter's setuptools
can, so nothing is downloaded),
installs it into a fresh virtual environment that sees the system's packages (so numpy, jax, ...
are not reinstalled), and runs ``vinejax ik`` and ``vinejax demo`` from a temporary folder.
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(the venv's bin folder, a work folder outside the checkout)."""
    tmp = tmp_path_factory.mktemp("pkg")
    wheel_cmd = [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(tmp / "dist")]
    build = _run(wheel_cmd + ["--no-build-isolation", "--no-index"], cwd=tmp)
    if build.returncode != 0:  # this interpreter's setuptools cannot build wheels: fetch a current one
        build = _run(wheel_cmd, cwd=tmp)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = (tmp / "dist").glob("vinejax-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "vinejax/_robots/pincherx150/px150.urdf" in names and "vinejax/_calib/default.json" in names
    venv = _run([sys.executable, "-m", "venv", "--system-site-packages", str(tmp / "venv")], cwd=tmp)
    if venv.returncode != 0:
        pytest.skip(f"no venv module here: {venv.stderr.strip()[-200:]}")
    bin_dir = tmp / "venv" / "bin"
    # The test's own environment may itself be a venv (./setup.sh's .venv) whose packages the
    # system's site-packages lack: list its site folders after the new venv's own, so the
    # wheel's vinejax comes first and the dependencies are found without a download.
    new_site = _run([str(bin_dir / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                    cwd=tmp).stdout.strip()
    Path(new_site, "_test_outer_site.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    inst = _run([str(bin_dir / "python"), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                cwd=tmp)
    assert inst.returncode == 0, inst.stderr[-3000:]
    work = tmp / "work"
    work.mkdir()
    return bin_dir, work


def test_installed_package_finds_its_data(installed):
    bin_dir, work = installed
    r = _run([str(bin_dir / "python"), "-c",
              "import vinejax, vinejax.paths as p; print(vinejax.__file__); print(p.PX150_URDF); print(p.CALIB_DIR)"],
             cwd=work)
    assert r.returncode == 0, r.stderr
    module, urdf, calib = (Path(line) for line in r.stdout.split())
    site = bin_dir.parent
    # the wheel's copy, not the checkout's (nor an editable install of it)
    assert site in module.parents and ROOT not in module.parents
    assert urdf.is_file() and site in urdf.parents
    assert (calib / "default.json").is_file() and site in calib.parents


def test_installed_ik(installed):
    bin_dir, work = installed
    r = _run([str(bin_dir / "vinejax"), "ik", "0.25", "0.1", "0.05", "--pitch", "1.5708"], cwd=work)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "reached" in r.stdout and "waist" in r.stdout


def test_installed_demo(installed):
    bin_dir, work = installed
    r = _run([str(bin_dir / "vinejax"), "demo", "--out", "d"], cwd=work, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert all((work / "d" / name).is_file() for name in ("demo.png", "features.json", "plan.json"))
