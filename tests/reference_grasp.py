"""Plain NumPy reference of the grasp core, one truss at a time, written the obvious way.

Used by the tests (the JAX core must agree with it) and as the benchmark baseline. It consumes a
truss as :meth:`TrussBatch.truss` gives it (padding removed, float64) and loops over the candidates;
its geometric tests are written independently of :mod:`vinejax.geometry.candidates`: footprint
corners in image coordinates, Liang-Barsky clipping for stem segments.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vinejax.geometry.gripper import GripperParams, effective_tomato_radius


def reference_com(centers: np.ndarray, radii: np.ndarray) -> np.ndarray | None:
    """``Σ r³ c / Σ r³`` for ``centers (N, 2)``, ``radii (N,)``; None without tomatoes."""
    if len(radii) == 0:
        return None
    total = np.zeros(2)
    weight = 0.0
    for c, r in zip(centers, radii):
        total += r ** 3 * np.asarray(c, float)
        weight += r ** 3
    return total / weight


def _point_at(poly: np.ndarray, step: float, s: float) -> np.ndarray:
    arc = step * np.arange(len(poly))
    return np.array([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])])


def _segment_hits_box(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Liang-Barsky: does segment p0-p1 meet the box [lo, hi] (local coordinates)?"""
    t0, t1 = 0.0, 1.0
    d = p1 - p0
    for axis in range(2):
        if d[axis] == 0.0:
            if p0[axis] < lo[axis] or p0[axis] > hi[axis]:
                return False
            continue
        ta = (lo[axis] - p0[axis]) / d[axis]
        tb = (hi[axis] - p0[axis]) / d[axis]
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def _box_signed_distance(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Signed distance of point q to the box [lo, hi]: outside > 0, inside -(depth to the
    nearest edge)."""
    nearest = np.clip(q, lo, hi)
    if np.any(nearest != q):
        return float(np.hypot(*(q - nearest)))
    return -float(min(q[0] - lo[0], hi[0] - q[0], q[1] - lo[1], hi[1] - q[1]))


def reference_variants(g: GripperParams) -> list[tuple[float, float]]:
    """(opening mm, approach-angle offset rad) of the gripper variants, in order of preference:
    openings from ``opening_mm`` down to ``min_opening_mm`` in 4 steps, each with offsets
    0, +step, -step, +2 step, -2 step."""
    out = []
    for k in range(4):
        opening = g.opening_mm - k / 3.0 * (g.opening_mm - g.min_opening_mm)
        for m in (0, 1, -1, 2, -2):
            out.append((opening, math.radians(m * g.angle_step_deg)))
    return out


def _variant_clearance(p, tangent, opening, offset, centers, radii, segments, g, ppm):
    """(clear, penetration px) of one gripper variant at grasp point p."""
    c, sn = math.cos(offset), math.sin(offset)
    t = np.array([tangent[0] * c - tangent[1] * sn, tangent[0] * sn + tangent[1] * c])
    normal = np.array([-t[1], t[0]])
    to_local = np.stack([t, normal])                  # rows: along, across
    half_w = 0.5 * g.finger_width_mm * ppm
    inner = 0.5 * opening * ppm
    outer = inner + g.finger_thickness_mm * ppm
    m = g.stem_margin_mm * ppm
    clear, pen = True, -math.inf
    for side in (1.0, -1.0):
        lo = np.array([-half_w, inner]) if side > 0 else np.array([-half_w, -outer])
        hi = np.array([half_w, outer]) if side > 0 else np.array([half_w, -inner])
        for cen, r in zip(centers, radii):
            reach = effective_tomato_radius(r, g.finger_depth_mm * ppm) + g.tomato_margin_mm * ppm
            depth = reach - _box_signed_distance(to_local @ (cen - p), lo, hi)
            pen = max(pen, depth)
            if depth > 0:
                clear = False
    # Stem segments against the region swept by the closing fingers (both fingers and the gap).
    lo, hi = np.array([-half_w, -outer]), np.array([half_w, outer])
    for a, b in segments:
        la, lb = to_local @ (a - p), to_local @ (b - p)
        if _segment_hits_box(la, lb, lo - m, hi + m):
            clear = False
        for q in (la, lb, 0.5 * (la + lb)):
            pen = max(pen, m - _box_signed_distance(q, lo, hi))
    return clear, (0.0 if clear else max(pen, 0.0))


def reference_plan(truss: dict[str, Any], gripper: GripperParams | None = None) -> dict[str, Any]:
    """Score every candidate of one truss and pick the winner.

    Args:
        truss: ``TrussBatch.truss(i)``: centers (N, 2), radii (N,), peduncle (K, 2), peduncle_step,
            junction_s (J,), segments (S, 2, 2), px_per_mm, n_candidates (all px).
        gripper: mm; default :meth:`GripperParams.default`.

    Returns:
        dict with found, reason, xy (2,), angle, s, index, com, distance and the per-candidate
        arrays cand_xy (C, 2), cand_s, cand_angle, caged, spaced, clear, feasible, cand_distance,
        cand_valid, cand_penetration (mm), cand_opening (mm), cand_offset (rad) (geometry only on
        valid candidates); winner_clear, penetration, opening, offset for the winner.
    """
    g = gripper or GripperParams.default()
    ppm = truss["px_per_mm"]
    centers, radii = truss["centers"], truss["radii"]
    poly, step, js = truss["peduncle"], truss["peduncle_step"], np.sort(truss["junction_s"])
    segments, c = truss["segments"], truss["n_candidates"]
    half_w = 0.5 * g.finger_width_mm * ppm
    com = reference_com(centers, radii)
    has_ped = len(poly) >= 2 and step > 0
    has_pair = has_ped and len(js) >= 2
    s_lo, s_hi = (js[0], js[-1]) if has_pair else (0.0, 0.0)
    length = step * (len(poly) - 1) if has_ped else 0.0
    out = {k: np.zeros(c, bool) for k in ("caged", "spaced", "clear", "feasible", "cand_valid")}
    out.update(cand_xy=np.zeros((c, 2)), cand_s=np.zeros(c), cand_angle=np.zeros(c),
               cand_distance=np.zeros(c), cand_penetration=np.zeros(c), cand_opening=np.zeros(c),
               cand_offset=np.zeros(c))
    variants = reference_variants(g)
    # Candidates: 1 mm apart inside each window [s_j + L, s_{j+1} - L], centred, in order.
    spacing = truss["candidate_spacing_mm"] * ppm
    positions = []
    if has_pair:
        for j in range(len(js) - 1):
            lo, hi = js[j] + g.space_mm * ppm, js[j + 1] - g.space_mm * ppm
            if hi < lo:
                continue
            n = int(math.floor((hi - lo) / spacing)) + 1
            margin = 0.5 * ((hi - lo) - (n - 1) * spacing)
            positions.extend(lo + margin + k * spacing for k in range(n))
    out["needed"] = len(positions)
    for i in range(c):
        if i >= len(positions):        # padding: no candidate
            out["cand_s"][i] = s_lo
            continue
        s = positions[i]
        out["cand_s"][i] = s
        out["cand_valid"][i] = True
        p = _point_at(poly, step, s)
        chord = _point_at(poly, step, min(s + half_w, length)) - _point_at(poly, step, max(s - half_w, 0.0))
        n = np.hypot(*chord)
        tangent = chord / n if n > 0 else np.array([1.0, 0.0])
        normal = np.array([-tangent[1], tangent[0]])
        angle = math.atan2(normal[1], normal[0])
        while angle > math.pi / 2:
            angle -= math.pi
        while angle <= -math.pi / 2:
            angle += math.pi
        out["cand_xy"][i], out["cand_angle"][i] = p, angle
        out["cand_distance"][i] = np.hypot(*(p - com)) if com is not None else 0.0
        caged = has_pair and bool(np.any(js < s)) and bool(np.any(js > s))
        spaced = has_pair and bool(np.min(np.abs(js - s)) >= g.space_mm * ppm)
        # Clearance per gripper variant: the first clear one in order of preference, else the
        # least obstructed (first among equals).
        scored = [_variant_clearance(p, tangent, o, a, centers, radii, segments, g, ppm) + (o, a)
                  for o, a in variants]
        clear_ones = [v for v in scored if v[0]]
        best = clear_ones[0] if clear_ones else min(scored, key=lambda v: v[1])
        clear, pen, opening, offset = best
        angle = angle + offset
        while angle > math.pi / 2:
            angle -= math.pi
        while angle <= -math.pi / 2:
            angle += math.pi
        out["cand_angle"][i] = angle
        out["cand_penetration"][i], out["cand_opening"][i], out["cand_offset"][i] = pen / ppm, opening, offset
        out["caged"][i], out["spaced"][i], out["clear"][i] = caged, spaced, clear
        out["feasible"][i] = caged and spaced and clear and com is not None
    usable = out["caged"] & out["spaced"] & (com is not None)
    # Lexicographic choice: a clear candidate closest to the CoM; else the least-obstructed
    # usable one within the penetration cap (closest to the CoM among equal penetrations).
    best = None
    for i in range(c):
        if out["feasible"][i] and (best is None or out["cand_distance"][i] < out["cand_distance"][best]):
            best = i
    clear_found = best is not None
    if best is None and g.max_penetration_mm > 0:
        for i in range(c):
            if not usable[i] or out["cand_penetration"][i] > g.max_penetration_mm:
                continue
            key = (out["cand_penetration"][i], out["cand_distance"][i])
            if best is None or key < (out["cand_penetration"][best], out["cand_distance"][best]):
                best = i
    found = best is not None
    reason = ""
    if com is None:
        reason = "no_tomatoes"
    elif not has_ped:
        reason = "no_peduncle"
    elif not has_pair:
        reason = "no_junction_pair"
    elif not np.any(out["caged"] & out["spaced"]):
        reason = "no_space"
    elif not found:
        reason = "no_clear_candidate"
    out.update(found=found, reason=reason, com=com, index=best, winner_clear=clear_found)
    out["xy"] = out["cand_xy"][best] if found else np.zeros(2)
    out["angle"] = float(out["cand_angle"][best]) if found else 0.0
    out["s"] = float(out["cand_s"][best]) if found else 0.0
    out["distance"] = float(out["cand_distance"][best]) if found else math.inf
    out["penetration"] = float(out["cand_penetration"][best]) if found else 0.0
    out["opening"] = float(out["cand_opening"][best]) if found else 0.0
    out["offset"] = float(out["cand_offset"][best]) if found else 0.0
    return out
