"""Write a folder of synthetic trusses: ``<id>.png``, ``<id>_info.json``, ``<id>.json`` (LabelMe)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2

from vinejax.errors import InputError
from vinejax.synth.truss import generate_truss


def sample_id(seed: int) -> str:
    """File id of the truss generated from ``seed`` (``000042``)."""
    return f"{int(seed):06d}"


def write_dataset(out_dir: str | Path, n: int, seed0: int = 0, progress: bool = True, *,
                  force: bool = False, width: int = 1280, height: int = 720) -> list[Path]:
    """Generate ``n`` trusses from seeds ``seed0 .. seed0 + n - 1`` into ``out_dir``.

    Each truss gives ``<id>.png`` (RGB), ``<id>_info.json`` (``{"px_per_mm": ..., "seed": ...}``)
    and ``<id>.json`` (LabelMe: tomato circles, junction and end points, peduncle and pedicel
    linestrips), with ``<id>`` = :func:`sample_id` of the seed. ``out_dir`` is created if needed.

    Returns:
        The written image paths, in seed order.

    Raises:
        InputError: ``n < 1``, ``out_dir`` is a file, or (without ``force``) a target file exists.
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
    out.mkdir(parents=True, exist_ok=True)
    iterator = seeds
    if progress:
        from tqdm import tqdm

        iterator = tqdm(seeds, desc="synth", unit="img")
    written = []
    for s in iterator:
        truss = generate_truss(s, width=width, height=height)
        sid = sample_id(s)
        png = out / f"{sid}.png"
        if not cv2.imwrite(str(png), cv2.cvtColor(truss.image, cv2.COLOR_RGB2BGR)):
            raise InputError(f"{png}: cannot write")
        (out / f"{sid}_info.json").write_text(json.dumps({"px_per_mm": truss.px_per_mm, "seed": s}))
        (out / f"{sid}.json").write_text(json.dumps(truss.labelme(f"{sid}.png"), indent=1))
        written.append(png)
    return written
