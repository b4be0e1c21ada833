"""Detection quality of ``vinejax.vision.detect`` on synthetic trusses.

    python benchmarks/eval_vision_synth.py [--seeds 0:120] [--quick] [--verbose] [--set NAME=VALUE]
    python benchmarks/eval_vision_synth.py --varied [--per-kind 40] [--empty 50] [--quick] [--verbose]

Default mode: ``vinejax.synth.generate_truss(seed)`` (one truss on the lab belt) for each seed,
``detect``, and the paper's table (tomato / junction TP, FP, FN, TPR, FDR; centre, radius,
centre-of-mass and junction errors in mm) through ``vinejax.evaluate.metrics`` (one-to-one
optimal matching, 15 mm for tomatoes, 10 mm for junctions). The parameters were tuned on seeds
10000 and up; the default seeds 0–119 were not used for tuning.

``--varied``: the varied set. Per background kind ``--per-kind`` scenes (lights cycling through
all kinds, red-to-orange fruit, green-to-olive stems; single trusses, tight clusters, border
crops, 2–3 trusses apart, touching pairs; 1280×720 and phone sizes), plus ``--empty`` empty
images per kind, plus the lab-belt set of the default mode (``--seeds``) in the same run. Tomato
and junction counts are image-level (every detected truss against every true one); the centre
of mass is per truss, after matching true to detected trusses by shared tomatoes. When the
features carry ``trusses`` (a list of per-truss feature sets), those are the detected trusses;
otherwise the one top-level truss is. The seeds of this set (from 500000) are not for tuning.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np

PAPER = {"tomato": "99.7 / 0 %", "centre": "3.58 ± 2.63", "radius": "2.43 ± 2.21",
         "com": "5.02 ± 3.26", "junction": "86 / 34 %", "junction_err": "2.09 ± 1.78"}

#: First seed of the varied set (each kind gets its own block of seeds).
VARIED_SEED0 = 500_000
#: Scene arrangements of the varied set, cycled per kind: (name, generate_scene keywords).
ARRANGEMENTS = (
    ("single", {}), ("single", {}), ("tight", {"tight": True}), ("border", {"border": True}),
    ("several", {"n_trusses": 2}), ("touching", {"n_trusses": 2, "touching": True}),
    ("single", {}), ("tight", {"tight": True}), ("border", {"border": True, "tight": True}),
    ("several", {"n_trusses": 3}),
)
#: Image sizes, cycled with a period prime to ARRANGEMENTS' so every arrangement meets each size.
SIZES = ((1280, 720),) * 5 + ((1536, 2048),) + ((1280, 720),) * 5 + ((2048, 1536),) \
    + ((1280, 720),) * 6 + ((4032, 3024),)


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


# ---------------------------------------------------------------- the varied set

def detected_trusses(pred) -> list:
    """The per-truss feature sets of a prediction: ``trusses`` when the detector gives them (an
    attribute, or the features JSON key kept in ``extra``; entries TrussFeatures or dicts),
    else the top-level truss when it has tomatoes."""
    from vinejax.features import TrussFeatures

    items = getattr(pred, "trusses", None)
    if items is None:
        items = pred.extra.get("trusses") if isinstance(getattr(pred, "extra", None), dict) else None
    if items is None:
        return [pred] if len(pred.radii) else []
    out = []
    for t in items:
        if isinstance(t, dict):
            d = dict(t)
            d.setdefault("px_per_mm", pred.px_per_mm)
            t = TrussFeatures.from_json(d)
        if len(t.radii):
            out.append(t)
    return out


def merged(trusses: list, ppm: float):
    """One feature set holding every truss's tomatoes and junctions."""
    from vinejax.features import TrussFeatures

    if not trusses:
        return TrussFeatures(px_per_mm=ppm)
    return TrussFeatures(
        px_per_mm=ppm,
        centers=np.concatenate([np.asarray(t.centers, float).reshape(-1, 2) for t in trusses]),
        radii=np.concatenate([np.asarray(t.radii, float).reshape(-1) for t in trusses]),
        junctions=np.concatenate([np.asarray(t.junctions, float).reshape(-1, 2) for t in trusses]))


def match_trusses(pred: list, truth: list, ppm: float, threshold_mm: float) -> list[tuple[int, int]]:
    """Pairs (pred k, truth i) maximising shared tomatoes (matched within ``threshold_mm``)."""
    from scipy.optimize import linear_sum_assignment

    from vinejax.evaluate.metrics import match_points

    if not pred or not truth:
        return []
    shared = np.array([[match_points(np.asarray(p.centers, float).reshape(-1, 2) / ppm,
                                     np.asarray(t.centers, float).reshape(-1, 2) / ppm, threshold_mm).tp
                        for t in truth] for p in pred])
    rows, cols = linear_sum_assignment(-shared)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if shared[r, c] > 0]


