"""Share of synthetic trusses that get a grasp, and a clear one, beside the paper-style gripper.

For seeds a..b of ``vinejax.synth``: plan on the TRUE features and on the DETECTED ones
(``vinejax.vision.detect``, branches attached to the peduncle as the Planner uses them), with
(1) the default planner (20 gripper variants, least-obstructed fallback flagged ``clear: false``)
and (2) the baseline of the same run: one stem-aligned, fully open variant, strict clearance.

    python benchmarks/eval_grasp_synth.py [--seeds 0:100]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from vinejax.control.planner import features_for_grasp
from vinejax.geometry import GripperParams, plan_grasp
from vinejax.synth import generate_truss
from vinejax.vision import detect


def shares(features, gripper):
    """(found share, clear share) over the features, in %."""
    found = clear = 0
    for f in features:
        g = plan_grasp(f, gripper) if f.status == "ok" else None
        if g is not None and g.found:
            found += 1
            clear += bool(g.extra.get("clear", True))
    return 100 * found / len(features), 100 * clear / len(features)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:100", help="seed range a:b (default 0:100)")
    args = ap.parse_args()
    a, b = (int(v) for v in args.seeds.split(":"))
    true, detected = [], []
    for s in tqdm(range(a, b), desc="trusses", unit="truss"):
        t = generate_truss(s)
        true.append(t.truth)
        detected.append(features_for_grasp(detect(t.image, t.px_per_mm), "attached"))
    ours = GripperParams.default()
    # The paper's geometry with the clearance rule only: one variant, fully open, no fallback.
    strict = ours.with_(angle_step_deg=0.0, position_error_mm=ours.opening_mm, max_penetration_mm=0.0)
    print(f"{b - a} synthetic trusses (seeds {a}-{b - 1}); % with a grasp / with a clear grasp")
    print(f"{'planner':44s} {'true features':>16s} {'detected':>16s}")
    for name, g in (("vinejax (20 variants, flagged fallback)", ours),
                    ("baseline: stem-aligned, open, strict", strict)):
        ft, ct = shares(true, g)
        fd, cd = shares(detected, g)
        print(f"{name:44s} {ft:7.0f} / {ct:5.0f}   {fd:7.0f} / {cd:5.0f}")
    n_ok = int(np.sum([f.status == "ok" for f in detected]))
    print(f"detect status ok on {n_ok}/{len(detected)}")


if __name__ == "__main__":
    main()
