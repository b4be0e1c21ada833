"""``vinejax plan``: fill the ``grasp`` field of features JSON files (batched, one JAX call)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from vinejax.errors import InputError
from vinejax.features import NO_TRUSS_STATUSES, TrussFeatures, with_chosen_truss
from vinejax.geometry.batch import pack_features
from vinejax.geometry.gripper import GripperParams
from vinejax.geometry.plan import grasp_from_batch, plan_batch
from vinejax.geometry.plot import draw_grasp


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="plan caging grasps for features JSON files",
        description="Plan the caging grasp of each truss (features JSON as written by "
                    "'vinejax detect') and fill its 'grasp' field. Without --out the results are "
                    "only printed; --force updates the input files in place.")
    p.add_argument("inputs", nargs="+", metavar="FEATURES_JSON_OR_DIR",
                   help="features JSON files or folders of them (LabelMe and *_info.json are skipped)")
    p.add_argument("--out", type=Path, help="folder for the updated JSON files (and plots)")
    p.add_argument("--plot", action="store_true",
                   help="also write <name>_grasp.png: candidates (black) and the grasp (red box)")
    p.add_argument("--images", type=Path, help="folder with the images to draw on (default: "
                   "beside the JSON); a blank canvas when not found")
    p.add_argument("--gripper", type=Path, help="gripper JSON (default robots/pincherx150/gripper.json)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs / update in place")
    p.set_defaults(func=run_plan)


def _collect(inputs: list[str]) -> list[Path]:
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            cands = sorted(q for q in p.glob("*.json") if not q.name.endswith("_info.json"))
            files.extend(q for q in cands if _is_features(q))
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not files:
        raise InputError("no features JSON files found")
    return files


def _units(f: TrussFeatures) -> list[TrussFeatures]:
    """The truss records of a features file to plan: every detected truss of a multi-truss file
    (``trusses``), else the file itself."""
    if f.trusses:
        ok = [t for t in f.trusses if t.status == "ok"]
        return ok
    return [f]


def _is_features(p: Path) -> bool:
    try:
        d = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        return False
    return isinstance(d, dict) and "px_per_mm" in d and "shapes" not in d


def _find_image(f: TrussFeatures, json_path: Path, images: Path | None) -> np.ndarray | None:
    if not f.image:
        return None
    for folder in ([images] if images else []) + [json_path.parent]:
        q = folder / Path(f.image).name
        if q.is_file():
            import cv2
            bgr = cv2.imread(str(q), cv2.IMREAD_COLOR)
            if bgr is not None:
                return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return None


def run_plan(args: argparse.Namespace) -> int:
    import time


    files = _collect(args.inputs)
    gripper = GripperParams.load(args.gripper) if args.gripper else GripperParams.default()
    if args.plot and args.out is None:
        raise InputError("--plot needs --out DIR")
    if args.out is None and not args.force:
        targets = [None] * len(files)
    elif args.out is None:
        targets = list(files)
    else:
        if args.out.exists() and not args.out.is_dir():
            raise InputError(f"{args.out}: exists and is not a folder")
        targets = [args.out / p.name for p in files]
        pngs = [args.out / f"{p.stem}_grasp.png" for p in files] if args.plot else []
        # every output checked before any is written
        clash = [t for t in [*targets, *pngs] if t is not None and t.exists()]
        if clash and not args.force:
            raise InputError(f"{clash[0]} exists (use --force to overwrite)")
        args.out.mkdir(parents=True, exist_ok=True)
    # A bad file costs one line; the rest of the batch is still planned.
    features, good, errors = [], [], []
    for src, dst in zip(files, targets):
        try:
            f = TrussFeatures.load(src)
            if f.status in NO_TRUSS_STATUSES:
                raise InputError(f"status is {f.status!r}: there is no truss to plan")
            pack_features(_units(f) or [f])  # validates radii, coordinates, scale
            features.append(f)
            good.append((src, dst))
        except InputError as e:
            errors.append(f"{src.name}: {e}")
    if len(errors) == len(files) == 1:
        raise InputError(errors[0])
    for e in errors:
        print(f"failed: {e}", file=sys.stderr)
    if not features:
        raise InputError(f"none of the {len(files)} features files is usable")
    bad = len(errors)
    files, targets = [s for s, _ in good], [d for _, d in good]
    # Every truss of a multi-truss file is planned (one batch for all), then the one to pick
    # first is chosen (vinejax.features.choose_truss) and becomes the file's top level.
    units = [_units(f) for f in features]
    flat = [u for us in units for u in us]
    t0 = time.perf_counter()
    if not flat:  # multi-truss files without a detected truss: plan their top level as before
        flat = [features[0]]
    batch = pack_features(flat)
    result = plan_batch(batch, gripper)
    result.found.block_until_ready()
    ms = (time.perf_counter() - t0) * 1e3 / len(files)
    n_found = 0
    index = {id(u): k for k, u in enumerate(flat)}
    for j, (f, us) in enumerate(zip(features, units)):
        for u in us:
            u.grasp = grasp_from_batch(result, index[id(u)], float(u.px_per_mm))
            if f.trusses and not u.grasp.found:
                u.status = "no_grasp"
        if f.trusses:
            features[j] = with_chosen_truss(f)
    for f, src, dst in zip(features, files, targets):
        i = index.get(id(f))
        if i is None and f.trusses:  # a multi-truss file: the chosen truss's own record
            i = index.get(id(f.trusses[f.extra["chosen"]["index"]]))
        grasp = f.grasp if f.grasp is not None else grasp_from_batch(result, i, float(f.px_per_mm))
        f.timing_ms["grasp"] = ms
        if grasp.found:
            n_found += 1
            line = (f"{src.name}: grasp at ({grasp.xy[0]:.1f}, {grasp.xy[1]:.1f}) px, "
                    f"closing angle {grasp.angle:.3f} rad")
        else:
            line = f"{src.name}: no grasp ({grasp.reason})"
        if f.trusses:
            line += f" [truss {f.extra['chosen']['index']} of {len(f.trusses)}: {f.extra['chosen']['why']}]"
        print(line)
        if dst is not None:
            f.save(dst)
        if args.plot:
            import cv2

            img = _find_image(f, src, args.images)
            for t in f.trusses:  # the other trusses and their grasps first, the chosen one on top
                if t.grasp is not None and t.grasp.found and index.get(id(t)) != i:
                    img = draw_grasp(img, t, t.grasp, gripper=gripper)
            if i is not None:
                feas = np.asarray(result.feasible[i])
                cands = (np.asarray(result.cand_xy[i])[feas], np.asarray(result.cand_angle[i])[feas])
            else:
                cands = None
            img = draw_grasp(img, f, grasp, candidates=cands, gripper=gripper)
            png = args.out / f"{src.stem}_grasp.png"
            cv2.imwrite(str(png), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    print(f"{n_found}/{len(files)} trusses with a grasp" + (f", {bad} unreadable" if bad else ""),
          file=sys.stderr)
    return 1 if bad else 0
