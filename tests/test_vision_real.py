"""The real photos against their labels: 003.png (the authors' LabelMe label), image_271_2.png
and blue_0.png (labels in tests/data/labels/); the photos are read from ../shared/data/real."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vinejax.evaluate.metrics import evaluate_image, match_points
from vinejax.labelme import read_labelme
from vinejax.vision import detect, load_image


def test_real_003(real_dir):
    ppm = json.loads((real_dir / "003_info.json").read_text())["px_per_mm"]
    truth = read_labelme(real_dir / "003.json", ppm)
    f = detect(load_image(real_dir / "003.png"), ppm, image_name="003.png")
    assert f.status == "ok"
    e = evaluate_image(f, truth, "003")
    assert (e.tomatoes.tp, e.tomatoes.fp, e.tomatoes.fn) == (5, 0, 0)
    assert e.center_error_mm.max() <= 4.0
    assert e.com_error_mm <= 4.0
    assert e.junctions.tp >= 3 and e.junctions.fp <= 1
    assert e.junction_error_mm.max() <= 10.0
    # Outputs are in the original frame: every point lies on the truss, inside the image.
    h, w = 720, 1280
    for pts in (f.centers, f.peduncle, f.junctions, f.ends):
        assert np.all((pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h))
    # The labelled free end of the peduncle is one of the detected ends. The cut tip itself is
    # teal (hue nearer the belt's than the stem's), so the detected end stops ~11 mm short.
    end = truth.ends[0]
    assert np.linalg.norm(f.ends - end, axis=1).min() / ppm < 15.0


LABELS = Path(__file__).parent / "data" / "labels"


def _groups(label: Path) -> dict[int, dict]:
    """Labelled trusses of a LabelMe file: ``{group_id: {"centers", "radii", "peduncle"}}`` px."""
    out: dict[int, dict] = {}
    for s in json.loads(label.read_text())["shapes"]:
        g = out.setdefault(int(s.get("group_id") or 0), {"centers": [], "radii": [], "peduncle": None})
        pts = np.asarray(s["points"], float)
        if s["label"] == "tomato":
            g["centers"].append(pts[0])
            g["radii"].append(float(np.linalg.norm(pts[1] - pts[0])))
        elif s["label"] == "peduncle":
            g["peduncle"] = pts
    for g in out.values():
        g["centers"], g["radii"] = np.asarray(g["centers"]), np.asarray(g["radii"])
    return out


def _to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    a, ab = line[:-1], np.diff(line, axis=0)
    t = np.clip(((p - a) * ab).sum(1) / (ab * ab).sum(1), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())


def test_real_271_tight_cluster_without_a_scale(real_dir):
    """7 tightly packed tomatoes on light grey paper, no scale given (estimated from the fruit)."""
    ppm_label = json.loads((LABELS / "image_271_2_info.json").read_text())["px_per_mm"]
    truth = _groups(LABELS / "image_271_2.json")[0]
    f = detect(load_image(real_dir / "image_271_2.png"), None)
    assert f.status == "ok" and f.extra["scale_source"] == "tomato_prior"
    assert f.px_per_mm == pytest.approx(ppm_label, rel=0.15)
    m = match_points(f.centers / ppm_label, truth["centers"] / ppm_label, 15.0)
    assert (m.tp, m.fp, m.fn) == (7, 0, 0)
    w = truth["radii"] ** 3
    com = (w[:, None] * truth["centers"]).sum(0) / w.sum()
    assert np.linalg.norm(f.com - com) / ppm_label <= 3.0
    assert _to_polyline(f.com, truth["peduncle"]) / ppm_label < 40.0  # the truss, not the paper
    assert not np.any(f.truncated)


@pytest.mark.parametrize("ppm", [1.9, 2.0, 2.07, 2.2])
def test_real_271_tight_cluster_is_one_truss_at_a_given_scale(real_dir, ppm):
    """The same cluster at a given scale around the labelled 2.07 px/mm: its peduncle, broken
    where a fruit hides it, seeds two stem parts, yet it is one truss with all 7 tomatoes."""
    ppm_label = json.loads((LABELS / "image_271_2_info.json").read_text())["px_per_mm"]
    truth = _groups(LABELS / "image_271_2.json")[0]
    f = detect(load_image(real_dir / "image_271_2.png"), ppm)
    assert f.status == "ok" and f.extra["scale_source"] == "given"
    assert len(f.trusses) <= 1
    m = match_points(f.centers / ppm_label, truth["centers"] / ppm_label, 15.0)
    assert (m.tp, m.fp, m.fn) == (7, 0, 0)
    assert _to_polyline(f.com, truth["peduncle"]) / ppm_label < 40.0


def test_real_blue_0_five_trusses_each_grasped_on_its_own_peduncle(real_dir):
    """A phone photo into a blue crate with holes: 5 trusses, no scale given."""
    from vinejax.features import choose_planned
    from vinejax.geometry import plan_grasp

    ppm_label = json.loads((LABELS / "blue_0_info.json").read_text())["px_per_mm"]
    groups = _groups(LABELS / "blue_0.json")
    f = detect(load_image(real_dir / "blue_0.png"), None)
    assert f.extra["scale_source"] == "tomato_prior"
    assert len(f.trusses) == 5 and all(t.status == "ok" for t in f.trusses)
    pred = np.vstack([t.centers for t in f.trusses])
    truth = np.vstack([g["centers"] for g in groups.values()])
    m = match_points(pred / ppm_label, truth / ppm_label, 15.0)
    assert m.tp >= 0.9 * len(truth) and m.fp <= 0.02 * len(pred)
    f = choose_planned(f, plan_grasp)
    for t in f.trusses:
        # The truss whose labelled tomatoes this truss's tomatoes are; its grasp on that
        # truss's own peduncle (within 8 mm, nearer than to any other).
        owner = [np.linalg.norm(t.centers[:, None] - g["centers"][None], axis=2).min(1).mean()
                 for g in groups.values()]
        k = list(groups)[int(np.argmin(owner))]
        assert t.grasp is not None and t.grasp.found
        d = {g: _to_polyline(np.asarray(t.grasp.xy), groups[g]["peduncle"]) / ppm_label for g in groups}
        assert d[k] <= 8.0 and d[k] == min(d.values()), (k, d)
    assert f.extra["chosen"]["why"]
