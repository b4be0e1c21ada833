"""The peduncle path search as first written (tests only): every expansion measures the
heading and the run of short edges ahead anew. ``vinejax.vision.peduncle.longest_bounded_path``
must find the same path, expansion for expansion (``MAX_EXPANSIONS`` caps both)."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from vinejax.vision.peduncle import edge_chords
from vinejax.vision.skeleton_graph import all_edges, incident

MAX_EXPANSIONS = 200_000


def reference_longest_bounded_path(G: nx.MultiGraph, max_bend: float, tangent_px: float,
                         terminals: set[int], max_turn: float = np.inf,
                         straightness_power: float = 0.0,
                         chords: dict | None = None) -> list[tuple[int, int, int]]:
    """Longest path of ``G`` with every bend < ``max_bend`` (radians) and a net turn (the sum of
    its signed bends) within ``±max_turn``, so it never doubles back, as oriented edges
    ``[(u, v, key), ...]``. Vertices are used at most once; ``terminals`` may end a path but
    not be passed through. Depth-first search from every vertex over the branch graph. A path's
    length is the sum of its edges' ``score`` (their ``weight``, px, where none is set), times
    ``(chord / arc length) ** straightness_power`` (a zigzag through a dense net of pedicels is
    long but not the peduncle).

    The bend at a vertex compares the chord over the last ``tangent_px`` of the path with the
    chord over the next ``tangent_px`` ahead. When the next edge is shorter than that (a
    junction cluster the skeleton split into vertices a few px apart), the check waits for the
    edge after it, so the short link's own direction, which says nothing about the stem, is
    never used; a path may not end on such an unchecked link.

    ``chords``: :func:`edge_chords` of (some of) the edges with this ``tangent_px``, filled in
    for the others (a later search over part of the same graph reuses it).
    """
    best: tuple[float, list] = (0.0, [])
    expansions = 0
    two_pi = 2.0 * np.pi
    # Per oriented edge (key, start vertex): its polyline, segment lengths, and the chord
    # directions at its start and end; per vertex its edges. A path ahead made of several
    # short edges is measured from their segments, never re-measured pixel by pixel.
    pts_from, seg_from, departure, arrival = {}, {}, {}, {}
    edges = all_edges(G)
    chords = {} if chords is None else chords
    chords.update(edge_chords([e for e in edges if e[2] not in chords], tangent_px))

    # The index of the point ``tangent_px`` along a polyline with segment lengths ``seg``: the
    # number of its cumulative lengths (0, seg[0], seg[0] + seg[1], ...) below ``tangent_px``.
    zero_below = int(tangent_px > 0)

    def chord_of_parts(parts: list, seg: np.ndarray) -> float:
        """:func:`chord_angle` over ``tangent_px`` of the polyline ``parts[0]``, ``parts[1][1:]``,
        ... (consecutive pieces sharing their end points) whose segment lengths are ``seg``,
        without joining them."""
        i = min(zero_below + int(np.cumsum(seg).searchsorted(tangent_px)), len(seg))
        for q in parts:
            if i < len(q):
                t = q[i] - parts[0][0]
                return float(np.arctan2(t[1], t[0]))
            i -= len(q) - 1
        raise AssertionError("segment lengths and pieces disagree")

    total_from = {}
    for u, v, k, d in edges:
        pts = d["pts"]
        seg, ahead, back, total = chords[k]
        for a in (u, v):
            fwd = d["ends"][0] == a
            key = (k, a)
            pts_from[key], seg_from[key] = (pts, seg) if fwd else (pts[::-1], seg[::-1])
            total_from[key] = total
            departure[key], arrival[key] = (ahead, back + np.pi) if fwd else (back, ahead + np.pi)
    # The turn inside an edge: from its departure to its arrival direction (signed).
    inner = {key: float((arrival[key] - departure[key] + np.pi) % two_pi - np.pi) for key in departure}
    # Per vertex its edges (self-loops never extend a path), with what the search asks of
    # them: whether the edge is short of tangent_px (its turn then does not count).
    adj = {n: [(w, k, d["weight"], d.get("score", d["weight"]), pts_from[(k, n)], (k, n),
                departure[(k, n)], inner[(k, n)] if d["weight"] >= tangent_px else 0.0,
                total_from[(k, n)], len(d["pts"]) - 1, d["weight"] < tangent_px)
               for w, k, d in incident(G, n) if w != n]
           for n in G._node}
    pi = math.pi
    xy = {n: tuple(p["xy"].tolist()) for n, p in G._node.items()}
    weight_of = {k: d["weight"] for _, _, k, d in edges}

    len_from: dict[tuple, float] = {}

    def length_from(key: tuple) -> float:
        """Sum of the oriented edge's segment lengths, px, summed in that orientation."""
        if key not in len_from:
            len_from[key] = float(seg_from[key].sum()) if len(pts_from[key]) > 1 else 0.0
        return len_from[key]

    seg_list: dict[tuple, list] = {}

    def advance(key: tuple, acc: float, i: int) -> tuple[float, int, int | None]:
        """The running sum ``acc`` of ``i`` segment lengths carried on over the oriented edge
        ``key``'s: ``(acc, i, hit)``, ``hit`` the number of lengths summed before the sum first
        reached ``tangent_px`` (None if it did not). Over a run of edges from ``(0.0, 0)``, the
        hit is ``np.cumsum(seg).searchsorted(tangent_px)`` of their segments joined: the same
        sums, added one by one in order, and nothing is joined."""
        sl = seg_list.get(key)
        if sl is None:
            sl = seg_list[key] = seg_from[key].tolist()
        for x in sl:
            acc += x
            if acc >= tangent_px:
                return acc, i, i
            i += 1
        return acc, i, None

    trailing_of: dict[tuple, float] = {}  # the search meets the same path ends many times

    def trailing(keys: list) -> float:
        """:func:`trailing_angle` of the path made of the oriented edges ``keys``."""
        rev, total = [], 0.0
        for key in reversed(keys):
            rev.append(key)
            total += length_from(key)
            if total >= tangent_px:
                break
        end = tuple(rev)
        if end not in trailing_of:
            seg = np.concatenate([seg_from[key][::-1] for key in rev])
            trailing_of[end] = (chord_of_parts([pts_from[key][::-1] for key in rev], seg) + np.pi
                                if len(seg) else 0.0)
        return trailing_of[end]

    # A run of short edges ahead is judged when it reaches ``tangent_px``: as the sum of its
    # segment lengths joined (a pairwise sum); the sum of its edges' own sums, which differs
    # from that in the last bits, decides unless the two are that close to ``tangent_px``.
    tol = 1e-9 * max(tangent_px, 1.0)

    def dfs(n: int, visited: set[int], path: list, pieces: list, length: float,
            pending: tuple | None, turn: float = 0.0,
            arc: float = 0.0) -> None:
        nonlocal best, expansions
        expansions += 1
        if pending is None and path:
            value = length
            if straightness_power > 0 and arc > 0:
                (x1, y1), (x0, y0) = xy[n], xy[path[0][0]]
                chord = math.sqrt((x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0))
                value *= min(1.0, chord / arc) ** straightness_power
            if value > best[0]:
                best = (value, list(path))
        if expansions > MAX_EXPANSIONS or (path and n in terminals):
            return
        heading_here = None
        if pending is None and path:
            u0, _, k0 = path[-1]
            long_last = weight_of[k0] >= tangent_px
            heading_here = arrival[(k0, u0)] if long_last else trailing(pieces)
        for w, k, weight, score, q, key, dep, inn, tot, n_seg, short in adj[n]:
            if w in visited:
                continue
            nxt, new_turn = None, turn
            if pending is None:
                heading = heading_here
                if short:
                    nxt = ([q], [key], heading, tot, n_seg, *advance(key, 0.0, 0))
                out_dir = dep
            else:  # ahead: the pending pieces, then this edge
                ahead, keys, heading = pending[0] + [q], pending[1] + [key], pending[2]
                approx = pending[3] + tot
                if abs(approx - tangent_px) > tol:
                    is_long = approx >= tangent_px
                else:
                    is_long = float(np.concatenate([seg_from[x] for x in keys]).sum()) >= tangent_px
                # (the pending run's running sum and count carried on over this edge)
                run = pending[5:] if pending[7] is not None else advance(key, pending[5], pending[6])
                if not is_long:
                    nxt = (ahead, keys, heading, approx, pending[4] + n_seg, *run)
                else:
                    i = min(zero_below + (run[1] if run[2] is None else run[2]), pending[4] + n_seg)
                    for x in ahead:
                        if i < len(x):
                            t = x[i] - ahead[0][0]
                            break
                        i -= len(x) - 1
                    out_dir = math.atan2(t[1], t[0])
            if nxt is None:  # (Python floats throughout)
                bend = 0.0 if heading is None else (out_dir - heading + pi) % two_pi - pi
                new_turn = turn + bend + inn
                if abs(bend) >= max_bend or abs(new_turn) > max_turn:
                    continue
            visited.add(w)
            path.append((n, w, k))
            pieces.append(key)
            dfs(w, visited, path, pieces, length + score, nxt, new_turn, arc + weight)
            pieces.pop()
            path.pop()
            visited.discard(w)

    for s in G._node:
        dfs(s, {s}, [], [], 0.0, None)
    return best[1]
