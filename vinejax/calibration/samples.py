"""Calibration samples: measured joint angles + the marker's four image corners, and their JSON file.

File format::

    {"intrinsics": {"fx": .., "fy": .., "cx": .., "cy": .., "dist": [5], "width": .., "height": ..},
     "marker": {"dictionary": "DICT_4X4_50", "id": 26, "size_m": 0.039},
     "samples": [{"joints": [5 rad], "corners": [[x, y] × 4]}, ...]}

``corners`` may be ``null`` for a frame in which the marker was not found (the routine records those
too); an optional ``"name"`` per sample is used when reporting outliers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.camera_model import Intrinsics
from vinejax.errors import InputError
from vinejax.jsonio import atomic_write, read_json

N_JOINTS = 5


@dataclass(frozen=True)
class MarkerSpec:
    """An ArUco marker: OpenCV dictionary name, id, side length of the black square (m)."""

    dictionary: str = "DICT_4X4_50"
    id: int = 26
    size_m: float = 0.039

    def object_points(self) -> np.ndarray:
        """(4, 3) corners in the marker frame (m), OpenCV ArUco order: TL, TR, BR, BL; z = 0."""
        h = self.size_m / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def to_json(self) -> dict[str, Any]:
        return {"dictionary": self.dictionary, "id": self.id, "size_m": self.size_m}

    @classmethod
    def from_json(cls, d: Any) -> "MarkerSpec":
        import cv2

        if not isinstance(d, dict):
            raise InputError("marker: expected an object with dictionary, id, size_m")
        try:
            name, mid, size = str(d.get("dictionary", "DICT_4X4_50")), int(d["id"]), float(d["size_m"])
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"marker: missing or non-numeric field ({e})") from None
        if not hasattr(cv2.aruco, name) or not name.startswith("DICT_"):
            raise InputError(f"marker: unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50)")
        if not (math.isfinite(size) and size > 0):
            raise InputError("marker: size_m must be a positive length in metres")
        if mid < 0:
            raise InputError("marker: id must be ≥ 0")
        return cls(name, mid, size)


@dataclass
class CalibrationSamples:
    """Samples of one calibration run.

    Attributes:
        intrinsics: the colour camera's intrinsics (px).
        marker: the marker's dictionary, id and size.
        joints: (N, 5) measured joint angles, rad.
        corners: (N, 4, 2) marker corners, px, OpenCV order; NaN rows where the marker was not seen.
        names: N labels used in reports (default ``"sample 0"``, ...).
        extra: other top-level keys, kept on a round trip (e.g. the truth of a synthetic set).
    """

    intrinsics: Intrinsics
    marker: MarkerSpec
    joints: np.ndarray
    corners: np.ndarray
    names: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, float).reshape(-1, N_JOINTS)
        self.corners = np.asarray(self.corners, float).reshape(-1, 4, 2)
        if len(self.joints) != len(self.corners):
            raise InputError(f"{len(self.joints)} joint vectors but {len(self.corners)} corner sets")
        if not self.names:
            self.names = [f"sample {i}" for i in range(len(self.joints))]
        if len(self.names) != len(self.joints):
            raise InputError("one name per sample expected")

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def seen(self) -> np.ndarray:
        """(N,) bool: the marker was detected in that sample."""
        return np.all(np.isfinite(self.corners), axis=(1, 2))

    def only_seen(self) -> "CalibrationSamples":
        """The samples in which the marker was detected."""
        m = self.seen
        return CalibrationSamples(self.intrinsics, self.marker, self.joints[m], self.corners[m],
                                  [n for n, k in zip(self.names, m) if k], dict(self.extra))

    def to_json(self) -> dict[str, Any]:
        rows = []
        for q, c, n in zip(self.joints, self.corners, self.names):
            corners = c.tolist() if np.all(np.isfinite(c)) else None
            rows.append({"name": n, "joints": [float(v) for v in q], "corners": corners})
        out = {"intrinsics": self.intrinsics.to_json(), "marker": self.marker.to_json(), "samples": rows}
        out.update(self.extra)
        return out

    def save(self, path: str | Path) -> Path:
        """Write atomically (temp file + rename), so a crash never leaves half a file."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(p) as fh:  # a unique temporary name beside the file
            fh.write(json.dumps(self.to_json(), indent=1))
        return p

    @classmethod
    def from_json(cls, d: Any, source: str = "samples") -> "CalibrationSamples":
        if not isinstance(d, dict):
            raise InputError(f"{source}: expected a JSON object with intrinsics, marker, samples")
        for key in ("intrinsics", "marker", "samples"):
            if key not in d:
                raise InputError(f"{source}: missing key {key!r} (see the samples format in the README)")
        intr = Intrinsics.from_json(d["intrinsics"])
        marker = MarkerSpec.from_json(d["marker"])
        rows = d["samples"]
        if not isinstance(rows, list):
            raise InputError(f"{source}: 'samples' must be a list")
        joints, corners, names = [], [], []
        for i, s in enumerate(rows):
            if not isinstance(s, dict) or "joints" not in s or "corners" not in s:
                raise InputError(f"{source}: sample {i} needs 'joints' and 'corners'")
            try:
                q = np.asarray(s["joints"], float)
                c = (np.full((4, 2), np.nan) if s["corners"] is None
                     else np.asarray(s["corners"], float))
            except (TypeError, ValueError):
                raise InputError(f"{source}: sample {i} has non-numeric joints or corners") from None
            if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
                raise InputError(f"{source}: sample {i}: 'joints' must be {N_JOINTS} finite angles (rad)")
            if c.shape != (4, 2) or (s["corners"] is not None and not np.all(np.isfinite(c))):
                raise InputError(f"{source}: sample {i}: 'corners' must be 4 finite [x, y] pairs or null")
            joints.append(q)
            corners.append(c)
            names.append(str(s.get("name", f"sample {i}")))
        extra = {k: v for k, v in d.items() if k not in ("intrinsics", "marker", "samples")}
        return cls(intr, marker, np.reshape(joints, (-1, N_JOINTS)), np.reshape(corners, (-1, 4, 2)),
                   names, extra)

    @classmethod
    def load(cls, path: str | Path) -> "CalibrationSamples":
        p = Path(path)
        d = read_json(p, "samples file", hint="fix or re-record the samples")
        return cls.from_json(d, str(p))
