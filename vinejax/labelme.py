"""LabelMe label files ↔ :class:`~vinejax.features.TrussFeatures`.

A label file holds ``shapes``: ``tomato`` circles (``points`` = [centre, a point on the rim]),
``junction`` and ``end`` points, and optionally a ``peduncle`` linestrip and ``pedicel``
linestrips (read into ``peduncle`` / ``branches``). Shapes with the same ``group_id`` belong to
one truss when an image holds several (:func:`labelme_to_trusses`); a file without group ids is
one truss. The image scale comes from ``<id>_info.json`` (``{"px_per_mm": ...}``) beside the label.
All coordinates are pixels of the original image.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from vinejax import polyline
from vinejax.checks import PX_PER_MM_RANGE
from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.jsonio import read_json

LABELME_VERSION = "4.5.6"


def info_path(label_path: str | Path) -> Path:
    """``<dir>/<id>_info.json`` for ``<dir>/<id>.json`` (or ``<id>.png``)."""
    p = Path(label_path)
    return p.with_name(p.stem + "_info.json")


def read_px_per_mm(path: str | Path) -> float:
    """The ``px_per_mm`` of an ``<id>_info.json`` file; :class:`InputError` if missing or bad."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
        v = float(d["px_per_mm"])
    except FileNotFoundError:
        raise InputError(f"{p}: no such file (it should hold {{\"px_per_mm\": ...}})") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder (it should be a file holding {{\"px_per_mm\": ...}})") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError):
        raise InputError(f"{p}: expected a JSON object with a numeric 'px_per_mm'") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{p}: px_per_mm must be a positive number, got {v}")
    lo, hi = PX_PER_MM_RANGE
    if not lo <= v <= hi:  # the range detect accepts; 1e6 px/mm would turn every error into ~0 mm
        raise InputError(f"{p}: px_per_mm = {v:g} is outside the plausible range {lo:g}–{hi:g} px/mm")
    return v


def _points(shape: dict[str, Any], where: str) -> np.ndarray:
    try:
        pts = np.asarray(shape["points"], np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: 'points' must be a list of [x, y]") from None
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{where}: points contain NaN or infinity")
    return pts


def _shapes(d: Any, source: str) -> list[dict[str, Any]]:
    if not isinstance(d, dict) or not isinstance(d.get("shapes"), list):
        raise InputError(f"{source}: not a LabelMe file (no 'shapes' list)")
    for k, shape in enumerate(d["shapes"]):
        if not isinstance(shape, dict):
            raise InputError(f"{source}: shapes[{k}] is not an object")
        g = shape.get("group_id")
        if g is not None and (isinstance(g, bool) or not isinstance(g, int)):
            raise InputError(f"{source}: shapes[{k}]: group_id must be an integer or null, got {g!r}")
    return d["shapes"]


def group_ids(d: dict[str, Any], *, source: str = "label") -> list[int]:
    """The distinct ``group_id`` values of a parsed LabelMe dict, sorted (empty: one truss).

    Raises:
        InputError: some shapes have a group id and others do not (which truss would they be?).
    """
    shapes = _shapes(d, source)
    ids = [s.get("group_id") for s in shapes]
    if any(g is None for g in ids) and any(g is not None for g in ids):
        k = ids.index(None)
        raise InputError(f"{source}: shapes[{k}] has no group_id while other shapes have one")
    return sorted({g for g in ids if g is not None})


def labelme_to_features(d: dict[str, Any], px_per_mm: float, *, source: str = "label",
                        group_id: int | None = None) -> TrussFeatures:
    """Convert a parsed LabelMe dict to :class:`TrussFeatures` (px, original frame).

    Tomatoes: centre and radius = distance centre–rim point; junctions and ends in file order,
    junctions then sorted along the peduncle when one is given. Unknown labels are ignored.
    ``group_id``: read only the shapes of that truss (default: every shape).
    """
    centers: list[np.ndarray] = []
    radii: list[float] = []
    junctions: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    branches: list[np.ndarray] = []
    peduncle = np.zeros((0, 2))
    for k, shape in enumerate(_shapes(d, source)):
        if group_id is not None and shape.get("group_id") != group_id:
            continue
        label = str(shape.get("label", "")).strip().lower()
        kind = shape.get("shape_type", "polygon")
        where = f"{source}: shapes[{k}] ({label})"
        if label == "tomato":
            pts = _points(shape, where)
            if kind != "circle" or len(pts) != 2:
                raise InputError(f"{where}: a tomato must be a circle [centre, rim point]")
            r = float(np.hypot(*(pts[1] - pts[0])))
            if r <= 0:
                raise InputError(f"{where}: circle of zero radius")
            centers.append(pts[0])
            radii.append(r)
        elif label in ("junction", "end"):
            pts = _points(shape, where)
            if len(pts) != 1:
                raise InputError(f"{where}: expected one point")
            (junctions if label == "junction" else ends).append(pts[0])
        elif label == "peduncle":
            peduncle = _points(shape, where)
        elif label == "pedicel":
            branches.append(_points(shape, where))
    junctions_a = np.asarray(junctions, np.float64).reshape(-1, 2)
    if len(peduncle) >= 2 and len(junctions_a):
        junctions_a = junctions_a[np.argsort(polyline.project(peduncle, junctions_a).s, kind="stable")]
    w, h = d.get("imageWidth"), d.get("imageHeight")
    size = (int(w), int(h)) if isinstance(w, (int, float)) and isinstance(h, (int, float)) else None
    return TrussFeatures(
        px_per_mm=float(px_per_mm),
        centers=np.asarray(centers, np.float64).reshape(-1, 2),
        radii=np.asarray(radii, np.float64),
        peduncle=peduncle,
        junctions=junctions_a,
        ends=np.asarray(ends, np.float64).reshape(-1, 2),
        branches=branches,
        image=d.get("imagePath"),
        image_size=size,
    )


def _scale(label_path: Path, px_per_mm: float | None) -> float:
    if px_per_mm is None:
        return read_px_per_mm(info_path(label_path))
    if not (math.isfinite(float(px_per_mm)) and float(px_per_mm) > 0):
        raise InputError(f"px_per_mm must be a positive number, got {px_per_mm}")
    return float(px_per_mm)


def read_labelme(path: str | Path, px_per_mm: float | None = None) -> TrussFeatures:
    """Read a LabelMe label file into :class:`TrussFeatures`.

    Args:
        path: ``<id>.json`` label file.
        px_per_mm: image scale; default: read from ``<id>_info.json`` beside the label.

    Raises:
        InputError: missing or malformed file, or no scale available.
    """
    p = Path(path)
    d = read_json(p, "label file")
    return labelme_to_features(d, _scale(p, px_per_mm), source=str(p))


def labelme_to_trusses(d: dict[str, Any], px_per_mm: float, *, source: str = "label") -> list[TrussFeatures]:
    """One :class:`TrussFeatures` per ``group_id`` (sorted), or one for a file without group ids."""
    ids = group_ids(d, source=source)
    if not ids:
        return [labelme_to_features(d, px_per_mm, source=source)]
    return [labelme_to_features(d, px_per_mm, source=source, group_id=g) for g in ids]


def read_labelme_trusses(path: str | Path, px_per_mm: float | None = None) -> list[TrussFeatures]:
    """Read every truss of a LabelMe file (see :func:`labelme_to_trusses`); arguments as
    :func:`read_labelme`."""
    p = Path(path)
    d = read_json(p, "label file")
    return labelme_to_trusses(d, _scale(p, px_per_mm), source=str(p))


def features_to_labelme(f: TrussFeatures, image_path: str, *, with_stem: bool = True,
                        rim_angle: float = -math.pi / 4, flags: dict[str, bool] | None = None,
                        group_id: int | None = None) -> dict[str, Any]:
    """LabelMe dict of ``f``: tomato circles, junction and end points (+ stem linestrips).

    The rim point of each circle lies at ``rim_angle`` (rad, image frame) from its centre;
    ``flags`` become LabelMe's image-level flags; every shape gets ``group_id``.
    """
    def shape(label: str, kind: str, pts: np.ndarray) -> dict[str, Any]:
        return {"label": label, "points": [[float(x), float(y)] for x, y in np.reshape(pts, (-1, 2))],
                "group_id": group_id, "shape_type": kind, "flags": {}}

    rim = np.array([math.cos(rim_angle), math.sin(rim_angle)])
    shapes = [shape("tomato", "circle", np.stack([c, c + r * rim]))
              for c, r in zip(f.centers, f.radii)]
    shapes += [shape("junction", "point", j) for j in f.junctions]
    shapes += [shape("end", "point", e) for e in f.ends]
    if with_stem:
        if len(f.peduncle):
            shapes.append(shape("peduncle", "linestrip", f.peduncle))
        shapes += [shape("pedicel", "linestrip", b) for b in f.branches]
    w, h = f.image_size if f.image_size is not None else (None, None)
    return {"version": LABELME_VERSION, "flags": dict(flags or {}), "shapes": shapes, "imagePath": image_path,
            "imageData": None, "imageHeight": h, "imageWidth": w}


def trusses_to_labelme(trusses: list[TrussFeatures], image_path: str, **kwargs: Any) -> dict[str, Any]:
    """LabelMe dict of several trusses in one image, truss ``i`` as ``group_id = i``; keyword
    arguments as :func:`features_to_labelme` (the image size is the first truss's)."""
    if not trusses:
        raise InputError("no trusses to write")
    d = features_to_labelme(trusses[0], image_path, group_id=0, **kwargs)
    for i, f in enumerate(trusses[1:], start=1):
        d["shapes"] += features_to_labelme(f, image_path, group_id=i, **kwargs)["shapes"]
    return d


def write_labelme(path: str | Path, f: TrussFeatures | list[TrussFeatures], image_path: str | None = None) -> None:
    """Write ``f`` (one truss, or a list written with group ids) as a LabelMe file
    (``image_path`` defaults to ``<id>.png``)."""
    p = Path(path)
    image_path = image_path or p.stem + ".png"
    d = trusses_to_labelme(f, image_path) if isinstance(f, list) else features_to_labelme(f, image_path)
    p.write_text(json.dumps(d, indent=1))
