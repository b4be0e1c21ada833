"""Time ``vinejax.vision.detect`` per 1280×720 image on one CPU core, with baselines.

    python benchmarks/bench_vision.py [--quick] [--n 20] [--repeats 3]

Pins itself to one core (``sched_setaffinity``; or run under ``taskset -c 0``), sets OpenCV and
BLAS to one thread, and times detect() on synthetic trusses and on the real 003.png (median and
spread over images, each the median of ``--repeats`` runs) with the per-step breakdown. Baselines
measured in the same run, for the tomato step on the same crops: scikit-image's circle Hough
(``hough_circle`` + ``hough_circle_peaks``) and the paper-style ``cv2.HoughCircles`` on the binary
tomato mask; the paper's whole pipeline took 1.88 ± 0.83 s per image (quoted, their machine).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def one_core() -> str:
    cv2.setNumThreads(1)
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        return f"core {sorted(os.sched_getaffinity(0))[0]}"
    except (AttributeError, OSError):
        return "affinity not settable (use taskset -c 0)"


def time_detect(image, ppm, repeats):
    from vinejax.vision import detect

    runs, cpu, steps = [], [], []
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        f = detect(image, ppm)
        runs.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.thread_time() - c0))
        steps.append(f.timing_ms)
    k = int(np.argsort(runs)[len(runs) // 2])
    return runs[k], steps[k], f, float(np.median(cpu))


def paper_filter(circles: np.ndarray, mask: np.ndarray, min_dist: float) -> np.ndarray:
    """The paper's false-positive filter: keep circles at least half on the tomato mask, in the
    detector's order, at least ``min_dist`` from every circle kept before."""
    from vinejax.vision.tomatoes import disk_fraction

    circles = np.asarray(circles, float).reshape(-1, 3)
    keep: list[np.ndarray] = []
    for c, frac in zip(circles, disk_fraction(mask, circles)):
        if frac >= 0.5 and all(np.hypot(*(c[:2] - k[:2])) >= min_dist for k in keep):
            keep.append(c)
    return np.array(keep).reshape(-1, 3)


def tomato_baselines(image, ppm, truth_centers):
    """``{method: (ms, TP, FP)}`` of the baseline tomato steps on detect's own crop and mask."""
    from skimage.feature import canny
    from skimage.transform import hough_circle, hough_circle_peaks

    from vinejax.evaluate.metrics import match_points
    from vinejax.vision import detect

    dbg: dict = {}
    detect(image, ppm, debug=dbg)
    crop, mask = dbg["crop"], dbg["seg"].tomato
    rmin, rmax = int(15 * ppm), int(50 * ppm)
    tc = crop.to_crop(truth_centers)

    def score(circles):
        m = match_points(circles[:, :2] / ppm, tc / ppm, 15.0)
        return m.tp, m.fp

    out = {}
    t0 = time.perf_counter()
    edges = canny(mask > 0, sigma=1.0)
    radii = np.arange(rmin, rmax + 1, 2)
    acc = hough_circle(edges, radii)
    _, cx, cy, rr = hough_circle_peaks(acc, radii, min_xdistance=rmin, min_ydistance=rmin,
                                       total_num_peaks=12)
    kept = paper_filter(np.c_[cx, cy, rr], mask, 1.2 * rmin)
    out["skimage Hough, mask edges"] = (1e3 * (time.perf_counter() - t0), *score(kept))
    t0 = time.perf_counter()
    c = cv2.HoughCircles(mask, cv2.HOUGH_GRADIENT, dp=2, minDist=rmin, param1=50, param2=20,
                         minRadius=rmin, maxRadius=rmax)
    kept = paper_filter(c.reshape(-1, 3) if c is not None else np.zeros((0, 3)), mask, 1.2 * rmin)
    out["cv2 Hough, binary mask (paper-style)"] = (1e3 * (time.perf_counter() - t0), *score(kept))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 synthetic images, 2 repeats")
    ap.add_argument("--n", type=int, default=20, help="synthetic images (seeds 0..n-1)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    n, repeats = (5, 2) if args.quick else (args.n, args.repeats)
    where = one_core()
    from vinejax.paths import shared_real_data_dir
    from vinejax.synth import generate_truss
    from vinejax.vision import detect, load_image

    cases = [(f"synth {s}", generate_truss(s)) for s in range(n)]
    real = shared_real_data_dir()
    items = [(name, t.image, t.px_per_mm, t.truth.centers) for name, t in cases]
    if real is not None:
        import json

        from vinejax.labelme import read_labelme

        ppm = json.loads((real / "003_info.json").read_text())["px_per_mm"]
        items.append(("real 003", load_image(real / "003.png"), ppm,
                      read_labelme(real / "003.json", ppm).centers))
    detect(items[0][1], items[0][2])  # warm-up (imports, first-call allocations)

    totals, cpus, steps = {"synth": [], "real": []}, {"synth": [], "real": []}, {}
    for name, img, ppm, _ in items:
        ms, st, _, cpu = time_detect(img, ppm, repeats)
        key = "real" if name.startswith("real") else "synth"
        totals[key].append(ms)
        cpus[key].append(cpu)
        for k, v in st.items():
            steps.setdefault(k, []).append(v)

    print(f"vinejax.vision.detect, 1280×720 images, one CPU core ({where}), "
          f"median of {repeats} runs per image")
    print("wall = elapsed time; cpu = this thread's CPU time (what a quiet core would take)")
    print(f"{'set':<16}{'images':>7}{'wall median':>12}{'p10–p90':>11}{'cpu median':>12}"
          f"{'paper':>8}{'speed-up (wall)':>17}")
    for key, label in (("synth", "synthetic"), ("real", "real 003.png")):
        v, c = np.array(totals[key]), np.array(cpus[key])
        if len(v):
            print(f"{label:<16}{len(v):>7}{np.median(v):>10.1f}ms"
                  f"{f'{np.percentile(v, 10):.0f}–{np.percentile(v, 90):.0f}':>11}{np.median(c):>10.1f}ms"
                  f"{'1880ms':>8}{1880 / np.median(v):>16.0f}×")
    print("per step (median ms over all images): "
          + ", ".join(f"{k} {np.median(v):.1f}" for k, v in steps.items()))

    print("\ntomato step on detect's crop and mask: ours vs baselines (same run; TP/FP at 15 mm)")
    print(f"{'method':<38}{'median ms':>10}{'TP / FP / truth':>18}")
    from vinejax.evaluate.metrics import match_points

    rows: dict[str, list] = {"vinejax (blurred red + choice + refit)": []}
    for _, img, ppm, centers in items[:3] + (items[-1:] if real is not None else []):
        f = time_detect(img, ppm, 1)[2]
        m = match_points(f.centers / ppm, centers / ppm, 15.0)
        rows["vinejax (blurred red + choice + refit)"].append((f.timing_ms["tomatoes"], m.tp, m.fp, len(centers)))
        for k, v in tomato_baselines(img, ppm, centers).items():
            rows.setdefault(k, []).append((*v, len(centers)))
    for k, v in rows.items():
        ms = np.median([r[0] for r in v])
        tp, fp, tot = (sum(r[i] for r in v) for i in (1, 2, 3))
        print(f"{k:<38.38}{ms:>10.1f}{f'{tp} / {fp} / {tot}':>18}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
