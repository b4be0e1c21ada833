"""``vinejax synth``: write a folder of synthetic truss images with LabelMe ground truth."""

from __future__ import annotations

import argparse
import time

from vinejax.synth.dataset import write_dataset
from vinejax.synth.render import LIGHTS, PALETTES
from vinejax.synth.surfaces import BACKGROUNDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate synthetic truss images with ground-truth labels",
                       description="Generate N synthetic top-down truss images (seeds S..S+N-1) with "
                                   "<id>_info.json (px_per_mm) and a LabelMe label each. Without scene "
                                   "options: one truss on the lab's blue belt.")
    p.add_argument("--n", type=int, required=True, help="number of images")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--force", action="store_true", help="overwrite existing files of the same ids")
    p.add_argument("--width", type=int, default=1280, help="image width, px (default 1280)")
    p.add_argument("--height", type=int, default=720, help="image height, px (default 720)")
    p.add_argument("--background", choices=[*BACKGROUNDS, "mixed"],
                   help="surface (default belt; mixed: one per image)")
    p.add_argument("--light", choices=[*LIGHTS, "mixed"], help="lighting (default even; mixed: one per image)")
    p.add_argument("--palette", choices=PALETTES, help="lab: red fruit, green stems (default); "
                                                       "varied: red to orange, green to olive-brown")
    p.add_argument("--trusses", type=int, help="trusses per image, 0 (empty) .. 4 (default 1)")
    p.add_argument("--tight", action="store_true", help="tomatoes pressed together")
    p.add_argument("--touching", action="store_true", help="the first two trusses touch")
    p.add_argument("--border", action="store_true", help="the first truss is cut by the image border")
    p.add_argument("--px-per-mm", type=float, help="image scale (default drawn per image)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_synth)


def run_synth(args: argparse.Namespace) -> int:
    scene = {k: v for k, v in (("background", args.background), ("light", args.light),
                               ("palette", args.palette), ("n_trusses", args.trusses),
                               ("px_per_mm", args.px_per_mm)) if v is not None}
    scene.update({k: True for k in ("tight", "touching", "border") if getattr(args, k)})
    t0 = time.perf_counter()
    paths = write_dataset(args.out, args.n, args.seed, progress=not args.no_progress,
                          force=args.force, width=args.width, height=args.height, **scene)
    dt = time.perf_counter() - t0
    print(f"wrote {len(paths)} images (+ _info.json, LabelMe .json) to {args.out} "
          f"in {dt:.1f} s ({1000 * dt / len(paths):.0f} ms/image)")
    return 0
