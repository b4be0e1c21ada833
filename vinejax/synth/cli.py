"""``vinejax synth``: write a folder of synthetic truss images with LabelMe ground truth."""

from __future__ import annotations

import argparse
import time

from vinejax.synth.dataset import write_dataset


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="generate synthetic truss images with ground-truth labels",
                       description="Generate N synthetic top-down truss images (seeds S..S+N-1) with "
                                   "<id>_info.json (px_per_mm) and a LabelMe label each.")
    p.add_argument("--n", type=int, required=True, help="number of images")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--force", action="store_true", help="overwrite existing files of the same ids")
    p.add_argument("--width", type=int, default=1280, help="image width, px (default 1280)")
    p.add_argument("--height", type=int, default=720, help="image height, px (default 720)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_synth)


def run_synth(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    paths = write_dataset(args.out, args.n, args.seed, progress=not args.no_progress,
                          force=args.force, width=args.width, height=args.height)
    dt = time.perf_counter() - t0
    print(f"wrote {len(paths)} images (+ _info.json, LabelMe .json) to {args.out} "
          f"in {dt:.1f} s ({1000 * dt / len(paths):.0f} ms/image)")
    return 0
