"""``vinejax batch`` on a local Ray cluster (vinejax.scale): 40 small synthetic images and one
corrupt file on 2 workers, one worker process killed by its PID mid-run. Every result exists
exactly once and equals single-process ``vinejax detect --plan``; the corrupt file costs one
line; a second run does no work. Slow: Ray start-up and one compile per worker."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from vinejax.cli import main  # noqa: E402
from vinejax.scale import DatasetRun, collect_items, connect  # noqa: E402
from vinejax.scale.items import ERRORS, MANIFEST, RESERVED, SUMMARY  # noqa: E402
from vinejax.synth.dataset import write_dataset  # noqa: E402

N = 40
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray")
    images = write_dataset(root / "images", N, seed0=100, progress=False, width=640, height=360)
    bad = root / "images_bad" / "corrupt.png"
    bad.parent.mkdir()
    bad.write_bytes(b"\x89PNG not really")
    (root / "list.txt").write_text("\n".join([f"images/{p.name}" for p in images] + ["# a comment", "",
                                              "images_bad/corrupt.png"]) + "\n")
    assert main(["detect", str(root / "images"), "--plan", "--out", str(root / "reference")]) == 0
    return root


@pytest.fixture(scope="module")
def local_ray():
    connect(None, workers=2)
    yield
    ray.shutdown()


def _same_result(a: dict, b: dict) -> None:
    assert a["status"] == b["status"] and a["image"] == b["image"]
    for key in ("tomatoes", "com", "peduncle", "tails", "px_per_mm", "image_size"):
        assert a.get(key) == b.get(key), key          # the same detector on the same image
    ga, gb = a.get("grasp"), b.get("grasp")
    assert (ga is None) == (gb is None)
    if ga is not None:
        assert ga["found"] == gb["found"] and ga.get("reason", "") == gb.get("reason", "")
        if ga["found"]:
            # plan_winners vs plan_grasp's full scorer: the same winner, float32 px a few ulps apart
            np.testing.assert_allclose(ga["xy"], gb["xy"], atol=1e-3)
            assert abs(ga["angle"] - gb["angle"]) < 1e-5
            assert ga["clear"] == gb["clear"]


def test_killed_worker_loses_nothing_and_a_rerun_does_nothing(dataset, local_ray):
    out = dataset / "out"
    items = collect_items(dataset / "list.txt", "image")
    assert len(items) == N + 1
    killed: list[int] = []

    def kill_one_busy_worker(run, entries):
        if not killed and run.busy_pids():
            pid = run.busy_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    summary = DatasetRun("pipeline", items, out, workers=2, batch_size=8, progress=False).run(kill_one_busy_worker)
    assert killed, "no batch was in flight after the first one came back"
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)
    assert (summary.done, summary.failed, summary.skipped) == (N, 1, 0)

    results = sorted(p.name for p in out.iterdir() if p.name not in RESERVED)
    assert results == sorted(f"{p.stem}.json" for p in (dataset / "images").glob("*.png"))   # no temporaries
    lines = [json.loads(s) for s in (out / MANIFEST).read_text().splitlines()]
    names = [e["name"] for e in lines]
    assert sorted(names) == sorted({i.name for i in items}) and len(names) == N + 1   # each exactly once
    errors = (out / ERRORS).read_text().splitlines()
    assert len(errors) == 1 and errors[0].startswith(str(dataset / "images_bad" / "corrupt.png"))
    for name in results:
        _same_result(json.loads((out / name).read_text()), json.loads((dataset / "reference" / name).read_text()))
    stored = json.loads((out / SUMMARY).read_text())
    assert stored["done"] == N and set(stored["stage_ms"]) == {"detect", "plan", "write"}

    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name not in RESERVED}
    again = DatasetRun("pipeline", items, out, workers=2, batch_size=8, progress=False).run()
    assert (again.done, again.failed, again.skipped, again.workers) == (0, 0, N + 1, 0)
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name not in RESERVED} == before
    assert len((out / MANIFEST).read_text().splitlines()) == N + 1


def test_cli_errors_are_one_line(dataset, capsys):
    assert main(["batch", "pipeline", str(dataset / "missing"), "--out", str(dataset / "o2")]) == 2
    assert capsys.readouterr().err.startswith("vinejax: error: ")
    assert main(["batch", "detect", str(dataset / "images"), "--out", str(dataset / "o3"), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["batch", "detect", str(dataset / "images"), "--out", str(dataset / "images")]) == 2
    assert "holds the inputs" in capsys.readouterr().err
