"""``vinejax evaluate``: the paper's detection tables for a folder of predictions."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vinejax.errors import InputError
from vinejax.evaluate.folders import evaluate_folders
from vinejax.evaluate.metrics import JUNCTION_THRESHOLD_MM, TOMATO_THRESHOLD_MM
from vinejax.evaluate.report import format_table, save_boxplot, summary_json

#: Files written into ``--out``.
OUTPUT_FILES = ("evaluation.json", "report.txt", "errors_boxplot.png")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate", help="compare detections with labels (TP/FP/FN, TPR, FDR, errors in mm)",
        description="Match predictions (features JSON <id>.json) to labels (LabelMe <id>.json with "
                    "<id>_info.json) one-to-one and print the paper's tables.")
    p.add_argument("--pred", required=True, help="folder of predicted features JSON files")
    p.add_argument("--truth", required=True, help="folder of LabelMe labels and <id>_info.json")
    p.add_argument("--out", help=f"folder for {', '.join(OUTPUT_FILES)}")
    p.add_argument("--force", action="store_true", help="overwrite existing files in --out")
    p.add_argument("--tomato-mm", type=float, default=TOMATO_THRESHOLD_MM,
                   help=f"tomato matching threshold, mm (default {TOMATO_THRESHOLD_MM:g})")
    p.add_argument("--junction-mm", type=float, default=JUNCTION_THRESHOLD_MM,
                   help=f"junction matching threshold, mm (default {JUNCTION_THRESHOLD_MM:g})")
    p.set_defaults(func=run_evaluate)


def run_evaluate(args: argparse.Namespace) -> int:
    for name in ("tomato_mm", "junction_mm"):
        v = getattr(args, name)
        if not v > 0:
            raise InputError(f"--{name.replace('_', '-')} must be positive, got {v}")
    out = None
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise InputError(f"{out}: exists and is not a folder")
        if not args.force:
            for name in OUTPUT_FILES:
                if (out / name).exists():
                    raise InputError(f"{out / name} exists; use another --out folder or --force")
    summary = evaluate_folders(args.pred, args.truth, tomato_threshold_mm=args.tomato_mm,
                               junction_threshold_mm=args.junction_mm)
    table = format_table(summary)
    print(table)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "evaluation.json").write_text(json.dumps(summary_json(summary), indent=1))
        (out / "report.txt").write_text(table + "\n")
        save_boxplot(summary, out / "errors_boxplot.png")
        print(f"wrote {', '.join(OUTPUT_FILES)} to {out}")
    return 0
