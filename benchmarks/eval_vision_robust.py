"""Robustness of the vision front-end: the labelled real photos and a few synthetic scenes under
real-world perturbations, each beside the unperturbed figure of the same run.

    python benchmarks/eval_vision_robust.py [--only NAME,NAME] [--no-real] [--no-synth] [--verbose]

Sources: ``003.png`` (scale given, its ``003_info.json``), ``image_271_2.png`` and ``blue_0.png``
(no scale: estimated from the tomatoes, as a user would run them) from ``$VINEJAX_SHARED/data/real``
or ``../shared/data/real`` (skipped when absent), with their LabelMe labels; and synthetic scenes
with exact truth (one per background kind, red-to-orange fruit, even light, scale given; seeds
from 700000, not used for tuning). Perturbations (:mod:`vinejax.evaluate.perturb`) move the labels
with the image: white balance (tungsten, cool daylight, green fluorescent), exposure -1.5 / +1 EV,
gamma 0.7 / 1.5, JPEG q 30 / 50, defocus and motion blur, low light (shot and read noise), down to
640 px and up to 4032 px on the long side, crops through a fruit at the border, rotation by 90 / 180
degrees and by small angles, specular highlights on every fruit. A given scale follows the resize.

Per perturbation and source set: tomato TP / FP / FN (one-to-one within 15 mm; a labelled tomato
less than half inside the frame is neither missed nor false when found), TPR, FDR, true trusses
matched by a detected one, and the statuses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

LABELS = REPO / "tests" / "data" / "labels"
#: First seed of the synthetic scenes.
SYNTH_SEED0 = 700_000


@dataclass
class Source:
    """One image and its labelled trusses (px): ``groups`` is a list of ``(centers (N, 2), radii (N,))``."""

    name: str
    image: np.ndarray
    groups: list[tuple[np.ndarray, np.ndarray]]
    ppm_truth: float
    ppm_given: float | None
    real: bool


def real_sources() -> list[Source]:
    from eval_vision_real import read_groups

    from vinejax.paths import shared_real_data_dir
    from vinejax.vision import load_image

    real = shared_real_data_dir()
    if real is None:
        return []
    out = []
    ppm003 = json.loads((real / "003_info.json").read_text())["px_per_mm"]
    for name, label, given in (("003.png", real / "003.json", ppm003),
                               ("image_271_2.png", LABELS / "image_271_2.json", None),
                               ("blue_0.png", LABELS / "blue_0.json", None)):
        info = label.with_name(label.stem + "_info.json")
        ppm = given if given else json.loads(info.read_text())["px_per_mm"]
        groups = [(g["centers"], g["radii"]) for g in read_groups(label).values()]
        out.append(Source(name, load_image(real / name), groups, ppm, given, True))
    return out


def synth_sources() -> list[Source]:
    from vinejax.synth import BACKGROUNDS, generate_scene

    out = []
    for k, kind in enumerate(BACKGROUNDS):
        s = generate_scene(SYNTH_SEED0 + k, background=kind, light="even",
                           palette="lab" if kind == "belt" else "varied")
        groups = [(t.centers, t.radii) for t in s.trusses]
        out.append(Source(f"synth-{kind}", s.image, groups, s.px_per_mm, s.px_per_mm, False))
    return out


def _edge_crop(side: str) -> Callable:
    """A crop whose ``side`` border cuts the outermost fruit there, 0.2 r outside its centre
    (about 60 % of it stays in view)."""
    def f(img, src):
        from vinejax.evaluate.perturb import crop

        c = np.vstack([g[0] for g in src.groups])
        r = np.concatenate([g[1] for g in src.groups])
        h, w = img.shape[:2]
        if side == "left":
            i = int(np.argmin(c[:, 0]))
            return crop(img, int(c[i, 0] - 0.2 * r[i]), 0, w, h)
        i = int(np.argmax(c[:, 1]))
        return crop(img, 0, 0, w, int(c[i, 1] + 0.2 * r[i]))
    return f


def perturbations() -> dict[str, Callable]:
    """``{name: f(image, source) -> Perturbed}``."""
    from vinejax.evaluate import perturb as P

    def colour(fn):
        return lambda img, src: P.same_geometry(fn(img))

    def long_side(img):
        return max(img.shape[:2])

    return {
        "none": colour(lambda im: im),
        "wb tungsten": colour(lambda im: P.white_balance(im, "tungsten")),
        "wb cool daylight": colour(lambda im: P.white_balance(im, "daylight_cool")),
        "wb green fluor.": colour(lambda im: P.white_balance(im, "fluorescent_green")),
        "exposure -1.5 EV": colour(lambda im: P.exposure(im, -1.5)),
        "exposure +1 EV": colour(lambda im: P.exposure(im, 1.0)),
        "gamma 0.7": colour(lambda im: P.gamma(im, 0.7)),
        "gamma 1.5": colour(lambda im: P.gamma(im, 1.5)),
        "jpeg q30": colour(lambda im: P.jpeg(im, 30)),
        "jpeg q50": colour(lambda im: P.jpeg(im, 50)),
        "defocus": colour(lambda im: P.gaussian_blur(im, long_side(im) / 400)),
        "motion blur": colour(lambda im: P.motion_blur(im, long_side(im) / 100, 30.0)),
        "low light noise": colour(lambda im: P.low_light(im)),
        "down 640": lambda img, src: P.resize_long(img, 640),
        "up 4032": lambda img, src: P.resize_long(img, 4032),
        "crop cut left": _edge_crop("left"),
        "crop cut bottom": _edge_crop("bottom"),
        "rotate 90": lambda img, src: P.rotate90(img, 1),
        "rotate 180": lambda img, src: P.rotate90(img, 2),
        "rotate 7 deg": lambda img, src: P.rotate(img, 7.0),
        "rotate -15 deg": lambda img, src: P.rotate(img, -15.0),
        "specular": lambda img, src: P.same_geometry(
            P.specular(img, np.vstack([g[0] for g in src.groups]), np.concatenate([g[1] for g in src.groups]))),
    }


@dataclass
class Row:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    trusses_found: int = 0
    trusses_true: int = 0
    status: dict = field(default_factory=dict)
    ms: list = field(default_factory=list)

    def line(self) -> str:
        tpr = 100 * self.tp / max(self.tp + self.fn, 1)
        fdr = 100 * self.fp / max(self.tp + self.fp, 1)
        st = " ".join(f"{k}:{v}" for k, v in sorted(self.status.items()))
        return (f"{f'{self.tp}/{self.fp}/{self.fn}':>12}{tpr:7.1f}{fdr:6.1f}"
                f"{f'{self.trusses_found}/{self.trusses_true}':>8}  {st}")


def visible_share(c: np.ndarray, r: np.ndarray, w: int, h: int, n: int = 24) -> np.ndarray:
    """``(N,)`` share of each disk inside a ``w`` x ``h`` frame (grid sampled)."""
    u = (np.arange(n) + 0.5) / n * 2 - 1
    gx, gy = np.meshgrid(u, u)
    inside = gx ** 2 + gy ** 2 <= 1
    gx, gy = gx[inside], gy[inside]
    x = c[:, :1] + r[:, None] * gx[None]
    y = c[:, 1:] + r[:, None] * gy[None]
    return ((x >= 0) & (x < w) & (y >= 0) & (y < h)).mean(1)


def evaluate(src: Source, pert, overrides: dict) -> dict:
    """Detect on one perturbed source and score it against its moved labels."""
    from eval_vision_synth import detected_trusses, safe_detect

    from vinejax.evaluate.metrics import match_points

    h, w = pert.image.shape[:2]
    s = pert.scale
    ppm = src.ppm_truth * s
    given = None if src.ppm_given is None else src.ppm_given * s
    t0 = time.perf_counter()
    pred = safe_detect(pert.image, given, src.name, overrides)
    ms = 1e3 * (time.perf_counter() - t0)
    found = detected_trusses(pred)
    pc = np.vstack([np.asarray(t.centers, float).reshape(-1, 2) for t in found] + [np.zeros((0, 2))])
    keep_c, keep_g, dont_c = [], [], []
    for k, (c, r) in enumerate(src.groups):
        c2, r2 = pert.points(c), np.asarray(r) * s
        vis = visible_share(c2, r2, w, h)
        keep_c.append(c2[vis >= 0.5])
        keep_g += [k] * int((vis >= 0.5).sum())
        dont_c.append(c2[vis < 0.5])
    tc, dc, tg = np.vstack(keep_c), np.vstack(dont_c), np.asarray(keep_g, int)
    # Predictions on a labelled fruit mostly outside the frame count neither way.
    if len(dc) and len(pc):
        md = match_points(pc / ppm, dc / ppm, 15.0)
        sel = np.ones(len(pc), bool)
        sel[md.pred_index] = False
        pc = pc[sel]
    m = match_points(pc / ppm, tc / ppm, 15.0)
    # A true truss is found when at least one of its tomatoes is.
    groups_found = {int(tg[ti]) for ti in m.truth_index}
    n_true = len({int(g) for g in tg})
    return {"tp": m.tp, "fp": m.fp, "fn": m.fn, "trusses_found": len(groups_found), "trusses_true": n_true,
            "trusses_pred": len(found), "status": pred.status, "ms": ms, "size": (w, h),
            "scale": pred.px_per_mm, "ppm": ppm}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", metavar="A,B", help="only these perturbations (and 'none')")
    ap.add_argument("--no-real", action="store_true", help="skip the real photos")
    ap.add_argument("--no-synth", action="store_true", help="skip the synthetic scenes")
    ap.add_argument("--sources", default="", metavar="A,B", help="only sources whose name contains one of these")
    ap.add_argument("--verbose", action="store_true", help="one line per image")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a VisionParams field")
    args = ap.parse_args(argv)
    from eval_vision_synth import parse_overrides

    overrides = parse_overrides(args.set)
    sources = ([] if args.no_real else real_sources()) + ([] if args.no_synth else synth_sources())
    if args.sources:
        sources = [s for s in sources if any(k in s.name for k in args.sources.split(","))]
    if not args.no_real and not any(s.real for s in sources) and not args.sources:
        print("no ../shared/data/real: real photos skipped")
    perts = perturbations()
    if args.only:
        want = {"none", *args.only.split(",")}
        perts = {k: v for k, v in perts.items() if k in want}
    t_start = time.perf_counter()
    rows: dict[str, dict[str, Row]] = {}
    for pname, fn in perts.items():
        rows[pname] = {"real": Row(), "synth": Row()}
        for src in sources:
            e = evaluate(src, fn(src.image, src), overrides)
            row = rows[pname]["real" if src.real else "synth"]
            row.tp += e["tp"]
            row.fp += e["fp"]
            row.fn += e["fn"]
            row.trusses_found += e["trusses_found"]
            row.trusses_true += e["trusses_true"]
            row.status[e["status"]] = row.status.get(e["status"], 0) + 1
            row.ms.append(e["ms"])
            if args.verbose:
                print(f"{pname:18}{src.name:22}{e['size'][0]:>5}x{e['size'][1]:<5} scale {e['scale']:5.2f}"
                      f" (truth {e['ppm']:5.2f})  tomatoes {e['tp']}/{e['fp']}/{e['fn']}  trusses "
                      f"{e['trusses_found']}/{e['trusses_true']} ({e['trusses_pred']} found)  {e['status']}"
                      f"  {e['ms']:.0f} ms", flush=True)
    n_real = sum(s.real for s in sources)
    print(f"\n{len(sources)} sources ({n_real} real photos, {len(sources) - n_real} synthetic scenes), "
          f"{len(perts)} perturbations; {time.perf_counter() - t_start:.0f} s")
    print("tomatoes TP/FP/FN one-to-one within 15 mm; trusses: true trusses with a tomato found / true\n")
    head = f"{'':18}{'TP/FP/FN':>12}{'TPR':>7}{'FDR':>6}{'trusses':>8}  status"
    for part in ("real", "synth"):
        if not any(r[part].ms for r in rows.values()):
            continue
        print(f"{part} ({'003, image_271_2, blue_0' if part == 'real' else 'one scene per background'})")
        print(head)
        for pname, r in rows.items():
            print(f"{pname:18}{r[part].line()}")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
