"""Truss features: the value the vision front-end produces and the grasp core consumes.

All coordinates are pixels ``(x, y)`` in the ORIGINAL image frame (x right, y down). Distances
are converted to mm with ``px_per_mm`` only when reported to people. The JSON form is
:meth:`TrussFeatures.to_json`'s; :meth:`TrussFeatures.from_json` checks every field's type and
shape (one-line :class:`InputError` naming the field); unknown keys are kept as they are.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.checks import px_per_mm as checked_px_per_mm
from vinejax.errors import InputError
from vinejax.jsonio import read_json

#: Machine-readable status values of a features record.
STATUSES = ("ok", "no_truss", "no_tomatoes", "no_peduncle", "no_grasp", "bad_image", "several_trusses",
            "too_complex")
#: Statuses of a record that holds no truss at all: there is nothing to plan on.
NO_TRUSS_STATUSES = ("no_truss", "bad_image")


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
    def from_json(cls, d: Any, where: str = "grasp") -> Grasp2D:
        """Parse a grasp JSON object; :class:`InputError` naming the field (``where`` prefixes it)."""
        d = _object(d, where)
        found = d.get("found", False)
        if not isinstance(found, bool):
            raise InputError(f"{where}.found: must be true or false, got {_shown(found)}")
        extra = {k: v for k, v in d.items() if k not in ("found", "xy", "angle", "reason", "opening_mm")}
        opening = d.get("opening_mm")
        opening = None if opening is None else _number(opening, f"{where}.opening_mm")
        if not found:
            return cls(False, reason=_string(d.get("reason", ""), f"{where}.reason"), extra=extra,
                       opening_mm=opening)
        for key in ("xy", "angle"):
            if key not in d:
                raise InputError(f"{where}: a found grasp needs 'xy' [x, y] and 'angle' (rad); '{key}' is missing")
        return cls(True, _arr(d["xy"], (2,), f"{where}.xy"), _number(d["angle"], f"{where}.angle"), "", extra,
                   opening)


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
        truncated: ``(N,)`` bool, tomatoes cut by the image border (empty = none known).
        trusses: every truss in view, each a full record with its own status (empty when the
            record describes a single truss); the top-level fields describe the one to pick first.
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
    truncated: np.ndarray = field(default_factory=lambda: np.zeros((0,), bool))
    trusses: list["TrussFeatures"] = field(default_factory=list)

    @property
    def com(self) -> np.ndarray | None:
        """Truss centre of mass ``Σ r³ c / Σ r³``, ``(2,)`` px, or None without tomatoes."""
        if len(self.radii) == 0:
            return None
        w = np.asarray(self.radii, float) ** 3
        return (w[:, None] * np.asarray(self.centers, float)).sum(0) / w.sum()

    def to_json(self) -> dict[str, Any]:
        """The features JSON (plain Python types, ready for ``json.dump``)."""
        com = self.com
        out: dict[str, Any] = {
            "image": self.image,
            "px_per_mm": float(self.px_per_mm),
            "status": self.status,
            "tomatoes": [
                {"center": [float(c[0]), float(c[1])], "radius": float(r), "truncated": cut}
                for c, r, cut in zip(self.centers, self.radii, self._truncated_list())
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
        if self.trusses:
            out["trusses"] = [t.to_json() for t in self.trusses]
        for k, v in self.extra.items():
            out.setdefault(k, v)
        return out

    def _truncated_list(self) -> list[bool]:
        cut = np.asarray(self.truncated, bool).reshape(-1)
        return [bool(v) for v in cut] if len(cut) == len(self.radii) else [False] * len(self.radii)

    @classmethod
    def from_json(cls, d: Any, source: str = "features JSON") -> TrussFeatures:
        """Parse a features JSON object, checking every field's type and shape.

        ``null`` stands for an absent optional field. ``trusses`` (several trusses in one image)
        must be a list of features objects; each is checked the same way and kept as given.

        Raises:
            InputError: one line, ``"<source>: <field>: <what is wrong>"``; ``px_per_mm`` must lie
                in :data:`vinejax.checks.PX_PER_MM_RANGE`.
        """
        d = _object(d, source)
        if d.get("px_per_mm") is None:
            raise InputError(f"{source}: 'px_per_mm' is missing")
        ppm = checked_px_per_mm(_number(d["px_per_mm"], f"{source}: px_per_mm"), f"{source}: px_per_mm")
        tomatoes = _list(d.get("tomatoes"), f"{source}: tomatoes")
        centers, radii = [], []
        for i, t in enumerate(tomatoes):
            t = _object(t, f"{source}: tomatoes[{i}]")
            for key in ("center", "radius"):
                if key not in t:
                    raise InputError(f"{source}: tomatoes[{i}]: needs 'center' [x, y] and 'radius'; '{key}' is missing")
            centers.append(_arr(t["center"], (2,), f"{source}: tomatoes[{i}].center"))
            radii.append(_number(t["radius"], f"{source}: tomatoes[{i}].radius"))
        ped = _object(_or_empty(d.get("peduncle")), f"{source}: peduncle",
                      "an object with 'path', 'junctions', 'ends', 'branches'")
        branches = _list(ped.get("branches"), f"{source}: peduncle.branches")
        grasp = d.get("grasp")
        timing = _object(_or_empty(d.get("timing_ms")), f"{source}: timing_ms", "an object of numbers (ms)")
        sub = [cls.from_json(t, f"{source}: trusses[{i}]")
               for i, t in enumerate(_list(d.get("trusses"), f"{source}: trusses"))]
        image = d.get("image")
        if image is not None and not isinstance(image, str):
            raise InputError(f"{source}: image: must be a file name or null, got {_shown(image)}")
        known = {"image", "px_per_mm", "status", "tomatoes", "com", "peduncle", "grasp",
                 "timing_ms", "image_size", "trusses"}
        return cls(
            px_per_mm=ppm,
            centers=np.asarray(centers, np.float64).reshape(-1, 2),
            radii=np.asarray(radii, np.float64),
            peduncle=_arr(ped.get("path"), (-1, 2), f"{source}: peduncle.path"),
            junctions=_arr(ped.get("junctions"), (-1, 2), f"{source}: peduncle.junctions"),
            ends=_arr(ped.get("ends"), (-1, 2), f"{source}: peduncle.ends"),
            branches=[_arr(b, (-1, 2), f"{source}: peduncle.branches[{i}]") for i, b in enumerate(branches)],
            status=_string(d.get("status", "ok"), f"{source}: status"),
            image=image,
            image_size=_image_size(d.get("image_size"), f"{source}: image_size"),
            grasp=None if grasp is None else Grasp2D.from_json(grasp, f"{source}: grasp"),
            timing_ms={str(k): _number(v, f"{source}: timing_ms.{k}") for k, v in timing.items()},
            extra={k: v for k, v in d.items() if k not in known},
            truncated=np.array([bool(t.get("truncated", False)) for t in tomatoes], bool),
            trusses=sub,
        )

    def save(self, path: str | Path) -> None:
        """Write the features JSON to ``path``."""
        Path(path).write_text(json.dumps(self.to_json(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "TrussFeatures":
        """Read a features JSON file; :class:`InputError` if missing or malformed."""
        p = Path(path)
        return cls.from_json(read_json(p, "features JSON file"), source=str(p))


def choose_truss(trusses: list[TrussFeatures]) -> tuple[int, str]:
    """Which truss of an image to pick first: ``(index, why)``.

    Order: a detected truss (``ok``) before one whose features are incomplete; a planned grasp
    that is clear of every tomato and pedicel before a blocked one, and a blocked one before none
    (when grasps are planned); then the truss nearest the image centre, where the camera sees it
    least obliquely and the arm reaches it most comfortably. Raises :class:`InputError` on an
    empty list.
    """
    if not trusses:
        raise InputError("no trusses to choose from")

    def rank(t: TrussFeatures) -> tuple[int, int, float]:
        g = t.grasp
        grasp_rank = 2 if g is None or not g.found else (0 if g.extra.get("clear", True) else 1)
        com = t.com
        if com is None or t.image_size is None:
            dist = float("inf")
        else:
            dist = float(np.hypot(com[0] - 0.5 * t.image_size[0], com[1] - 0.5 * t.image_size[1]))
        return (0 if t.status == "ok" else 1, grasp_rank, dist)

    ranks = [rank(t) for t in trusses]
    best = min(range(len(trusses)), key=lambda i: ranks[i])
    if len(trusses) == 1:
        return best, "the only truss in view"
    s, g, _ = ranks[best]
    why = ("detected completely" if s == 0 else "no truss was detected completely")
    if any(r[1] < 2 for r in ranks):
        why += ", " + ("clear grasp" if g == 0 else "grasp blocked on every truss" if g == 1
                       else "no grasp on any truss")
    tied = [i for i, r in enumerate(ranks) if r[:2] == ranks[best][:2]]
    if len(tied) > 1:
        why += f", nearest the image centre of {len(tied)}"
    return best, why


def with_chosen_truss(record: TrussFeatures) -> TrussFeatures:
    """``record`` with its top-level fields set to the truss :func:`choose_truss` picks among
    ``record.trusses`` (as planned so far), and ``extra["chosen"] = {"index", "why"}``; a
    single-truss record is returned as it is."""
    if not record.trusses:
        return record
    best, why = choose_truss(record.trusses)
    t = record.trusses[best]
    out = dataclasses.replace(t, extra=dict(t.extra), timing_ms=dict(record.timing_ms),
                              trusses=record.trusses)
    out.extra["chosen"] = {"index": best, "why": why}
    return out


def choose_planned(record: TrussFeatures, plan: Callable[[TrussFeatures], Grasp2D]) -> TrussFeatures:
    """Plan the grasp of every detected truss of a multi-truss record with ``plan`` (features →
    :class:`Grasp2D`; a truss without one gets status ``no_grasp``) and return
    :func:`with_chosen_truss` of it. A single-truss record is returned as it is."""
    if not record.trusses:
        return record
    for t in record.trusses:
        if t.status == "ok":
            t.grasp = plan(t)
            if not t.grasp.found:
                t.status = "no_grasp"
    return with_chosen_truss(record)


def _list2(a: np.ndarray) -> list[list[float]]:
    return [[float(p[0]), float(p[1])] for p in np.asarray(a, float).reshape(-1, 2)]


def _shown(v: Any) -> str:
    """A JSON value, shortened for a one-line message."""
    text = json.dumps(v) if isinstance(v, (dict, list, str, int, float, bool)) or v is None else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _or_empty(v: Any) -> Any:
    """``{}`` for a JSON null (an absent optional object), else ``v`` unchanged."""
    return {} if v is None else v


def _object(v: Any, name: str, what: str = "an object") -> dict[str, Any]:
    if not isinstance(v, dict):
        raise InputError(f"{name}: expected {what}, got {_shown(v)}")
    return v


def _list(v: Any, name: str) -> list[Any]:
    if v is None:
        return []
    if not isinstance(v, list):
        raise InputError(f"{name}: expected a list, got {_shown(v)}")
    return v


def _number(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{name}: expected a finite number, got {_shown(v)}")
    return float(v)


def _string(v: Any, name: str) -> str:
    if not isinstance(v, str):
        raise InputError(f"{name}: expected a string, got {_shown(v)}")
    return v


def _image_size(v: Any, name: str) -> tuple[int, int] | None:
    if v is None:
        return None
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)):
        raise InputError(f"{name}: expected [width, height] in px, got {_shown(v)}")
    return int(v[0]), int(v[1])


def _arr(v: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Convert to a finite float array of the given shape (-1 = any length); None is empty."""
    if v is None:
        v = []
    if isinstance(v, (str, dict, bool)):
        raise InputError(f"{name}: expected numbers, got {_shown(v)}")
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not numeric, got {_shown(v)}") from None
    if a.size == 0 and -1 in shape:
        return np.zeros(tuple(0 if s == -1 else s for s in shape))
    try:
        a = a.reshape(shape)
    except ValueError:
        want = {(2,): "[x, y]", (-1, 2): "a list of [x, y] points", (-1,): "a list of numbers"}.get(shape, str(shape))
        raise InputError(f"{name}: expected {want}, got {_shown(v)}") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or infinity")
    return a
