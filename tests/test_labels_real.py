"""Hand-checked LabelMe labels of the real photos image_271_2.png and blue_0.png (tests/data/labels/).

The label files live in the repository; the photos and blue_0.xml (one Pascal VOC box per truss) are
read from the shared data folder, and the checks that need them skip when it is absent. Shapes carry
the ``group_id`` of their truss; each truss is read with the project's LabelMe reader.
"""

from __future__ import annotations

import json
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from vinejax.features import TrussFeatures
from vinejax.labelme import group_ids, labelme_to_features, read_px_per_mm

LABELS = Path(__file__).parent / "data" / "labels"
#: tomatoes per truss, in group_id order (blue_0: the order of the boxes in blue_0.xml)
TOMATOES = {"image_271_2": [7], "blue_0": [6, 7, 7, 9, 7]}
JUNCTION_TOL_MM = 3.0     # a junction lies on the peduncle's centre line (stem ~5 mm thick)
END_TOL_MM = 1.0          # the end points are the linestrip's first and last points
BOX_MARGIN_MM = 5.0       # VOC boxes are hand-drawn round the visible truss


def _raw(name: str) -> dict:
    return json.loads((LABELS / f"{name}.json").read_text())


def _trusses(name: str) -> dict[int, TrussFeatures]:
    """Features of each truss (group_id -> TrussFeatures) at the scale in ``<name>_info.json``."""
    d = _raw(name)
    ppm = read_px_per_mm(LABELS / f"{name}_info.json")
    return {g: labelme_to_features(d, ppm, source=f"{name} group {g}", group_id=g)
            for g in group_ids(d, source=name)}


def _distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (px) from each of ``points`` (J, 2) to the polyline ``poly`` (K, 2)."""
    a, b = poly[:-1], poly[1:]
    seg = b - a
    t = np.einsum("jsk,sk->js", points[:, None] - a[None], seg) / np.einsum("sk,sk->s", seg, seg)
    proj = a[None] + np.clip(t, 0.0, 1.0)[..., None] * seg[None]
    return np.linalg.norm(points[:, None] - proj, axis=2).min(axis=1)


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def real(real_dir):
    """The shared folder, once it also holds the two photos these labels describe."""
    for f in ("image_271_2.png", "blue_0.png", "blue_0.xml"):
        if not (real_dir / f).is_file():
            pytest.skip(f"{real_dir / f} is not present")
    return real_dir


@pytest.mark.parametrize("name", sorted(TOMATOES))
def test_counts_and_groups(name):
    trusses = _trusses(name)
    assert list(trusses) == list(range(len(TOMATOES[name])))
    assert [len(f.centers) for f in trusses.values()] == TOMATOES[name]
    for g, f in trusses.items():
        assert len(f.peduncle) >= 5, f"truss {g}: peduncle linestrip too coarse"
        assert f.ends.shape == (2, 2), f"truss {g}: expected two peduncle ends"
        # at least one junction for all but the fruit that hang off the peduncle's tip
        assert len(f.junctions) >= len(f.centers) - 2, f"truss {g}: junctions missing"
    d = _raw(name)
    assert d["imagePath"] == f"{name}.png" and d["imageData"] is None


@pytest.mark.parametrize("name", sorted(TOMATOES))
def test_junctions_and_ends_on_the_peduncle(name):
    for g, f in _trusses(name).items():
        mm = _distance_to_polyline(f.junctions, f.peduncle) / f.px_per_mm
        assert mm.max() <= JUNCTION_TOL_MM, f"truss {g}: a junction {mm.max():.1f} mm off the peduncle"
        ends = f.peduncle[[0, -1]]
        gap = np.linalg.norm(f.ends[:, None] - ends[None], axis=2).min(axis=1) / f.px_per_mm
        assert gap.max() <= END_TOL_MM, f"truss {g}: an end {gap.max():.1f} mm from the linestrip's ends"
        # the two end points are the two different ends of the linestrip
        assert np.linalg.norm(f.ends[0] - f.ends[1]) > 0.5 * np.linalg.norm(ends[0] - ends[1])


@pytest.mark.parametrize("name", sorted(TOMATOES))
def test_radii_plausible(name):
    """25-40 mm radius at the image's estimated scale (60 mm mean fruit): checks the spread of sizes."""
    for g, f in _trusses(name).items():
        mm = f.radii / f.px_per_mm
        assert mm.min() >= 25.0 and mm.max() <= 40.0, f"truss {g}: radii {mm.min():.1f}-{mm.max():.1f} mm"


@pytest.mark.parametrize("name", sorted(TOMATOES))
def test_truncated_flag_matches_the_border(name):
    d = _raw(name)
    w, h = d["imageWidth"], d["imageHeight"]
    for s in d["shapes"]:
        if s["label"] != "tomato":
            continue
        (cx, cy), (px, py) = s["points"]
        r = np.hypot(px - cx, py - cy)
        cut = cx - r < 0 or cy - r < 0 or cx + r > w or cy + r > h
        assert bool(s.get("flags", {}).get("truncated", False)) == cut, s.get("description")


def test_image_sizes_match_the_photos(real):
    for name in TOMATOES:
        d = _raw(name)
        assert _png_size(real / f"{name}.png") == (d["imageWidth"], d["imageHeight"])


def test_blue_0_trusses_inside_their_voc_boxes(real):
    boxes = [[float(o.find(f"bndbox/{k}").text) for k in ("xmin", "ymin", "xmax", "ymax")]
             for o in ET.parse(real / "blue_0.xml").getroot().findall("object")]
    trusses = _trusses("blue_0")
    assert len(boxes) == len(trusses) == 5
    for g, f in trusses.items():
        m = BOX_MARGIN_MM * f.px_per_mm
        lo = np.array(boxes[g][:2]) - m
        hi = np.array(boxes[g][2:]) + m
        pts = np.concatenate([f.centers - f.radii[:, None], f.centers + f.radii[:, None], f.peduncle,
                              f.junctions, f.ends])
        assert np.all((pts >= lo) & (pts <= hi)), f"truss {g} leaves VOC box {g}"
        # and its tomato centres lie in no other truss's box
        for k, b in enumerate(boxes):
            if k != g:
                inside = ((f.centers >= b[:2]) & (f.centers <= b[2:])).all(axis=1)
                assert not inside.any(), f"a tomato of truss {g} is centred in box {k}"