@dataclass
class Group:
    """Results of one row of the varied tables (a background kind, or an arrangement)."""

    pairs: list = field(default_factory=list)          # (id, merged prediction, merged truth)
    com_mm: list = field(default_factory=list)          # per matched truss
    trusses_true: int = 0
    trusses_found: int = 0                              # true trusses matched by a detected one
    trusses_pred: int = 0
    cut_true: int = 0
    cut_found: int = 0
    ms: list = field(default_factory=list)
    status: dict = field(default_factory=dict)


def _add(group: Group, image_id: str, scene, pred, ms: float, threshold_mm: float) -> None:
    from vinejax.evaluate.metrics import match_points

    ppm = scene.px_per_mm
    found = detected_trusses(pred)
    group.pairs.append((image_id, merged(found, ppm), scene.truth))
    group.ms.append(ms)
    group.status[pred.status] = group.status.get(pred.status, 0) + 1
    group.trusses_true += len(scene.trusses)
    group.trusses_pred += len(found)
    for k, i in match_trusses(found, scene.trusses, ppm, threshold_mm):
        group.trusses_found += 1
        group.com_mm.append(float(np.linalg.norm(found[k].com - scene.trusses[i].com) / ppm))
    cut = [t.centers[c] for t, c in zip(scene.trusses, scene.truncated) if np.any(c)]
    if cut:
        cut = np.concatenate(cut)
        m = match_points(merged(found, ppm).centers / ppm, cut / ppm, threshold_mm)
        group.cut_true += len(cut)
        group.cut_found += m.tp


def varied_rows(groups: dict[str, Group]) -> str:
    from vinejax.evaluate.metrics import summarize

    head = (f"{'':14}{'imgs':>5}{'tomato TP/FP/FN':>18}{'TPR':>7}{'FDR':>7}{'CoM mm':>13}"
            f"{'jct TPR':>8}{'FDR':>7}{'trusses':>10}{'cut':>8}{'ms':>7}  status")
    lines = [head]
    for name, g in groups.items():
        if not g.pairs:
            continue
        s = summarize(g.pairs)
        tt, tf, tn = s.counts("tomatoes")

        def pct(v: float) -> str:
            return "  -" if np.isnan(v) else f"{100 * v:.1f}"

        com = f"{np.mean(g.com_mm):.2f}±{np.std(g.com_mm):.2f}" if g.com_mm else "-"
        cut = f"{g.cut_found}/{g.cut_true}" if g.cut_true else "-"
        lines.append(f"{name:14}{len(g.pairs):5d}{f'{tt}/{tf}/{tn}':>18}{pct(s.tpr('tomatoes')):>7}"
                     f"{pct(s.fdr('tomatoes')):>7}{com:>13}{pct(s.tpr('junctions')):>8}"
                     f"{pct(s.fdr('junctions')):>7}{f'{g.trusses_found}/{g.trusses_true}':>10}{cut:>8}"
                     f"{np.median(g.ms):7.0f}  {g.status}")
    return "\n".join(lines)


def safe_detect(image, px_per_mm: float, name: str, overrides: dict):
    """``detect``, with an image it refuses (:class:`ImageError`, e.g. a near-neutral sheet of
    paper taken for greyscale) as a ``bad_image`` result, so that one image costs one row."""
    from vinejax.errors import ImageError
    from vinejax.features import TrussFeatures
    from vinejax.vision import detect

    try:
        return detect(image, px_per_mm, image_name=name, params=overrides)
    except ImageError as e:
        return TrussFeatures(px_per_mm=px_per_mm, status="bad_image", image=name, extra={"reason": str(e)})


