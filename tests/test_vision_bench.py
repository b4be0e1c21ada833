"""Fruit on a wooden bench: the circle search's channel off the truss segment
(:func:`vinejax.vision.colour.on_truss_background`), and tomato rates, radii and centre of mass
against the synthetic ground truth of bench scenes (touching and tight fruit, uneven light)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from vinejax.evaluate.metrics import TOMATO_THRESHOLD_MM, match_points
from vinejax.synth import generate_scene
from vinejax.vision import detect
from vinejax.vision.colour import on_truss_background

# Scene seeds of these tests (not the varied benchmark's, which start at 500 000).
SEED0 = 731_000
ARRANGEMENTS = ({"tight": True}, {"n_trusses": 2, "touching": True}, {}, {"tight": True},
                {"n_trusses": 2})
LIGHTS = ("uneven", "corner", "dim", "even")


def _reference_channel(redness: np.ndarray, truss: np.ndarray, box, max_hole: float,
                       factor: float) -> np.ndarray:
    """Straightforward version: holes (4-connected background pieces not touching the box's
    edge) smaller than ``max_hole`` count as segment; redness kept there, scaled elsewhere."""
    seg = truss > 0
    lab, n = ndimage.label(~seg, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    for k in range(1, n + 1):
        piece = lab == k
        rows, cols = np.nonzero(piece)
        edge = rows.min() == 0 or cols.min() == 0 or rows.max() == seg.shape[0] - 1 \
            or cols.max() == seg.shape[1] - 1
        if not edge and piece.sum() < max_hole:
            seg |= piece
    out = np.floor(redness.astype(float) * factor + 0.5).clip(0, 255).astype(np.uint8)
    sub = out[box]
    sub[seg] = redness[box][seg]
    return out


@pytest.mark.parametrize("factor", [0.0, 0.4])
def test_channel_keeps_the_segment_and_dims_the_rest(factor):
    rng = np.random.default_rng(3)
    redness = rng.integers(0, 256, (120, 160)).astype(np.uint8)
    truss = np.zeros((80, 100), np.uint8)
    cv2.circle(truss, (40, 40), 25, 255, -1)
    cv2.circle(truss, (40, 40), 4, 0, -1)        # a highlight: a small hole, filled
    cv2.circle(truss, (75, 45), 18, 255, -1)
    cv2.circle(truss, (78, 45), 11, 0, -1)       # a large hole: stays background
    box = (slice(20, 100), slice(30, 130))
    out = on_truss_background(redness, [(box, truss)], max_hole_px=200.0, factor=factor)
    ref = _reference_channel(redness, truss, box, 200.0, factor)
    assert np.array_equal(out, ref)
    assert out[60, 70] == redness[60, 70]        # the filled highlight (box frame (40, 40))
    assert out[0, 0] == round(factor * redness[0, 0])


def _bench_results(n: int) -> tuple[int, int, int, list[float], list[float]]:
    """Tomato TP / FP / FN, per-truss centre-of-mass errors (mm) and radius errors (mm, matched
    fruit) of ``detect`` on ``n`` bench scenes (scale given)."""
    tp = fp = fn = 0
    com, rad = [], []
    for i in range(n):
        scene = generate_scene(SEED0 + i, width=1280, height=720, background="bench",
                               light=LIGHTS[i % len(LIGHTS)], palette="varied",
                               **ARRANGEMENTS[i % len(ARRANGEMENTS)])
        ppm = scene.px_per_mm
        pred = detect(scene.image, ppm)
        found = [t for t in (pred.trusses or [pred]) if len(t.radii)]
        centres = np.concatenate([np.asarray(t.centers, float).reshape(-1, 2) for t in found]) \
            if found else np.zeros((0, 2))
        radii = np.concatenate([np.asarray(t.radii, float) for t in found]) if found else np.zeros(0)
        m = match_points(centres / ppm, np.asarray(scene.truth.centers, float) / ppm, TOMATO_THRESHOLD_MM)
        tp, fp, fn = tp + m.tp, fp + m.fp, fn + m.fn
        for a, b in zip(m.pred_index, m.truth_index):
            rad.append(float(radii[a] - scene.truth.radii[b]) / ppm)
        for truth in scene.trusses:       # the detected truss sharing most of its fruit
            shared = [match_points(np.asarray(t.centers, float) / ppm, np.asarray(truth.centers, float) / ppm,
                                   TOMATO_THRESHOLD_MM).tp for t in found]
            if shared and max(shared) > 0:
                t = found[int(np.argmax(shared))]
                com.append(float(np.linalg.norm(t.com - truth.com)) / ppm)
    return tp, fp, fn, com, rad


def test_fruit_on_a_bench_are_found_with_their_size():
    """Touching and tight fruit on wood in uneven, corner and dim light: nearly all found, few
    false, radii without the shrink toward the lit side, and the truss's centre of mass (r³
    weighted, so radius errors count three times) within a few millimetres."""
    tp, fp, fn, com, rad = _bench_results(15)
    assert tp + fn > 100
    assert tp / (tp + fn) >= 0.97
    assert fp / max(tp + fp, 1) <= 0.03
    assert abs(np.mean(rad)) <= 1.5
    assert np.mean(com) <= 3.0
