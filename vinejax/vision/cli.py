"""``vinejax detect``: features JSON (and optionally an annotated PNG) for each image."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2

from vinejax.errors import InputError, VinejaxError
from vinejax.features import choose_planned
from vinejax.geometry import plan_grasp
from vinejax.vision.detect import check_px_per_mm, detect, load_image
from vinejax.vision.params import VisionParams
from vinejax.vision.plot import draw_features
from vinejax.vision.scale import scale_from_camera, scale_from_info

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect tomatoes, centre of mass, peduncle and junctions in truss images",
        description="Detect truss features in images (files or folders) and write one features "
                    "JSON per image, with every truss in view under 'trusses'. The scale comes "
                    "from --px-per-mm, else <id>_info.json beside each image, else the camera "
                    "(--fx and --camera-distance-mm), else the tomatoes' size "
                    "(--tomato-diameter-mm, with a warning).",
    )
    p.add_argument("inputs", nargs="+", metavar="IMAGE_OR_DIR")
    p.add_argument("--px-per-mm", type=float, default=None, help="image scale (else <id>_info.json)")
    p.add_argument("--fx", type=float, default=None, help="camera focal length, px (with --camera-distance-mm)")
    p.add_argument("--camera-distance-mm", type=float, default=None,
                   help="camera-to-truss distance, mm (with --fx): scale = fx / distance")
    p.add_argument("--tomato-diameter-mm", type=float, default=None,
                   help="typical tomato diameter for the scale estimate when no scale is known (default 60)")
    p.add_argument("--out", type=Path, default=Path("detections"), help="output folder (default ./detections)")
    p.add_argument("--plot", action="store_true", help="also write <id>_features.png")
    p.add_argument("--plan", action="store_true", help="plan the grasp too (vinejax.geometry.plan_grasp)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run_detect)


def collect_images(inputs: list[str]) -> list[Path]:
    """Image files named by ``inputs`` (files, or folders searched non-recursively), sorted and
    without duplicates; a missing path is kept so it is reported as a failure."""
    out: list[Path] = []
    for s in inputs:
        p = Path(s)
        if p.is_dir():
            out.extend(sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES
                              and not q.stem.endswith("_features")))
        else:
            out.append(p)
    seen, unique = set(), []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append(p)
    return unique


def px_per_mm_for(image: Path, flag: float | None, camera: float | None = None) -> tuple[float | None, str]:
    """``(px_per_mm, scale_source)``: the flag (``given``), else ``<id>_info.json`` beside the
    image (``given``), else the camera scale (``camera``), else ``(None, "tomato_prior")``: the
    detector estimates it from the tomatoes' size."""
    if flag is not None:
        return flag, "given"
    value = scale_from_info(image)
    if value is not None:
        return value, "given"
    return (camera, "camera") if camera is not None else (None, "tomato_prior")


def run_detect(args: argparse.Namespace) -> int:
    from tqdm import tqdm


    if args.px_per_mm is not None:
        check_px_per_mm(args.px_per_mm, (10**6, 10**6), VisionParams())
    camera = None
    if (args.fx is None) != (args.camera_distance_mm is None):
        raise InputError("--fx and --camera-distance-mm go together")
    if args.fx is not None:
        camera = scale_from_camera(args.fx, args.camera_distance_mm)
        check_px_per_mm(camera, (10**6, 10**6), VisionParams())
    params = {}
    if args.tomato_diameter_mm is not None:
        d = args.tomato_diameter_mm
        if not (math.isfinite(d) and 20.0 <= d <= 120.0):
            raise InputError(f"--tomato-diameter-mm {d:g} is outside 20–120 mm")
        params["tomato_diameter_mm"] = d
    images = collect_images(args.inputs)
    if not images:
        raise InputError("no images found in " + ", ".join(args.inputs))
    out_dir: Path = args.out
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir} exists and is not a folder")
    targets = [out_dir / f"{p.stem}.json" for p in images]
    # Even --force never replaces a file beside the inputs (the LabelMe labels are <id>.json there).
    input_dirs = {p.parent.resolve() for p in images}
    clobbered = [t for t in targets if t.exists() and t.parent.resolve() in input_dirs]
    if clobbered:
        raise InputError(f"{clobbered[0]} is beside the input images (a label?); write to another --out")
    plots = [out_dir / f"{p.stem}_features.png" for p in images] if args.plot else []
    if not args.force:   # every output checked before anything is written
        existing = [t for t in targets + plots if t.exists()]
        if existing:
            raise InputError(f"{existing[0]} exists ({len(existing)} output(s) would be overwritten); "
                             f"use --force or another --out")
    if len({t.name for t in targets}) < len(targets):
        raise InputError("two inputs share a file name; they would write the same output")
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = plan_grasp if args.plan else None

    n_ok, failures, total_ms = 0, [], 0.0
    bar = tqdm(images, unit="img", disable=len(images) < 3 or not sys.stderr.isatty(), file=sys.stderr)
    for path, target in zip(bar, targets):
        try:
            rgb = load_image(path)
            ppm, source = px_per_mm_for(path, args.px_per_mm, camera)
            t0 = time.perf_counter()
            feats = detect(rgb, ppm, image_name=path.name, params=params, scale_source=source)
            if plan is not None and feats.trusses:
                t1 = time.perf_counter()
                feats = choose_planned(feats, plan)
                feats.timing_ms["grasp"] = 1e3 * (time.perf_counter() - t1)
            elif plan is not None and feats.status == "ok":
                t1 = time.perf_counter()
                feats.grasp = plan(feats)
                feats.timing_ms["grasp"] = 1e3 * (time.perf_counter() - t1)
                if not feats.grasp.found:
                    feats.status = "no_grasp"
            total_ms += 1e3 * (time.perf_counter() - t0)
            feats.save(target)
            if args.plot:
                img = rgb
                for t in feats.trusses or [feats]:
                    img = draw_features(img, t)
                cv2.imwrite(str(out_dir / f"{path.stem}_features.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        except VinejaxError as e:
            failures.append(path)
            tqdm.write(f"vinejax detect: {e}", file=sys.stderr)
            continue
        for w in feats.extra.get("warnings", []):
            if w.startswith("no scale given"):
                tqdm.write(f"vinejax detect: {path.name}: warning: {w}", file=sys.stderr)
        if len(feats.trusses) > 1:
            tqdm.write(f"vinejax detect: {path.name}: {len(feats.trusses)} trusses; first to pick: "
                       f"#{feats.extra['chosen']['index']} ({feats.extra['chosen']['why']})", file=sys.stderr)
        if feats.status == "ok":
            n_ok += 1
        else:
            reason = feats.extra.get("reason") or "; ".join(feats.extra.get("warnings", []))
            tqdm.write(f"vinejax detect: {path.name}: {feats.status}" + (f" ({reason})" if reason else ""),
                       file=sys.stderr)
    n_done = len(images) - len(failures)
    ms = total_ms / n_done if n_done else 0.0
    print(f"images: {len(images)}, ok: {n_ok}, failures: {len(failures)}, "
          f"other status: {n_done - n_ok}, {ms:.1f} ms/image -> {out_dir}")
    return 0 if not failures else 1
