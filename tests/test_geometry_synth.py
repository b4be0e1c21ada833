"""Synthetic ground truth (vinejax.synth): the grasp planned on TRUE features lies on the true
peduncle between two true junctions, L away from them and clear of the true pedicels; a grasp is
found on >= 99 % of trusses that have room (checked independently, with shapely, on the raw truth)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vinejax.geometry import GripperParams, pack_features, plan_batch
from vinejax.geometry.gripper import effective_tomato_radius
from vinejax.geometry.plan import grasp_from_batch

synth = pytest.importorskip("vinejax.synth")
shapely = pytest.importorskip("shapely")
from shapely.geometry import LineString, Point, Polygon  # noqa: E402

N_TRUSSES = 40
G = GripperParams.default()
TOL_MM = 0.5          # resampling of the peduncle to 64 points moves it by a fraction of a mm


def _fingers(xy, tangent, ppm, opening_mm=G.opening_mm):
    """The two finger footprints and the region they sweep when closing (shapely polygons)."""
    n = np.array([-tangent[1], tangent[0]])
    hw = 0.5 * G.finger_width_mm * ppm
    a = 0.5 * opening_mm * ppm
    b = a + G.finger_thickness_mm * ppm
    box = lambda lo, hi: Polygon([xy + u * tangent + v * n for u, v in ((-hw, lo), (hw, lo), (hw, hi), (-hw, hi))])  # noqa: E731
    return [box(a, b), box(-b, -a)], box(-b, b)


def _clear(fingers, truth, ppm, slack_mm):
    pads, swept = fingers
    for c, r in zip(truth.centers, truth.radii):
        reach = effective_tomato_radius(r, G.finger_depth_mm * ppm) + (G.tomato_margin_mm + slack_mm) * ppm
        if any(fp.distance(Point(c)) < reach for fp in pads):
            return False
    for b in truth.branches:
        geom = LineString(b) if len(b) > 1 else Point(b[0])
        if swept.distance(geom) < (G.stem_margin_mm + slack_mm) * ppm:
            return False
    return True


def _has_room(truth) -> bool:
    """A stretch >= 2 mm of the true peduncle where (a), (b), (c) hold with TOL_MM to spare for
    the stem-aligned gripper at its widest opening (the planner also tries narrower openings and
    approach-angle offsets, so it may find clear grasps elsewhere too)."""
    ppm = truth.px_per_mm
    line = LineString(truth.peduncle)
    sj = np.array([line.project(Point(p)) for p in truth.junctions])
    if len(sj) < 2:
        return False
    run = 0.0
    step = 0.25 * ppm
    hw = 0.5 * G.finger_width_mm * ppm
    for s in np.arange(sj.min(), sj.max(), step):
        ok = np.min(np.abs(sj - s)) >= (G.space_mm + TOL_MM) * ppm
        if ok:
            p = np.asarray(line.interpolate(s).coords[0])
            chord = (np.asarray(line.interpolate(min(s + hw, line.length)).coords[0])
                     - np.asarray(line.interpolate(max(s - hw, 0.0)).coords[0]))
            ok = _clear(_fingers(p, chord / np.linalg.norm(chord), ppm), truth, ppm, TOL_MM)
        run = run + step if ok else 0.0
        if run >= 2.0 * ppm:
            return True
    return False


@pytest.mark.slow
def test_grasps_on_true_features_of_synthetic_trusses():
    truths = [synth.generate_truss(seed, px_per_mm=1.4).truth
              for seed in range(N_TRUSSES)]
    batch = pack_features(truths)
    res = plan_batch(batch, G)
    room = np.array([_has_room(t) for t in truths])
    found = np.asarray(res.found)
    clear = np.asarray(res.winner_clear)
    usable = np.array([bool(np.any(np.asarray(res.caged[i] & res.spaced[i]))) for i in range(len(truths))])
    assert room.sum() >= 0.25 * N_TRUSSES, "too few synthetic trusses with room to test anything"
    assert clear[room].mean() >= 0.99, f"clear grasp on {clear[room].mean():.1%} of trusses with room"
    # every truss with a place satisfying (a) and (b) gets a grasp (clear, or flagged obstructed)
    assert np.array_equal(found, usable) and usable.mean() >= 0.9
    # the smarter planner finds clear grasps well beyond the strict stem-aligned rule
    assert clear.mean() >= room.mean() + 0.2, (clear.mean(), room.mean())
    for i, t in enumerate(truths):
        if not found[i]:
            continue
        g = grasp_from_batch(res, i, t.px_per_mm)
        assert g.extra["clear"] == bool(clear[i])
        ppm = t.px_per_mm
        line = LineString(t.peduncle)
        assert line.distance(Point(g.xy)) < TOL_MM * ppm                       # on the true stem
        s = line.project(Point(g.xy))
        sj = np.array([line.project(Point(p)) for p in t.junctions])
        assert np.any(sj < s) and np.any(sj > s)                                # between junctions
        assert np.min(np.abs(sj - s)) >= (G.space_mm - TOL_MM) * ppm            # L away from them
        n = np.array([math.cos(g.angle), math.sin(g.angle)])
        tangent = np.array([n[1], -n[0]])
        fingers = _fingers(g.xy, tangent, ppm, g.opening_mm)
        if g.extra["clear"]:
            assert _clear(fingers, t, ppm, -TOL_MM)                              # fingers clear
        else:
            assert g.extra["penetration_mm"] >= 0 and "note" in g.extra
    print(f"\nsynthetic trusses: {room.mean():.0%} have room for the stem-aligned widest gripper; "
          f"grasp found on {found.mean():.0%}, clear on {clear.mean():.0%}")
