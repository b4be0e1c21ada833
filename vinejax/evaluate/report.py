"""Present a :class:`~vinejax.evaluate.metrics.Summary`: the paper-style table, JSON, a box plot."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.evaluate.metrics import Summary

#: Error names of :meth:`Summary.errors` with the row titles used in the table and the plot.
ERROR_TITLES = {"center": "tomato centre", "radius": "tomato radius", "com": "centre of mass",
                "junction": "junction"}


#: The paper's published results on its 84 labelled lab images (de Haan et al., Sec. Results),
#: printed beside ours for reference: (TPR, FDR) and (mean, std) in mm.
PAPER: dict[str, tuple[float, float]] = {
    "tomatoes": (0.997, 0.0), "junctions": (0.86, 0.34),
    "center": (3.58, 2.63), "radius": (2.43, 2.21), "com": (5.02, 3.26), "junction": (2.09, 1.78),
}
#: The paper's share of images with a grasp.
PAPER_GRASP_FOUND = 0.96


def _pct(v: float) -> str:
    return "    -" if math.isnan(v) else f"{100 * v:5.1f} %"


def _stats(e: np.ndarray) -> dict[str, float | int | None]:
    if len(e) == 0:
        return {"n": 0, "mean": None, "std": None, "median": None, "max": None}
    return {"n": int(len(e)), "mean": float(e.mean()), "std": float(e.std()),
            "median": float(np.median(e)), "max": float(e.max())}


def format_table(s: Summary) -> str:
    """The paper's tables as text: detection counts and rates, then errors in mm (mean ± std)."""
    n = len(s.images)
    lines = [f"images: {n} labelled"
             + (f", {len(s.missing)} without prediction (counted as nothing detected)" if s.missing else "")
             + (f"; {len(s.unlabelled)} predictions without label ignored" if s.unlabelled else ""),
             f"matching: one-to-one optimal assignment of centres; thresholds: tomato "
             f"{s.tomato_threshold_mm:g} mm, junction {s.junction_threshold_mm:g} mm",
             "",
             f"{'':12s}{'TP':>7s}{'FP':>7s}{'FN':>7s}{'TPR':>10s}{'FDR':>10s}   paper TPR / FDR"]
    for what in ("tomatoes", "junctions"):
        tp, fp, fn = s.counts(what)
        ptpr, pfdr = PAPER[what]
        lines.append(f"{what:12s}{tp:7d}{fp:7d}{fn:7d}{_pct(s.tpr(what)):>10s}{_pct(s.fdr(what)):>10s}"
                     f"   {_pct(ptpr).strip()} / {_pct(pfdr).strip()}")
    lines += ["", f"{'error [mm]':18s}{'mean ± std':>16s}{'median':>9s}{'max':>8s}{'n':>7s}"
                  f"   paper mean ± std"]
    for key, e in s.errors().items():
        st = _stats(e)
        paper = f"   {PAPER[key][0]:.2f} ± {PAPER[key][1]:.2f}"
        if st["n"]:
            lines.append(f"{ERROR_TITLES[key]:18s}{st['mean']:8.2f} ± {st['std']:5.2f}"
                         f"{st['median']:9.2f}{st['max']:8.2f}{st['n']:7d}{paper}")
        else:
            lines.append(f"{ERROR_TITLES[key]:18s}{'-':>16s}{'-':>9s}{'-':>8s}{0:7d}{paper}")
    found = sum(e.grasp_found for e in s.images)
    lines += ["", f"grasp found: {found}/{n} images ({_pct(s.grasp_found_share).strip()}; "
                  f"paper {_pct(PAPER_GRASP_FOUND).strip()})",
              "(paper: 84 labelled images of its lab set-up; errors of matched features only)"]
    if s.missing:
        shown = ", ".join(s.missing[:10]) + (" ..." if len(s.missing) > 10 else "")
        lines.append(f"missing predictions: {shown}")
    return "\n".join(lines)


def summary_json(s: Summary) -> dict[str, Any]:
    """Everything of the table plus per-image results, as plain JSON types (NaN → None)."""
    def num(v: float) -> float | None:
        return None if math.isnan(v) else float(v)

    det = {}
    for what in ("tomatoes", "junctions"):
        tp, fp, fn = s.counts(what)
        det[what] = {"tp": tp, "fp": fp, "fn": fn, "tpr": num(s.tpr(what)), "fdr": num(s.fdr(what))}
    per_image = [{
        "id": e.image_id, "status": e.status, "grasp_found": e.grasp_found,
        "tomatoes": {"tp": e.tomatoes.tp, "fp": e.tomatoes.fp, "fn": e.tomatoes.fn},
        "junctions": {"tp": e.junctions.tp, "fp": e.junctions.fp, "fn": e.junctions.fn},
        "center_error_mm": [float(v) for v in e.center_error_mm],
        "radius_error_mm": [float(v) for v in e.radius_error_mm],
        "com_error_mm": e.com_error_mm,
        "junction_error_mm": [float(v) for v in e.junction_error_mm],
    } for e in s.images]
    return {
        "thresholds_mm": {"tomato": s.tomato_threshold_mm, "junction": s.junction_threshold_mm},
        "matching": "one-to-one optimal assignment (scipy linear_sum_assignment)",
        "n_images": len(s.images), "missing": s.missing, "unlabelled": s.unlabelled,
        "detection": det,
        "errors_mm": {k: _stats(v) for k, v in s.errors().items()},
        "grasp_found_share": num(s.grasp_found_share),
        "images": per_image,
    }


def save_boxplot(s: Summary, path: str | Path) -> Path:
    """Box plot of the four error kinds (mm) as a PNG at ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errs = s.errors()
    keys = list(ERROR_TITLES)
    data = [errs[k] if len(errs[k]) else np.array([np.nan]) for k in keys]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    try:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(keys) + 1),
                      [f"{ERROR_TITLES[k]}\n(n={len(errs[k])})" for k in keys])
        ax.set_ylabel("error [mm]")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{len(s.images)} images; matched within {s.tomato_threshold_mm:g} mm (tomato), "
                     f"{s.junction_threshold_mm:g} mm (junction)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        out = Path(path)
        fig.savefig(out)
    finally:
        plt.close(fig)
    return out
