"""Detection on the real photos against their labels, the colour method beside the hue k-means
baseline in the same run.

    python benchmarks/eval_vision_real.py [--no-grasp] [--set NAME=VALUE]

Reads ``003.png``, ``image_271_2.png`` and ``blue_0.png`` from ``$VINEJAX_SHARED/data/real`` or
``../shared/data/real`` (skips when absent) and their LabelMe labels (``003.json`` beside the photo,
the others from ``tests/data/labels/``). The colour method runs as a user would: with the given
scale for 003.png (its ``003_info.json``) and with no scale for the two others (estimated from the
tomatoes). The baseline cannot estimate a scale, so it gets the labels' estimates. Per photo:
trusses found, tomato TP / FP / FN (one-to-one within 15 mm), centre of mass error (single
trusses), junction TP / FP / FN (10 mm), and, for every detected truss, whether its planned grasp
lies on its own labelled peduncle (within 8 mm of it and nearer to it than to any other truss's).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LABELS = REPO / "tests" / "data" / "labels"


def read_groups(label: Path) -> dict[int, dict]:
    """``{group: {"centers" (N, 2), "radii" (N,), "junctions" (J, 2), "peduncle" (K, 2)}}`` px."""
    d = json.loads(label.read_text())
    out: dict[int, dict] = {}
    for s in d["shapes"]:
        g = out.setdefault(int(s.get("group_id") or 0),
                           {"centers": [], "radii": [], "junctions": [], "peduncle": np.zeros((0, 2))})
        pts = np.asarray(s["points"], float)
        if s["label"] == "tomato":
            g["centers"].append(pts[0])
            g["radii"].append(float(np.linalg.norm(pts[1] - pts[0])))
        elif s["label"] == "junction":
            g["junctions"].append(pts[0])
        elif s["label"] == "peduncle":
            g["peduncle"] = pts
    for g in out.values():
        for k in ("centers", "junctions"):
            g[k] = np.asarray(g[k], float).reshape(-1, 2)
        g["radii"] = np.asarray(g["radii"], float)
    return out


def polyline_distance(p: np.ndarray, line: np.ndarray) -> float:
    """Distance (px) from point ``p`` (2,) to polyline ``line`` (K, 2)."""
    if len(line) < 2:
        return float("inf")
    a, ab = line[:-1], np.diff(line, axis=0)
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())


def score(f, groups: dict[int, dict], ppm_label: float, plan=None) -> dict:
    """Figures of one detection ``f`` (TrussFeatures) against labelled ``groups``."""
    from vinejax.evaluate.metrics import match_points
    from vinejax.features import choose_planned

    trusses = f.trusses or [f]
    if plan is not None:
        if f.trusses:
            f = choose_planned(f, plan)
            trusses = f.trusses
        elif f.status == "ok":
            f.grasp = plan(f)
    pc = np.vstack([t.centers for t in trusses] + [np.zeros((0, 2))])
    tc = np.vstack([g["centers"] for g in groups.values()])
    tg = np.concatenate([[k] * len(g["centers"]) for k, g in groups.items()])
    m = match_points(pc / ppm_label, tc / ppm_label, 15.0)
    pj = np.vstack([t.junctions for t in trusses] + [np.zeros((0, 2))])
    tj = np.vstack([g["junctions"] for g in groups.values()])
    mj = match_points(pj / ppm_label, tj / ppm_label, 10.0)
    out = {"trusses": len([t for t in trusses if len(t.radii)]), "status": f.status,
           "tomatoes": (m.tp, m.fp, m.fn), "junctions": (mj.tp, mj.fp, mj.fn),
           "centre_mm": float(np.mean(m.distance)) if m.tp else float("nan")}
    if len(groups) == 1 and f.com is not None:
        g = next(iter(groups.values()))
        w = g["radii"] ** 3
        com = (w[:, None] * g["centers"]).sum(0) / w.sum()
        out["com_mm"] = float(np.linalg.norm(f.com - com) / ppm_label)
    if plan is not None and all(len(g["peduncle"]) >= 2 for g in groups.values()):
        # Which labelled truss each detected truss is (most of its matched tomatoes), and
        # whether its grasp lies on that truss's own peduncle.
        offset, own = 0, []
        for t in trusses:
            idx = np.arange(offset, offset + len(t.radii))
            offset += len(t.radii)
            sel = np.isin(m.pred_index, idx)
            if not sel.any() or t.grasp is None or not t.grasp.found:
                own.append(None)
                continue
            k = int(np.bincount(tg[m.truth_index[sel]].astype(int)).argmax())
            d = {g: polyline_distance(np.asarray(t.grasp.xy), groups[g]["peduncle"]) / ppm_label for g in groups}
            own.append(bool(d[k] <= 8.0 and d[k] == min(d.values())))
        out["grasp_on_own_peduncle"] = own
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-grasp", action="store_true", help="skip the grasp planning (JAX)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a VisionParams field (both methods)")
    args = ap.parse_args(argv)
    from eval_vision_synth import parse_overrides  # this folder is on sys.path when run as a script

    overrides = parse_overrides(args.set)
    from vinejax.paths import shared_real_data_dir
    from vinejax.vision import detect, load_image

    real = shared_real_data_dir()
    if real is None:
        print("no ../shared/data/real: nothing to evaluate")
        return 0
    plan = None
    if not args.no_grasp:
        from vinejax.geometry import plan_grasp as plan
    photos = [("003.png", real / "003.json", json.loads((real / "003_info.json").read_text())["px_per_mm"], True),
              ("image_271_2.png", LABELS / "image_271_2.json", None, False),
              ("blue_0.png", LABELS / "blue_0.json", None, False)]
    for name, label, ppm, given in photos:
        info = label.with_name(label.stem + "_info.json")
        ppm_label = ppm if ppm else json.loads(info.read_text())["px_per_mm"]
        groups = read_groups(label)
        img = load_image(real / name)
        for method, scale in (("colour", ppm if given else None), ("hue_kmeans", ppm_label)):
            t0 = time.perf_counter()
            f = detect(img, scale, params={**overrides, "segmentation": method})
            ms = 1e3 * (time.perf_counter() - t0)
            s = score(f, groups, ppm_label, plan)
            tp, fp, fn = s["tomatoes"]
            jt, jf, jn = s["junctions"]
            line = (f"{name:<16}{method:<11} scale {f.px_per_mm:5.2f} ({f.extra.get('scale_source', 'given')})"
                    f"  trusses {s['trusses']}/{len(groups)}  tomatoes {tp}/{fp}/{fn}"
                    f"  junctions {jt}/{jf}/{jn}")
            if "com_mm" in s:
                line += f"  CoM {s['com_mm']:.1f} mm"
            if "grasp_on_own_peduncle" in s:
                own = s["grasp_on_own_peduncle"]
                line += f"  grasp on own peduncle {sum(bool(o) for o in own)}/{len(own)}"
            print(line + f"  {ms:.0f} ms", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
