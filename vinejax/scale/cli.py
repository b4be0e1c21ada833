"""``vinejax batch detect|plan|pipeline INPUT --out OUT``: a dataset on a Ray cluster."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from vinejax.errors import InputError
from vinejax.scale.cluster import DatasetRun, connect
from vinejax.scale.items import collect_items


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch", help="detect / plan / both over a dataset on a Ray cluster (resumable)",
        description="Process a folder or a list file (one path per line) of images (detect, pipeline) "
                    "or features JSON (plan) on Ray workers, one warm detector/planner each. Results "
                    "go to OUT/<name>.json, finished items to OUT/manifest.jsonl (a re-run skips "
                    "them), bad inputs to OUT/errors.txt, the summary to OUT/summary.json.")
    p.add_argument("mode", choices=("detect", "plan", "pipeline"))
    p.add_argument("input", metavar="INPUT", help="folder or list file")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="join a running cluster ('auto' or HOST:PORT); default: a local Ray on this machine")
    p.add_argument("--workers", type=int, default=None,
                   help="worker actors (default: the cluster's CPUs)")
    p.add_argument("--batch-size", type=int, default=8, help="items per task and per planner call (default 8)")
    p.add_argument("--px-per-mm", type=float, default=None, help="image scale (else <id>_info.json)")
    p.add_argument("--retry-failed", action="store_true", help="run the items that failed before again")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_batch)


def run_batch(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if args.batch_size < 1:
        raise InputError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.px_per_mm is not None and not (math.isfinite(args.px_per_mm) and args.px_per_mm > 0):
        raise InputError(f"--px-per-mm must be a positive number, got {args.px_per_mm}")
    items = collect_items(args.input, "features" if args.mode == "plan" else "image")
    connect(args.ray, args.workers)
    import ray  # connect() has checked that it is installed

    workers = args.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    run = DatasetRun(args.mode, items, args.out, workers=workers, batch_size=args.batch_size,
                     px_per_mm=args.px_per_mm, retry_failed=args.retry_failed,
                     progress=not args.no_progress)
    summary = run.run()
    print(summary.line() + f" -> {args.out}")
    return 0 if summary.failed == 0 else 1