def run_varied(args, overrides: dict, lab_summary, lab_ms) -> None:
    from vinejax.evaluate.metrics import TOMATO_THRESHOLD_MM
    from vinejax.synth import BACKGROUNDS, LIGHTS, generate_scene

    per_kind = 10 if args.quick else args.per_kind
    n_empty = 10 if args.quick else args.empty
    kinds = [k for k in BACKGROUNDS if not args.backgrounds or k in args.backgrounds.split(",")]
    by_kind: dict[str, Group] = {"lab belt": Group()}
    by_kind.update({k: Group() for k in kinds})
    by_arr: dict[str, Group] = {name: Group() for name in dict(ARRANGEMENTS)}
    by_light: dict[str, Group] = {name: Group() for name in LIGHTS}
    total = Group()
    t_start = time.perf_counter()
    for kk, kind in enumerate(BACKGROUNDS):
        if kind not in kinds:
            continue
        for i in range(per_kind):
            seed = VARIED_SEED0 + 10_000 * kk + i
            arr_name, arr = ARRANGEMENTS[i % len(ARRANGEMENTS)]
            w, h = SIZES[(i + 3 * kk) % len(SIZES)]
            light = LIGHTS[(i + kk) % len(LIGHTS)]
            scene = generate_scene(seed, width=w, height=h, background=kind, light=light,
                                   palette="varied", **arr)
            t0 = time.perf_counter()
            pred = safe_detect(scene.image, scene.px_per_mm, f"{kind}{i}", overrides)
            ms = 1e3 * (time.perf_counter() - t0)
            for g in (by_kind[kind], by_arr[arr_name], by_light[light], total):
                _add(g, f"{kind}-{i}", scene, pred, ms, TOMATO_THRESHOLD_MM)
            if args.verbose:
                from vinejax.evaluate.metrics import evaluate_image

                e = evaluate_image(merged(detected_trusses(pred), scene.px_per_mm), scene.truth)
                print(f"{kind:12s} {i:3d} seed {seed} {arr_name:9s} {light:7s} {w}x{h} {pred.status:15s} "
                      f"tomatoes {e.tomatoes.tp}/{e.tomatoes.fp}/{e.tomatoes.fn} junctions "
                      f"{e.junctions.tp}/{e.junctions.fp}/{e.junctions.fn} {ms:.0f} ms", flush=True)
    by_kind["lab belt"].pairs = [(i, p, t) for i, p, t in lab_summary]
    by_kind["lab belt"].ms = lab_ms
    n_varied = len(total.pairs)
    print(f"\nvaried set: {n_varied} scenes ({per_kind} per background; lights {', '.join(LIGHTS)}; "
          f"palette varied; arrangements {', '.join(dict(ARRANGEMENTS))}; sizes 1280x720, 1536x2048, "
          f"2048x1536, 4032x3024), scale given; {time.perf_counter() - t_start:.0f} s")
    print("targets: tomato TPR >= 99 %, FDR <= 1 %; CoM <= 3 mm; junction TPR >= 90 %, FDR <= 15 %")
    print("trusses: true trusses matched by a detected truss / true trusses; cut: border-cut tomatoes "
          "found / true\n")
    lab = by_kind.pop("lab belt")
    lab_row = Group(pairs=lab.pairs, ms=lab.ms)
    for _, p, t in lab.pairs:
        lab_row.status[p.status] = lab_row.status.get(p.status, 0) + 1
        lab_row.trusses_true += 1
        if len(p.radii):
            lab_row.trusses_pred += 1
            if p.com is not None and match_trusses([p], [t], t.px_per_mm, TOMATO_THRESHOLD_MM):
                lab_row.trusses_found += 1
                lab_row.com_mm.append(float(np.linalg.norm(p.com - t.com) / t.px_per_mm))
    print("per background kind (lab belt: the default-mode set of this run, lab palette, even light)")
    print(varied_rows({"lab belt": lab_row, **by_kind, "all varied": total}))
    print("\nper arrangement (all backgrounds)")
    print(varied_rows(by_arr))
    print("\nper light (all backgrounds)")
    print(varied_rows(by_light))

    # Empty images: every detected truss is a false one.
    print(f"\nempty images ({n_empty} per background kind; lights cycling): false trusses should be 0, "
          "status no_truss")
    print(f"{'':14}{'imgs':>5}{'false trusses':>15}{'false tomatoes':>16}{'no_truss':>10}  status")
    for kk, kind in enumerate(BACKGROUNDS):
        if kind not in kinds:
            continue
        false_t = false_tom = ok = 0
        status: dict[str, int] = {}
        for i in range(n_empty):
            seed = VARIED_SEED0 + 5_000 + 10_000 * kk + i
            w, h = (1536, 2048) if i % 10 == 9 else (1280, 720)
            scene = generate_scene(seed, width=w, height=h, background=kind, light=LIGHTS[i % len(LIGHTS)],
                                   n_trusses=0)
            pred = safe_detect(scene.image, scene.px_per_mm, f"empty-{kind}{i}", overrides)
            found = detected_trusses(pred)
            false_t += len(found)
            false_tom += sum(len(t.radii) for t in found)
            ok += pred.status == "no_truss"
            status[pred.status] = status.get(pred.status, 0) + 1
        print(f"{kind:14}{n_empty:5d}{false_t:15d}{false_tom:16d}{f'{ok}/{n_empty}':>10}  {status}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:120", help="lab-belt seed range a:b (default 0:120, held out)")
    ap.add_argument("--quick", action="store_true", help="first 20 lab seeds only (varied: 10 per kind)")
    ap.add_argument("--verbose", action="store_true", help="one line per image")
    ap.add_argument("--varied", action="store_true", help="also the varied set and the empty images")
    ap.add_argument("--per-kind", type=int, default=40, help="varied scenes per background kind (default 40)")
    ap.add_argument("--empty", type=int, default=50, help="empty images per background kind (default 50)")
    ap.add_argument("--backgrounds", default="", metavar="A,B",
                    help="varied set: only these background kinds (default all; for debugging)")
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
    print(f"detect() on {len(seeds)} synthetic 1280×720 trusses on the lab belt (seeds {seeds[0]}–{seeds[-1]}; "
          f"matching 15 mm tomatoes, 10 mm junctions)")
    print(table(summarize(pairs), ms))
    if args.varied:
        run_varied(args, overrides, pairs, ms)
    return 0


if __name__ == "__main__":
    sys.exit(main())
