"""Detection quality of ``vinejax.vision.detect`` on held-out synthetic trusses.

    python benchmarks/eval_vision_synth.py [--seeds 0:120] [--quick]

Generates ``vinejax.synth.generate_truss(seed)`` for each seed, runs ``detect`` and prints the
paper's table (tomato / junction TP, FP, FN, TPR, FDR; centre, radius, centre-of-mass and junction
errors in mm) with one-to-one matching (optimal assignment, 15 mm tomatoes, 10 mm junctions).
The parameters were tuned on seeds 10000 and up; the default seeds 0–119 were not looked at.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

TOMATO_MM = 15.0
JUNCTION_MM = 10.0


def match(truth: np.ndarray, pred: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching: the most pairs within ``max_dist``, and among those the smallest
    total distance (pairs beyond ``max_dist`` cost more than any set of close ones). Returns
    index arrays ``(i_truth, i_pred)``."""
    truth, pred = np.reshape(truth, (-1, 2)), np.reshape(pred, (-1, 2))
    if len(truth) == 0 or len(pred) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    d = np.linalg.norm(truth[:, None] - pred[None], axis=2)
    big = 1e3 * max_dist * (1 + min(len(truth), len(pred)))
    r, c = linear_sum_assignment(np.where(d <= max_dist, d, big))
    ok = d[r, c] <= max_dist
    return r[ok], c[ok]


class Tally:
    """Accumulates the paper's metrics over images (distances in mm)."""

    def __init__(self) -> None:
        self.c = {"t_tp": 0, "t_fp": 0, "t_fn": 0, "j_tp": 0, "j_fp": 0, "j_fn": 0}
        self.centre, self.radius, self.com, self.junction = [], [], [], []
        self.status: dict[str, int] = {}
        self.ms: list[float] = []

    def add(self, truth, pred) -> None:
        ppm = truth.px_per_mm
        self.status[pred.status] = self.status.get(pred.status, 0) + 1
        r, c = match(truth.centers, pred.centers, TOMATO_MM * ppm)
        self.c["t_tp"] += len(r)
        self.c["t_fp"] += len(pred.centers) - len(c)
        self.c["t_fn"] += len(truth.centers) - len(r)
        self.centre += list(np.linalg.norm(truth.centers[r] - pred.centers[c], axis=1) / ppm)
        self.radius += list(np.abs(truth.radii[r] - pred.radii[c]) / ppm)
        if pred.com is not None:
            self.com.append(float(np.linalg.norm(truth.com - pred.com) / ppm))
        r, c = match(truth.junctions, pred.junctions, JUNCTION_MM * ppm)
        self.c["j_tp"] += len(r)
        self.c["j_fp"] += len(pred.junctions) - len(c)
        self.c["j_fn"] += len(truth.junctions) - len(r)
        self.junction += list(np.linalg.norm(truth.junctions[r] - pred.junctions[c], axis=1) / ppm)

    def rates(self) -> dict[str, float]:
        c = self.c
        return {
            "tomato_tpr": c["t_tp"] / max(1, c["t_tp"] + c["t_fn"]),
            "tomato_fdr": c["t_fp"] / max(1, c["t_tp"] + c["t_fp"]),
            "junction_tpr": c["j_tp"] / max(1, c["j_tp"] + c["j_fn"]),
            "junction_fdr": c["j_fp"] / max(1, c["j_tp"] + c["j_fp"]),
            "com_mm": float(np.mean(self.com)) if self.com else float("nan"),
        }

    def table(self) -> str:
        c, r = self.c, self.rates()
        ms = lambda v: f"{np.mean(v):.2f} ± {np.std(v):.2f}" if len(v) else "n/a"  # noqa: E731
        lines = [
            f"{'metric':<28}{'vinejax':>22}{'paper':>18}{'target':>10}",
            f"{'tomato TP / FP / FN':<28}{c['t_tp']:>10} / {c['t_fp']} / {c['t_fn']:<6}",
            f"{'tomato TPR / FDR':<28}{100 * r['tomato_tpr']:>13.1f} % / {100 * r['tomato_fdr']:.1f} %"
            f"{'99.7 / 0 %':>18}{'≥99/≤1':>10}",
            f"{'tomato centre error mm':<28}{ms(self.centre):>22}{'3.58 ± 2.63':>18}",
            f"{'tomato radius error mm':<28}{ms(self.radius):>22}{'2.43 ± 2.21':>18}",
            f"{'centre of mass error mm':<28}{ms(self.com):>22}{'5.02 ± 3.26':>18}{'≤3':>10}",
            f"{'junction TP / FP / FN':<28}{c['j_tp']:>10} / {c['j_fp']} / {c['j_fn']:<6}",
            f"{'junction TPR / FDR':<28}{100 * r['junction_tpr']:>13.1f} % / {100 * r['junction_fdr']:.1f} %"
            f"{'86 / 34 %':>18}{'≥90/≤15':>10}",
            f"{'junction error mm':<28}{ms(self.junction):>22}{'2.09 ± 1.78':>18}",
            f"{'status counts':<28}{str(self.status):>22}",
        ]
        if self.ms:
            lines.append(f"{'detect ms / image (median)':<28}{np.median(self.ms):>22.1f}{'1880':>18}")
        return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    a, _, b = text.partition(":")
    return list(range(int(a), int(b))) if b else [int(a)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:120", help="seed range a:b (default 0:120, held out)")
    ap.add_argument("--quick", action="store_true", help="first 20 seeds only")
    ap.add_argument("--verbose", action="store_true", help="one line per image")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a VisionParams field (tuning on other seeds)")
    args = ap.parse_args(argv)
    from vinejax.synth import generate_truss
    from vinejax.vision import detect

    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        try:
            overrides[name] = int(value)
        except ValueError:
            try:
                overrides[name] = float(value)
            except ValueError:
                overrides[name] = value
    seeds = parse_seeds(args.seeds)[: 20 if args.quick else None]
    tally = Tally()
    for s in seeds:
        truss = generate_truss(s)
        t0 = time.perf_counter()
        pred = detect(truss.image, truss.px_per_mm, image_name=f"seed{s}", params=overrides)
        tally.ms.append(1e3 * (time.perf_counter() - t0))
        before = dict(tally.c)
        tally.add(truss.truth, pred)
        if args.verbose:
            d = {k: tally.c[k] - before[k] for k in tally.c}
            print(f"seed {s}: {pred.status} tomatoes {d['t_tp']}/{d['t_fp']}/{d['t_fn']} "
                  f"junctions {d['j_tp']}/{d['j_fp']}/{d['j_fn']}", flush=True)
    print(f"detect() on {len(seeds)} synthetic 1280×720 trusses (seeds {seeds[0]}–{seeds[-1]})")
    print(tally.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
