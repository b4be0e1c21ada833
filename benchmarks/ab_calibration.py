"""Solve time of ``calibrate`` in this checkout against another checkout, interleaved on the same samples.

Two worker processes (one per checkout, each importing its own ``vinejax``) load the same saved
synthetic sample sets and take turns solving them, so both see the same machine load. Prints the
median time per solve of each and their ratio, and the T_base_cam error of each against the truth.

    python benchmarks/ab_calibration.py --baseline /path/to/other/checkout [--sets 10] [--rounds 5] [--poses 15]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

WORKER = r"""
import json, sys, time
import numpy as np
from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.lie import transform_error
from vinejax.calibration.samples import CalibrationSamples
from vinejax.calibration.solve import SolveOptions, calibrate
paths = json.loads(sys.argv[1])
options = {"default": SolveOptions()}
if "diagnose" in SolveOptions.__dataclass_fields__:
    options["no_tests"] = SolveOptions(diagnose=False)
fk = marker_link_fk()[0]
sets = [CalibrationSamples.load(p) for p in paths]
for s in sets:
    for o in options.values():
        calibrate(s, fk, o)  # compile and warm up
print(json.dumps(sorted(options)), flush=True)
for line in sys.stdin:
    k, name = line.split()
    s = sets[int(k)]
    t = time.perf_counter()
    r = calibrate(s, fk, options[name])
    dt = time.perf_counter() - t
    err = transform_error(r.T_base_cam, np.asarray(s.extra["truth"]["T_base_cam"]))
    print(json.dumps([dt, err[0], err[1]]), flush=True)
"""


def _worker(root: Path, paths: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.Popen([sys.executable, "-c", WORKER, json.dumps(paths)], cwd=root, env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, required=True, help="root of the other checkout")
    ap.add_argument("--sets", type=int, default=10, help="synthetic sample sets (0.5 px corner noise)")
    ap.add_argument("--poses", type=int, default=15, help="poses per set")
    ap.add_argument("--rounds", type=int, default=5, help="solves of each set by each side")
    args = ap.parse_args()

    sys.path.insert(0, str(HERE))
    import numpy as np

    from vinejax.calibration.fk import marker_link_fk
    from vinejax.calibration.synthetic import synthetic_dataset

    fk = marker_link_fk()[0]
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k in range(args.sets):
            samples, _, _ = synthetic_dataset(1000 + k, fk, n_poses=args.poses)
            paths.append(str(samples.save(Path(tmp) / f"set{k}.json")))
        workers = {"this": _worker(HERE, paths), "baseline": _worker(args.baseline.resolve(), paths)}
        names = {side: json.loads(w.stdout.readline()) for side, w in workers.items()}
        runs = [(side, name) for side in workers for name in names[side]]
        got: dict = {run: [] for run in runs}
        for _ in range(args.rounds):
            for k in range(args.sets):
                for side, name in runs:  # interleaved: every variant sees the same load
                    w = workers[side]
                    w.stdin.write(f"{k} {name}\n")
                    w.stdin.flush()
                    got[(side, name)].append(json.loads(w.stdout.readline()))
        for w in workers.values():
            w.stdin.close()
            w.wait()
    base = np.median([g[0] for g in got[("baseline", "default")]])
    print(f"calibrate, {args.poses} poses, 0.5 px, {args.sets} sets × {args.rounds} rounds, interleaved")
    for (side, name), g in got.items():
        g = np.array(g)
        print(f"{side:>8} {name:>8}: median {np.median(g[:, 0]) * 1e3:7.1f} ms per solve "
              f"({np.median(g[:, 0]) / base:4.2f}× baseline default), T_base_cam error median "
              f"{np.median(g[:, 1]) * 1e3:.3f} mm / {np.degrees(np.median(g[:, 2])):.4f}°")


if __name__ == "__main__":
    main()
