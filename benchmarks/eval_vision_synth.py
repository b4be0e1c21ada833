"""Detection quality of ``vinejax.vision.detect`` on held-out synthetic trusses.

    python benchmarks/eval_vision_synth.py [--seeds 0:120] [--quick] [--verbose] [--set NAME=VALUE]

Generates ``vinejax.synth.generate_truss(seed)`` for each seed, runs ``detect`` and prints the
paper's table (tomato / junction TP, FP, FN, TPR, FDR; centre, radius, centre-of-mass and junction
errors in mm) through ``vinejax.evaluate.metrics`` (one-to-one optimal matching, 15 mm for
tomatoes, 10 mm for junctions). The parameters were tuned on seeds 10000 and up; the default
seeds 0–119 were not used for tuning.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

PAPER = {"tomato": "99.7 / 0 %", "centre": "3.58 ± 2.63", "radius": "2.43 ± 2.21",
         "com": "5.02 ± 3.26", "junction": "86 / 34 %", "junction_err": "2.09 ± 1.78"}


def table(summary, ms: list[float]) -> str:
    """The paper-style table of a :class:`vinejax.evaluate.metrics.Summary`."""
    err = summary.errors()

    def mstd(v: np.ndarray) -> str:
        return f"{np.mean(v):.2f} ± {np.std(v):.2f}" if len(v) else "n/a"

    tt, tf, tn = summary.counts("tomatoes")
    jt, jf, jn = summary.counts("junctions")
    status: dict[str, int] = {}
    for e in summary.images:
        status[e.status] = status.get(e.status, 0) + 1
    rows = [
        ("metric", "vinejax", "paper", "target"),
        ("tomato TP / FP / FN", f"{tt} / {tf} / {tn}", "", ""),
        ("tomato TPR / FDR", f"{100 * summary.tpr('tomatoes'):.1f} / {100 * summary.fdr('tomatoes'):.1f} %",
         PAPER["tomato"], "≥99 / ≤1 %"),
        ("tomato centre error mm", mstd(err["center"]), PAPER["centre"], ""),
        ("tomato radius error mm", mstd(err["radius"]), PAPER["radius"], ""),
        ("centre of mass error mm", mstd(err["com"]), PAPER["com"], "≤3"),
        ("junction TP / FP / FN", f"{jt} / {jf} / {jn}", "", ""),
        ("junction TPR / FDR", f"{100 * summary.tpr('junctions'):.1f} / {100 * summary.fdr('junctions'):.1f} %",
         PAPER["junction"], "≥90 / ≤15 %"),
        ("junction error mm", mstd(err["junction"]), PAPER["junction_err"], ""),
        ("detect ms / image (median)", f"{np.median(ms):.1f}" if ms else "n/a", "1880", "≤150"),
        ("status counts", str(status), "", ""),
    ]
    return "\n".join(f"{a:<28}{b:>22}{c:>14}{d:>14}" for a, b, c, d in rows)


def parse_seeds(text: str) -> list[int]:
    a, _, b = text.partition(":")
    return list(range(int(a), int(b))) if b else [int(a)]


def parse_overrides(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        name, _, value = item.partition("=")
        for conv in (int, float):
            try:
                out[name] = conv(value)
                break
            except ValueError:
                continue
        else:
            out[name] = value
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:120", help="seed range a:b (default 0:120, held out)")
    ap.add_argument("--quick", action="store_true", help="first 20 seeds only")
    ap.add_argument("--verbose", action="store_true", help="one line per image")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a VisionParams field (for tuning on other seeds)")
    args = ap.parse_args(argv)
    from vinejax.evaluate.metrics import evaluate_image, summarize
    from vinejax.synth import generate_truss
    from vinejax.vision import detect

    overrides = parse_overrides(args.set)
    seeds = parse_seeds(args.seeds)[: 20 if args.quick else None]
    pairs, ms = [], []
    for s in seeds:
        truss = generate_truss(s)
        t0 = time.perf_counter()
        pred = detect(truss.image, truss.px_per_mm, image_name=f"seed{s}", params=overrides)
        ms.append(1e3 * (time.perf_counter() - t0))
        pairs.append((f"seed{s}", pred, truss.truth))
        if args.verbose:
            e = evaluate_image(pred, truss.truth, f"seed{s}")
            print(f"seed {s}: {pred.status} tomatoes {e.tomatoes.tp}/{e.tomatoes.fp}/{e.tomatoes.fn} "
                  f"junctions {e.junctions.tp}/{e.junctions.fp}/{e.junctions.fn}", flush=True)
    print(f"detect() on {len(seeds)} synthetic 1280×720 trusses (seeds {seeds[0]}–{seeds[-1]}; "
          f"matching 15 mm tomatoes, 10 mm junctions)")
    print(table(summarize(pairs), ms))
    return 0


if __name__ == "__main__":
    sys.exit(main())
