"""Pair a folder of predictions (features JSON) with a folder of labels (LabelMe) by file id."""

from __future__ import annotations

from pathlib import Path

from vinejax.errors import InputError
from vinejax.evaluate.metrics import JUNCTION_THRESHOLD_MM, TOMATO_THRESHOLD_MM, Summary, summarize
from vinejax.features import TrussFeatures
from vinejax.labelme import read_labelme


def _json_ids(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.glob("*.json")) if not p.stem.endswith("_info")}


def _folder(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} folder {p} does not exist")
    if not p.is_dir():
        raise InputError(f"{what} path {p} is not a folder")
    return p


def _load_prediction(path: Path) -> TrussFeatures:
    """A features JSON whose radii are positive (a negative radius would skew the mm errors)."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a features JSON file")
    pred = TrussFeatures.load(path)
    bad = [i for i, r in enumerate(pred.radii) if not r > 0]
    if bad:
        raise InputError(f"{path}: tomatoes[{bad[0]}].radius must be positive, got {pred.radii[bad[0]]:g}")
    return pred


def evaluate_folders(pred_dir: str | Path, truth_dir: str | Path, *,
                     tomato_threshold_mm: float = TOMATO_THRESHOLD_MM,
                     junction_threshold_mm: float = JUNCTION_THRESHOLD_MM) -> Summary:
    """Evaluate ``pred_dir/<id>.json`` (features JSON) against ``truth_dir/<id>.json`` (LabelMe).

    Each label needs ``truth_dir/<id>_info.json`` (px_per_mm, used for every mm figure). A label
    without prediction counts as nothing detected and is listed in ``Summary.missing``; a
    prediction without label is listed in ``Summary.unlabelled`` and ignored.

    Raises:
        InputError: a folder that does not exist, no labels, no prediction matching any label,
            or a malformed file (named in the message).
    """
    pred_root, truth_root = _folder(pred_dir, "prediction"), _folder(truth_dir, "truth")
    labels = _json_ids(truth_root)
    if not labels:
        raise InputError(f"no LabelMe <id>.json labels in {truth_root}")
    preds = _json_ids(pred_root)
    if not set(preds) & set(labels):
        raise InputError(f"no prediction in {pred_root} has the id of a label in {truth_root}")
    pairs = []
    for image_id, label_path in labels.items():
        truth = read_labelme(label_path)
        pred = _load_prediction(preds[image_id]) if image_id in preds else None
        pairs.append((image_id, pred, truth))
    return summarize(pairs, unlabelled=sorted(set(preds) - set(labels)),
                     tomato_threshold_mm=tomato_threshold_mm, junction_threshold_mm=junction_threshold_mm)
