"""Truss features: the value the vision front-end produces and the grasp core consumes.

All coordinates are pixels ``(x, y)`` in the ORIGINAL image frame (x right, y down). Distances
are converted to mm with ``px_per_mm`` only when reported to people. The JSON form is the one of
``DESIGN.md`` ("Features JSON"); extra keys are allowed and kept.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.errors import InputError
from vinejax.jsonio import read_json

#: Machine-readable status values of a features record.
STATUSES = ("ok", "no_truss", "no_tomatoes", "no_peduncle", "no_grasp", "bad_image", "several_trusses")


@dataclass
class Grasp2D:
    """A grasp in the image plane.

    Attributes:
        found: whether a feasible grasp exists.
        xy: grasp centre, pixels ``(2,)`` in the original frame (NaN-free; zeros when not found).
        angle: gripper CLOSING direction in the image plane, radians, in ``(-pi/2, pi/2]``
            (the fingers close across the stem, so this is the stem direction + pi/2).
        reason: why no grasp was found (``""`` when found).
        extra: anything else a planner wants to report (score, arc-length position, ...).
        opening_mm: finger opening the planner chose (distance between the inner faces, mm),
            or None when it does not say (open fully). JSON key ``opening_mm``.
    """

    found: bool
    xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    angle: float = 0.0
    reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    opening_mm: float | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"found": bool(self.found)}
        if self.found:
            out["xy"] = [float(v) for v in self.xy]
            out["angle"] = float(self.angle)
        else:
            out["reason"] = self.reason
        if self.opening_mm is not None:
            out["opening_mm"] = float(self.opening_mm)
        out.update(self.extra)
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Grasp2D":
        found = bool(d.get("found", False))
        keys = ("found", "xy", "angle", "reason", "opening_mm")
        extra = {k: v for k, v in d.items() if k not in keys}
        opening = d.get("opening_mm")
        opening = None if opening is None else float(_arr(opening, (), "grasp.opening_mm"))
        if not found:
            return cls(False, reason=str(d.get("reason", "")), extra=extra, opening_mm=opening)
        return cls(True, _arr(d["xy"], (2,), "grasp.xy"), float(d["angle"]), "", extra, opening)


@dataclass
class TrussFeatures:
    """Geometric features of one truss in one image.

    Attributes:
        px_per_mm: image scale at the peduncle, pixels per millimetre.
        centers: tomato centres, ``(N, 2)`` px.
        radii: tomato radii, ``(N,)`` px.
        peduncle: the main stem as an ordered polyline, ``(K, 2)`` px (K = 0 when not found).
        junctions: where pedicels branch off the peduncle, ``(J, 2)`` px, ordered along it.
        ends: the peduncle's two end points, ``(E, 2)`` px (E is 0 or 2).
        branches: other stem parts (pedicels, calyx arms) as polylines, each ``(M, 2)`` px; used
            by the grasp core's clearance test.
        status: ``"ok"`` or a short reason (see :data:`STATUSES`).
        image: the image's file name, if any.
        image_size: ``(width, height)`` of the original image in px, if known.
        grasp: the chosen grasp, once planned.
        timing_ms: per-step wall time in milliseconds.
        extra: other JSON keys, kept untouched on a round trip.
    """

    px_per_mm: float
    centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    peduncle: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    junctions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    ends: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    branches: list[np.ndarray] = field(default_factory=list)
    status: str = "ok"
    image: str | None = None
    image_size: tuple[int, int] | None = None
    grasp: Grasp2D | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def com(self) -> np.ndarray | None:
        """Truss centre of mass ``Σ r³ c / Σ r³``, ``(2,)`` px, or None without tomatoes."""
        if len(self.radii) == 0:
            return None
        w = np.asarray(self.radii, float) ** 3
        return (w[:, None] * np.asarray(self.centers, float)).sum(0) / w.sum()

    def to_json(self) -> dict[str, Any]:
        """The features JSON of DESIGN.md (plain Python types, ready for ``json.dump``)."""
        com = self.com
        out: dict[str, Any] = {
            "image": self.image,
            "px_per_mm": float(self.px_per_mm),
            "status": self.status,
            "tomatoes": [
                {"center": [float(c[0]), float(c[1])], "radius": float(r)}
                for c, r in zip(self.centers, self.radii)
            ],
            "com": None if com is None else [float(com[0]), float(com[1])],
            "peduncle": {
                "path": _list2(self.peduncle),
                "junctions": _list2(self.junctions),
                "ends": _list2(self.ends),
                "branches": [_list2(b) for b in self.branches],
            },
            "grasp": (self.grasp or Grasp2D(False, reason="not planned")).to_json(),
            "timing_ms": {k: round(float(v), 3) for k, v in self.timing_ms.items()},
        }
        if self.image_size is not None:
            out["image_size"] = [int(self.image_size[0]), int(self.image_size[1])]
        for k, v in self.extra.items():
            out.setdefault(k, v)
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "TrussFeatures":
        """Parse a features JSON dict; raises :class:`InputError` naming the bad field."""
        if not isinstance(d, dict):
            raise InputError("features JSON must be an object")
        try:
            ppm = float(d["px_per_mm"])
        except (KeyError, TypeError, ValueError):
            raise InputError("features JSON: 'px_per_mm' missing or not a number") from None
        if not (math.isfinite(ppm) and ppm > 0):
            raise InputError(f"features JSON: px_per_mm must be a positive number, got {ppm}")
        toms = d.get("tomatoes", []) or []
        try:
            centers = _arr([t["center"] for t in toms], (-1, 2), "tomatoes[].center")
            radii = _arr([t["radius"] for t in toms], (-1,), "tomatoes[].radius")
        except (KeyError, TypeError):
            raise InputError("features JSON: each tomato needs 'center' [x, y] and 'radius'") from None
        ped = d.get("peduncle") or {}
        grasp = d.get("grasp")
        known = {"image", "px_per_mm", "status", "tomatoes", "com", "peduncle", "grasp",
                 "timing_ms", "image_size"}
        size = d.get("image_size")
        return cls(
            px_per_mm=ppm,
            centers=centers,
            radii=radii,
            peduncle=_arr(ped.get("path", []), (-1, 2), "peduncle.path"),
            junctions=_arr(ped.get("junctions", []), (-1, 2), "peduncle.junctions"),
            ends=_arr(ped.get("ends", []), (-1, 2), "peduncle.ends"),
            branches=[_arr(b, (-1, 2), "peduncle.branches[]") for b in ped.get("branches", [])],
            status=str(d.get("status", "ok")),
            image=d.get("image"),
            image_size=None if size is None else (int(size[0]), int(size[1])),
            grasp=None if grasp is None else Grasp2D.from_json(grasp),
            timing_ms={k: float(v) for k, v in (d.get("timing_ms") or {}).items()},
            extra={k: v for k, v in d.items() if k not in known},
        )

    def save(self, path: str | Path) -> None:
        """Write the features JSON to ``path``."""
        Path(path).write_text(json.dumps(self.to_json(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "TrussFeatures":
        """Read a features JSON file; :class:`InputError` if missing or malformed."""
        p = Path(path)
        d = read_json(p, "features JSON file")
        try:
            return cls.from_json(d)
        except InputError as e:
            raise InputError(f"{p}: {e}") from None


def _list2(a: np.ndarray) -> list[list[float]]:
    return [[float(p[0]), float(p[1])] for p in np.asarray(a, float).reshape(-1, 2)]


def _arr(v: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Convert to a finite float array of the given shape (-1 = any length)."""
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not numeric") from None
    if a.size == 0:
        return np.zeros(tuple(0 if s == -1 else s for s in shape))
    try:
        a = a.reshape(shape)
    except ValueError:
        raise InputError(f"{name}: expected shape {shape}, got {a.shape}") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or infinity")
    return a
