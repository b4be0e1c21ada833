"""Write a folder of synthetic scenes: ``<id>.png``, ``<id>_info.json``, ``<id>.json`` (LabelMe)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vinejax.errors import InputError
from vinejax.synth.render import LIGHTS
from vinejax.synth.scene import generate_scene
from vinejax.synth.surfaces import BACKGROUNDS
from vinejax.synth.truss import generate_truss

#: ``background`` / ``light`` value that draws a kind per image.
MIXED = "mixed"


def sample_id(seed: int) -> str:
    """File id of the scene generated from ``seed`` (``000042``)."""
    return f"{int(seed):06d}"


def pick_kind(value: str, kinds: tuple[str, ...], seed: int, salt: int) -> str:
    """``value``, or for ``mixed`` a kind drawn from ``kinds`` by ``seed``."""
    if value != MIXED:
        return value
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, salt]))
    return str(kinds[int(rng.integers(len(kinds)))])


def write_dataset(out_dir: str | Path, n: int, seed0: int = 0, progress: bool = True, *,
                  force: bool = False, width: int = 1280, height: int = 720,
                  **scene: Any) -> list[Path]:
    """Generate ``n`` scenes from seeds ``seed0 .. seed0 + n - 1`` into ``out_dir``.

    Each gives ``<id>.png`` (RGB), ``<id>_info.json`` (``{"px_per_mm": ..., "seed": ...}``, and
    for non-default scenes how it was made) and ``<id>.json`` (LabelMe: tomato circles, junction
    and end points, peduncle and pedicel linestrips; per truss a ``group_id``), with ``<id>`` =
    :func:`sample_id` of the seed. ``scene`` takes the keywords of
    :func:`~vinejax.synth.scene.generate_scene` (``background`` and ``light`` may be ``mixed``);
    without any, the images are those of :func:`~vinejax.synth.truss.generate_truss`.

    Returns:
        The written image paths, in seed order.

    Raises:
        InputError: ``n < 1``, ``out_dir`` is a file, (without ``force``) a target file exists,
            or bad scene options.
    """
    if int(n) < 1:
        raise InputError(f"n must be at least 1, got {n}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    seeds = range(int(seed0), int(seed0) + int(n))
    if not force and out.is_dir():
        for s in seeds:
            for suffix in (".png", ".json", "_info.json"):
                p = out / (sample_id(s) + suffix)
                if p.exists():
                    raise InputError(f"{p} exists; use another folder or --force to overwrite")
    for key, kinds in (("background", BACKGROUNDS), ("light", LIGHTS)):
        v = scene.get(key)
        if v is not None and v != MIXED and v not in kinds:
            raise InputError(f"unknown {key} {v!r}; expected one of {', '.join(kinds)}, {MIXED}")
    out.mkdir(parents=True, exist_ok=True)
    iterator = seeds
    if progress:
        from tqdm import tqdm

        iterator = tqdm(seeds, desc="synth", unit="img")
    written = []
    for s in iterator:
        sid = sample_id(s)
        if scene:
            kw = dict(scene)
            kw["background"] = pick_kind(kw.get("background", "belt"), BACKGROUNDS, s, 30001)
            kw["light"] = pick_kind(kw.get("light", "even"), LIGHTS, s, 30002)
            sc = generate_scene(s, width=width, height=height, **kw)
            image, info, label = sc.image, sc.info(), sc.labelme(f"{sid}.png")
        else:
            truss = generate_truss(s, width=width, height=height)
            image, info = truss.image, {"px_per_mm": truss.px_per_mm, "seed": s}
            label = truss.labelme(f"{sid}.png")
        png = out / f"{sid}.png"
        if not cv2.imwrite(str(png), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
            raise InputError(f"{png}: cannot write")
        (out / f"{sid}_info.json").write_text(json.dumps(info))
        (out / f"{sid}.json").write_text(json.dumps(label, indent=1))
        written.append(png)
    return written
