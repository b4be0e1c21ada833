"""What one worker does to a batch of items: ``detect`` (image → features JSON), ``plan``
(features JSON → the same with its grasp) or ``pipeline`` (both). The trusses of a batch are
planned together by one :func:`~vinejax.geometry.plan_winners` call, packed to fixed padded
sizes, so a worker compiles the planner once (in :meth:`Worker.warm`) and never per image.

The features and grasps are those of ``vinejax detect --plan``: the image scale from the given
``px_per_mm`` or ``<id>_info.json`` beside the image, :func:`~vinejax.vision.detect`, the grasp
planned for ``ok`` trusses only, and ``no_grasp`` when none is found. The grasp comes from
``plan_winners`` (the same winner as ``plan_grasp``; ``extra`` holds the winner's figures, not the
candidate counts).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.errors import InputError, VinejaxError
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry import GripperParams, pack_features, plan_winners
from vinejax.geometry.batch import bucket
from vinejax.geometry.plan import SINGLE_TRUSS_SIZES, grasp_from_winners
from vinejax.geometry.toy import random_truss
from vinejax.geometry.winners import RESCORE_BUCKETS, warm_winners
from vinejax.jsonio import write_atomic
from vinejax.scale.items import Item
from vinejax.vision import detect, load_image
from vinejax.vision.scale import info_file, scale_from_info

MODES = ("detect", "plan", "pipeline")
#: Minimum padded sizes of a worker's planner batches: rendered trusses' stems give up to 256
#: segments, so with these nearly every batch has one shape (compiled once, in warm()).
WORKER_SIZES = {**SINGLE_TRUSS_SIZES, "S": 256}


def image_scale(image: Path, px_per_mm: float | None) -> float:
    """``px_per_mm`` if given, else ``<id>_info.json``'s beside the image
    (:func:`~vinejax.vision.scale.scale_from_info`); InputError if neither: a worker does not
    estimate the scale."""
    if px_per_mm is not None:
        return float(px_per_mm)
    value = scale_from_info(image)
    if value is None:
        raise InputError(f"{image}: no px_per_mm (give --px-per-mm or put {info_file(image).name} beside it)")
    return value


class Worker:
    """One warm detector + planner. ``run(items)`` processes a batch and writes each result to
    ``out_dir/<name>.json`` atomically; it returns one manifest entry per item (``status`` done or
    failed, the one-line ``error``, ``stage_ms`` per stage). Item errors never escape: a bad input
    costs its own entry only.

    Args:
        mode: ``detect``, ``plan`` or ``pipeline``.
        out_dir: result folder (shared with the driver).
        px_per_mm: image scale for every image (None: from ``<id>_info.json``).
        batch_size: trusses per ``plan_winners`` call (batches are padded to it: one shape).
        gripper: planner gripper (default the PincherX 150's).
        devices: JAX devices of this worker's planner (None: all local ones).
    """

    def __init__(self, mode: str, out_dir: str | Path, *, px_per_mm: float | None = None,
                 batch_size: int = 8, gripper: GripperParams | None = None, devices: Any = None):
        if mode not in MODES:
            raise InputError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.out_dir = Path(out_dir)
        self.px_per_mm = px_per_mm
        self.batch_size = int(batch_size)
        self.gripper = gripper or GripperParams.default()
        self.devices = devices

    # ------------------------------------------------------------------ planning, batched
    def _pack(self, feats: list[TrussFeatures]):
        batch = pack_features(feats, min_sizes=WORKER_SIZES, space_mm=self.gripper.space_mm)
        if batch.n_candidates < SINGLE_TRUSS_SIZES["C"]:
            batch = dataclasses.replace(batch, n_candidates=SINGLE_TRUSS_SIZES["C"])
        return batch

    def plan(self, feats: list[TrussFeatures]) -> list[Grasp2D | str]:
        """Grasps of ``feats`` (one ``plan_winners`` call per ``batch_size`` trusses, padded by
        repeating the first); a truss that cannot be packed gets its error message instead."""
        out: list[Grasp2D | str] = [""] * len(feats)
        ok = []
        for i, f in enumerate(feats):
            try:
                pack_features([f])      # cheap check, so one bad truss does not sink its batch
                ok.append(i)
            except VinejaxError as e:
                out[i] = str(e)
        for lo in range(0, len(ok), self.batch_size):
            rows = ok[lo:lo + self.batch_size]
            group = [feats[i] for i in rows]
            group += [group[0]] * (self.batch_size - len(group))
            won = plan_winners(self._pack(group), self.gripper, rescore_full_size=True, devices=self.devices)
            for j, i in enumerate(rows):
                g = grasp_from_winners(won, j, float(feats[i].px_per_mm))
                if g.found and not (np.all(np.isfinite(g.xy)) and math.isfinite(g.angle)):
                    g = Grasp2D(False, reason="numerical_error")   # never hand a NaN on
                out[i] = g
        return out

    def warm(self) -> None:
        """Compile every planner shape this worker's batches can need (each pass of
        ``plan_winners`` and the full scorer, for each row bucket up to the batch size)."""
        rows = sorted({bucket(n, RESCORE_BUCKETS) for n in range(1, self.batch_size + 1)} | {self.batch_size})
        for n in rows:
            warm_winners(self._pack([random_truss(0)] * n), self.gripper)

    # ------------------------------------------------------------------ one batch of items
    def _load(self, item: Item) -> TrussFeatures:
        if self.mode == "plan":
            return TrussFeatures.load(item.path)
        path = Path(item.path)
        rgb = load_image(path)
        return detect(rgb, image_scale(path, self.px_per_mm), image_name=path.name)

    def run(self, items: list[Item]) -> list[dict[str, Any]]:
        entries: list[dict[str, Any]] = []
        feats: list[TrussFeatures | None] = []
        for item in items:
            t0 = time.perf_counter()
            try:
                f = self._load(item)
                feats.append(f)
                stage = "load" if self.mode == "plan" else "detect"
                entries.append({"name": item.name, "path": item.path, "status": "done",
                                "stage_ms": {stage: 1e3 * (time.perf_counter() - t0)}})
            except VinejaxError as e:
                feats.append(None)
                entries.append({"name": item.name, "path": item.path, "status": "failed", "error": str(e)})
        if self.mode != "detect":
            todo = {i: f for i, f in enumerate(feats) if f is not None and f.status == "ok"}
            t0 = time.perf_counter()
            grasps = self.plan(list(todo.values()))
            each = 1e3 * (time.perf_counter() - t0) / max(len(todo), 1)
            for (i, f), g in zip(todo.items(), grasps):
                if isinstance(g, str):
                    feats[i] = None
                    entries[i].update(status="failed", error=g)
                    continue
                f.grasp = g
                f.timing_ms["grasp"] = each
                entries[i]["stage_ms"]["plan"] = each
                if not g.found:
                    f.status = "no_grasp"
        for feat, entry in zip(feats, entries):
            if feat is None:
                continue
            t0 = time.perf_counter()
            try:
                write_atomic(self.out_dir / f"{entry['name']}.json", json.dumps(feat.to_json(), indent=1))
            except OSError as err:
                entry.update(status="failed", error=f"cannot write the result ({err})")
                continue
            entry["stage_ms"]["write"] = 1e3 * (time.perf_counter() - t0)
            entry["result"] = feat.status
        return entries
