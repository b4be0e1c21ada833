"""A dataset as items, and the output folder that records them: one result file per input,
written atomically, and a manifest that makes a re-run skip what is finished.

An *item* is one input file (an image, or a features JSON) with a unique ``name`` (its file
stem); its result is ``OUT/<name>.json``. The manifest ``OUT/manifest.jsonl`` has one line per
finished item (``done`` or ``failed``), appended by the driver alone after the result file is in
place, so a line never names a result that is not there. Failed items are also listed, one line
each, in ``OUT/errors.txt``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vinejax.errors import InputError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
MANIFEST = "manifest.jsonl"
ERRORS = "errors.txt"
SUMMARY = "summary.json"
#: Files in OUT that are not results.
RESERVED = {MANIFEST, ERRORS, SUMMARY}


@dataclass(frozen=True)
class Item:
    """One input: ``path`` (absolute) and ``name`` (the stem; the result is ``<name>.json``)."""

    path: str
    name: str


def _wanted(p: Path, kind: str) -> bool:
    if kind == "image":
        return p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith("_features")
    return p.suffix.lower() == ".json" and not p.stem.endswith("_info") and p.name not in RESERVED


def collect_items(source: str | Path, kind: str) -> list[Item]:
    """Items of ``source``: a folder (its ``kind`` files, ``"image"`` or ``"features"``, not
    recursive, sorted) or a list file (one path per line, relative to the list file's folder;
    blank lines and ``#`` comments ignored). A listed path that is missing stays an item, so that
    it fails as one line of the error list.

    Raises:
        InputError: ``source`` missing, nothing found, or two inputs with the same name.
    """
    src = Path(source)
    if src.is_dir():
        paths = sorted(p for p in src.iterdir() if p.is_file() and _wanted(p, kind))
    elif src.is_file():
        try:
            lines = src.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"{src}: cannot read the list file ({e})") from None
        paths = [(src.parent / s.strip()) for s in lines if s.strip() and not s.strip().startswith("#")]
    else:
        raise InputError(f"{src}: no such folder or list file")
    if not paths:
        raise InputError(f"{src}: no {'images' if kind == 'image' else 'features JSON files'} found")
    items: list[Item] = []
    seen: dict[str, str] = {}
    for p in paths:
        item = Item(str(p.resolve()), p.stem)
        if item.name in seen and seen[item.name] != item.path:
            raise InputError(f"{seen[item.name]} and {item.path} have the same name; "
                             "they would write the same result")
        if item.name not in seen:
            seen[item.name] = item.path
            items.append(item)
    return items


def remove_stale_temporaries(out_dir: Path) -> int:
    """Delete temporary files left by writers that died (call when no writer runs)."""
    n = 0
    for p in out_dir.glob(".*.tmp"):
        p.unlink(missing_ok=True)
        n += 1
    return n


class Manifest:
    """``OUT/manifest.jsonl``: what is finished. Only the driver writes it (one line per item,
    flushed and synced); a torn last line from a crash is ignored on reading."""

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / MANIFEST
        self.entries: dict[str, dict[str, Any]] = {}
        if self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    e = json.loads(line)
                    self.entries[str(e["name"])] = e
                except (json.JSONDecodeError, KeyError, TypeError):
                    continue   # a line cut short by a crash: that item is simply not finished

    def finished(self, item: Item, retry_failed: bool = False) -> bool:
        """True when ``item`` is done (and its result exists) or failed (unless ``retry_failed``)."""
        e = self.entries.get(item.name)
        if e is None or e.get("path") != item.path:
            return False
        if e["status"] == "done":
            return (self.out_dir / f"{item.name}.json").is_file()
        return not retry_failed

    def record(self, entries: list[dict[str, Any]]) -> None:
        """Append finished items (each ``{"name", "path", "status", ...}``); failures also go to
        ``errors.txt``."""
        if not entries:
            return
        with open(self.path, "a") as f:
            for e in entries:
                f.write(json.dumps(e) + "\n")
            f.flush()
            os.fsync(f.fileno())
        failed = [e for e in entries if e["status"] == "failed"]
        if failed:
            with open(self.out_dir / ERRORS, "a") as f:
                for e in failed:
                    f.write(f"{e['path']}: {e['error']}\n")
        for e in entries:
            self.entries[e["name"]] = e
