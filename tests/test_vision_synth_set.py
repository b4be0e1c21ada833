"""detect() on a held-out synthetic set (seeds 0–29; parameters were tuned on seeds >= 10000)."""

from __future__ import annotations

import numpy as np

from vinejax.evaluate.metrics import summarize
from vinejax.synth import generate_truss
from vinejax.vision import detect

SEEDS = range(0, 30)


def test_held_out_synthetic_set():
    pairs = []
    for s in SEEDS:
        t = generate_truss(s)
        pairs.append((f"seed{s}", detect(t.image, t.px_per_mm), t.truth))
    summary = summarize(pairs)
    err = summary.errors()
    assert summary.tpr("tomatoes") >= 0.99
    assert summary.fdr("tomatoes") <= 0.01
    assert summary.tpr("junctions") >= 0.88
    assert summary.fdr("junctions") <= 0.15
    assert err["com"].mean() <= 3.0
    assert err["center"].mean() <= 2.5
    assert sum(e.status == "ok" for e in summary.images) >= 28


def test_tight_clusters_and_border_cut_fruit_on_varied_scenes():
    """Tight clusters and border crops, in turn (varied palette, every background, lights
    cycling; seeds of their own): fruit found whole, with their whole centre and radius, cut
    ones flagged."""
    from vinejax.evaluate.metrics import match_points
    from vinejax.synth import BACKGROUNDS, LIGHTS, generate_scene

    tp = fp = fn = cut_true = cut_found = flags_right = 0
    cut_err, com_err = [], []
    for k in range(12):
        s = generate_scene(700_000 + k, background=BACKGROUNDS[k % len(BACKGROUNDS)],
                           light=LIGHTS[k % len(LIGHTS)], palette="varied", tight=k % 2 == 0,
                           border=k % 2 == 1)
        f = detect(s.image, s.px_per_mm)
        ppm = s.px_per_mm
        found = [t for t in (f.trusses or [f]) if len(t.radii)]
        centers = np.concatenate([t.centers for t in found]) if found else np.zeros((0, 2))
        radii = np.concatenate([t.radii for t in found]) if found else np.zeros(0)
        flags = np.concatenate([np.asarray(t.truncated, bool) for t in found]) if found else np.zeros(0, bool)
        T, cut = s.truth, np.concatenate(s.truncated)
        m = match_points(centers / ppm, T.centers / ppm, 15.0)
        tp, fp, fn = tp + m.tp, fp + m.fp, fn + m.fn
        d = np.linalg.norm(T.centers[:, None] - centers[None], axis=2) / ppm
        for i in np.flatnonzero(cut):
            j = int(np.argmin(d[i])) if len(centers) else -1
            cut_true += 1
            if j >= 0 and d[i, j] < 15.0:
                cut_found += 1
                cut_err.append(d[i, j] + abs(radii[j] - T.radii[i]) / ppm)
                flags_right += int(flags[j])
        if found:  # one truss per scene; its centre of mass from the detected truss nearest it
            com_err.append(min(np.linalg.norm(t.com - T.com) for t in found) / ppm)
    # Measured 2026-12-18: 67 / 1 / 8 tomatoes, 8 / 9 cut fruit found (7 flagged), CoM 4.1 mm
    # mean; before (the tomato segment alone, Hough candidates only): 64 / 2 / 11, 6 / 9, 5.8 mm.
    assert cut_true >= 8
    assert tp / (tp + fn) >= 0.87 and fp / max(tp + fp, 1) <= 0.03, (tp, fp, fn)
    assert cut_found >= 0.75 * cut_true and flags_right >= 0.85 * cut_found, (cut_found, flags_right, cut_true)
    assert np.median(cut_err) <= 8.0          # centre plus radius error of cut fruit, mm
    assert len(com_err) == 12 and np.mean(com_err) <= 5.0
