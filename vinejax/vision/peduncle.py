"""Peduncle detection on the stem skeleton's branch graph (paper § Peduncle Detection, improved).

1. Skeletonise the stem segment and build the branch graph (:mod:`skeleton_graph`): tails,
   junctions (touching junction pixels are one vertex), edges weighted by their length.
2. Prune junction–tail edges shorter than ``prune_tail_mm`` (skeleton spurs), repeatedly, since
   pruning one spur can expose another.
3. Calyxes: a vertex inside a tomato with two or more tails on that tomato is a calyx and those
   tails are its sepals; they are set aside (kept as branches), so the pedicel ends there.
   Vertices within ``calyx_core * r`` of a tomato centre are calyxes too: a path may end in one
   but not run through it.
4. Junctions joined by an edge shorter than ``merge_junction_mm`` become one vertex (a pedicel
   crossing or a thick node skeletonises into several vertices a few px apart).
5. The peduncle is the longest path (sum of edge lengths) that never bends by ``max_bend_deg`` or
   more, searched depth-first from every vertex of the branch graph (so it need not be
   tail-to-tail). Bends compare chords over ``tangent_mm`` before and after a vertex, as angles
   on the circle; a link shorter than that is judged together with the edge after it.
6. Junctions: every tomato hangs from one pedicel, so each tomato gets at most one junction —
   the path vertex whose side branch reaching its calyx leaves the peduncle widest (a sepal
   touching the peduncle reaches the calyx too, but is thin). Side branches reaching no calyx
   count when pedicel-wide and long. Junctions closer than ``merge_junction_mm`` are one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import networkx as nx
import numpy as np
from scipy.linalg import lapack
from skimage.morphology import skeletonize

from vinejax import polyline
from vinejax.vision.params import VisionParams
from vinejax.vision.skeleton_graph import (
    all_edges,
    degree,
    dissolve_degree2,
    edge_pts_from,
    incident,
    merge_vertices,
    skeleton_graph,
)

_MAX_EXPANSIONS = 200_000


@dataclass
class PeduncleResult:
    """Peduncle of one crop, all in crop pixels.

    Attributes:
        path: ``(K, 2)`` peduncle polyline (K = 0 when none was found).
        junctions: ``(J, 2)`` junctions along the path, in path order.
        ends: ``(2, 2)`` first and last path point (``(0, 2)`` without a path).
        branches: other stem polylines (pedicels, sepals), each ``(M, 2)``; skeleton spurs
            shorter than ``prune_tail_mm`` are not stem parts and are left out.
        tails: ``(T, 2)`` tail vertices of the final graph (for plots).
        graph: the final branch graph.
        candidates: ``[(xy, width_mm, tomato)]`` per side branch at a path vertex (diagnostics).
        second_length: longest bent-limited path left once the peduncle's vertices are removed,
            px (long when a second truss touches this one).
        too_complex: the skeleton had more than ``max_skeleton_vertices`` vertices; nothing
            else was searched.
        width_px: median stem width along the path, px; a path wider than
            ``max_stem_width_mm`` is no stem and is not returned.
    """

    path: np.ndarray
    junctions: np.ndarray
    ends: np.ndarray
    branches: list[np.ndarray] = field(default_factory=list)
    tails: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    graph: nx.MultiGraph | None = None
    candidates: list = field(default_factory=list)
    second_length: float = 0.0
    too_complex: bool = False
    width_px: float = 0.0


def _norm(d: np.ndarray) -> np.ndarray:
    """Length of the vectors ``d (..., 2)``: ``(...)``, the values of ``np.linalg.norm(d, axis=-1)``
    without its overhead (it runs on many small arrays here)."""
    x, y = d[..., 0], d[..., 1]
    return np.sqrt(x * x + y * y)


def _cumlen(pts: np.ndarray) -> np.ndarray:
    """:func:`vinejax.polyline.cumulative_length` of a float ``(M, 2)`` polyline, M >= 1: ``(M,)``
    px, the same values (the same operations, without the wrapper's overhead)."""
    d = pts[1:] - pts[:-1]
    return np.concatenate([[0.0], np.cumsum(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))])


def _px(pts: np.ndarray, W: int, H: int) -> np.ndarray:
    """``np.clip(np.round(pts).astype(int), 0, [W - 1, H - 1])``: points ``(..., 2)`` rounded to
    the pixels of a ``(H, W)`` image (np.clip's wrapper costs more than the clipping here)."""
    q = np.round(pts).astype(int)
    return np.minimum(np.maximum(q, 0, out=q), [W - 1, H - 1], out=q)


def _px1(pt: np.ndarray, W: int, H: int) -> tuple[int, int]:
    """:func:`_px` of one point ``(2,)``: Python's round halves to even like np.round."""
    x, y = pt.tolist()
    return min(max(round(x), 0), W - 1), min(max(round(y), 0), H - 1)


def _median(v: np.ndarray) -> float:
    """``float(np.median(v))`` of a non-empty 1-D array of finite values, in its dtype (the
    middle value, or the mean of the middle two), at a fraction of its cost on short arrays."""
    n = len(v)
    s = np.sort(v)
    h = n // 2
    return float(s[h]) if n % 2 else float((s[h - 1] + s[h]) / 2)


def chord_angle(pts: np.ndarray, length_px: float) -> float:
    """Direction (radians) from ``pts[0]`` to the polyline point ``length_px`` further along."""
    cum = polyline.cumulative_length(pts)
    i = int(np.searchsorted(cum, length_px))
    target = pts[min(i, len(pts) - 1)]
    d = target - pts[0]
    return float(np.arctan2(d[1], d[0]))


def remove_calyx_stars(G: nx.MultiGraph, centers: np.ndarray, radii: np.ndarray,
                       inner: float) -> list[np.ndarray]:
    """Set aside the sepal arms of calyxes (in place); returns their polylines.

    A calyx is a vertex inside a tomato (closer than ``inner * r`` to its centre) from which at
    least two tail edges end on the same tomato: the sepals. Removing them turns the calyx into
    the end of its pedicel, so it is no junction. A peduncle junction that merely lies over a
    tomato does not have two tails on it and is left alone.
    """
    removed: list[np.ndarray] = []
    if len(radii) == 0 or G.number_of_nodes() == 0:
        return removed
    # Distance of every vertex to every tomato centre, in radii (vertices do not move here).
    nodes = list(G._node)
    rel_all = _norm(centers[None] - np.array([G._node[n]["xy"] for n in nodes])[:, None]) / radii
    t_all, inside = rel_all.argmin(axis=1), rel_all.min(axis=1) < inner
    for n, t, near in zip(nodes, t_all.tolist(), inside.tolist()):
        if not near or n not in G._adj or degree(G, n) < 3:
            continue
        sepals = [(w, k, d) for w, k, d in incident(G, n)
                  if w != n and degree(G, w) == 1
                  and np.linalg.norm(G._node[w]["xy"] - centers[t]) < 1.05 * radii[t]]
        if len(sepals) < 2:
            continue
        for w, k, d in sepals:
            removed.append(d["pts"])
            G.remove_edge(n, w, k)
            G.remove_node(w)
    dissolve_degree2(G)
    return removed


def prune_spurs(G: nx.MultiGraph, min_len_px: float, keep: set[int]) -> list[np.ndarray]:
    """Repeatedly remove junction–tail edges shorter than ``min_len_px`` whose tail is not in
    ``keep``; dissolves the degree-2 vertices this leaves. Returns the removed polylines."""
    removed = []
    changed = True
    while changed:
        changed = False
        # (a vertex of degree 1 has one neighbour)
        for n in [n for n, nbrs in G._adj.items() if len(nbrs) == 1 and n not in keep and degree(G, n) == 1]:
            if n not in G._adj or degree(G, n) != 1:
                continue
            (j, k, d), = incident(G, n)
            if degree(G, j) >= 3 and d["weight"] < min_len_px:
                removed.append(d["pts"])
                G.remove_edge(n, j, k)
                G.remove_node(n)
                changed = True
        if changed:
            dissolve_degree2(G)
    return removed


def merge_close_junctions(G: nx.MultiGraph, max_len_px: float, protect: set[int]) -> None:
    """Contract junction–junction edges shorter than ``max_len_px`` (in place); vertices in
    ``protect`` are not merged. The shortest such edge first, ties broken by its vertices as
    ``G.edges`` reports them (the one met first first), then its key."""
    pos = {n: i for i, n in enumerate(G._adj)}  # vertex order; removing vertices keeps it

    def short_at(n: int) -> dict:
        return {k: ((n, w) if pos[n] < pos[w] else (w, n)) for w, k, d in incident(G, n)
                if w != n and d["weight"] < max_len_px}

    # The short edges, kept up to date: a contraction changes the edges at its two vertices
    # only, unless dissolving degree-2 vertices changed others (then they are found again).
    short: dict = {}
    for n in G._adj:
        short.update(short_at(n))
    swept = False  # the degree-2 vertices dissolved since the last sweep of the whole graph
    while True:
        cands = [(G._adj[u][v][k]["weight"], u, v, k) for k, (u, v) in short.items()
                 if u not in protect and v not in protect and degree(G, u) >= 3 and degree(G, v) >= 3]
        if not cands:
            return
        _, u, v, k = min(cands)
        n_before = len(G._adj)
        merge_vertices(G, u, v, k)
        # A contraction changes the degree of u alone (to at least 4): after one sweep of the
        # whole graph, the next find nothing to dissolve unless u has degree 2.
        if not swept or degree(G, u) == 2:
            dissolve_degree2(G)
            swept = True
        if len(G._adj) == n_before - 1:
            short = {k2: uv for k2, uv in short.items() if u not in uv and v not in uv}
            short.update(short_at(u))
        else:
            short = {}
            for n in G._adj:
                short.update(short_at(n))


def trailing_angle(pieces: list[np.ndarray], length_px: float) -> float:
    """Direction (radians) of travel at the end of a path given as consecutive polylines: the
    chord from the point ``length_px`` back along the path to its last point."""
    acc = []
    total = 0.0
    for q in reversed(pieces):
        acc.append(q[::-1])
        total += polyline.length(q)
        if total >= length_px:
            break
    back = np.vstack([acc[0]] + [q[1:] for q in acc[1:]])
    return chord_angle(back, length_px) + np.pi if len(back) > 1 else 0.0


def edge_chords(edges: list, tangent_px: float) -> dict:
    """Per edge of ``[(u, v, key, data), ...]``: ``key -> (seg, ahead, back, total)``, its
    segment lengths ``(M - 1,)`` px, the directions (radians) of its chords over ``tangent_px``
    from its first and from its last point (:func:`chord_angle`), and the sum of ``seg``, px
    (to within rounding).

    All edges at once: the cumulative lengths of each edge's first segments (from either end)
    as rows of one array (row-wise cumulative sums add in the same order as one edge's own);
    an edge whose first ``tangent_px`` the rows do not cover is measured on its own."""
    if not edges:
        return {}
    pts_l = [d["pts"] for *_, d in edges]
    n = np.array([len(q) for q in pts_l])
    o = np.cumsum(n) - n
    P = np.concatenate(pts_l)
    dd = P[1:] - P[:-1]
    seg_all = np.sqrt(dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1])   # across edges: unused
    m = n - 1
    E = len(edges)
    zero_below = int(tangent_px > 0)
    K = max(1, min(int(m.max()), int(tangent_px) + 8))
    j = np.arange(K)
    valid = np.tile(j[None, :] < m[:, None], (2, 1))                 # rows: forward, then back
    seg_pad = np.append(seg_all, 0.0)                               # read where a row has ended
    idx = np.concatenate([o[:, None] + j, o[:, None] + m[:, None] - 1 - j])
    cum = np.cumsum(seg_pad[np.where(valid, idx, len(seg_all))], axis=1)
    below = ((cum < tangent_px) & valid).sum(axis=1)
    m2 = np.concatenate([m, m])
    for r in np.flatnonzero((below == K) & (m2 > K)).tolist():  # tangent_px beyond the rows
        e = r % E
        sg = seg_all[o[e]:o[e] + m[e]]
        below[r] = int(np.cumsum(sg if r < E else sg[::-1]).searchsorted(tangent_px))
    first_pt = np.concatenate([o, o + n - 1])
    at = np.minimum(zero_below + below, m2)
    t = P[first_pt + np.repeat([1, -1], E) * at] - P[first_pt]
    ang = np.arctan2(t[:, 1], t[:, 0]).tolist()
    # Approximate sums (the caller compares them with tangent_px allowing for the last bits).
    bounds = np.empty(2 * E, np.int64)
    bounds[0::2], bounds[1::2] = o, o + m
    total = np.where(m > 0, np.add.reduceat(seg_pad, bounds)[0::2], 0.0).tolist()
    res = {}
    for e, (o_e, m_e, (_, _, k, _d)) in enumerate(zip(o.tolist(), m.tolist(), edges)):
        res[k] = (seg_all[o_e:o_e + m_e], ang[e], ang[E + e], total[e])
    return res


def longest_bounded_path(G: nx.MultiGraph, max_bend: float, tangent_px: float,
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
    # them: whether the edge is short of tangent_px (its turn then does not count), and its
    # arrival direction where it is long (the heading at its far end).
    adj = {n: [(w, k, d["weight"], d.get("score", d["weight"]), (k, n), departure[(k, n)],
                inner[(k, n)] if d["weight"] >= tangent_px else 0.0, d["weight"] < tangent_px,
                arrival[(k, n)] if d["weight"] >= tangent_px else None)
               for w, k, d in incident(G, n) if w != n]
           for n in G._node}
    pi = math.pi
    xy = {n: tuple(p["xy"].tolist()) for n, p in G._node.items()}
    # A vertex no path passes through: a terminal, or one whose only edge leads back.
    ends_at = {n: n in terminals or len(a) <= 1 for n, a in adj.items()}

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

    # A run of short edges ahead, as the tuple of its oriented edge keys, decides the same way
    # wherever the search meets it: ``(is_long, approx, n_seg, acc, i, hit, out_dir)``, its
    # segment count, the running sum of its segment lengths (advance), and once it reaches
    # tangent_px (is_long) the direction of its chord over tangent_px.
    runs: dict[tuple, tuple] = {}

    def run_of(keys: tuple) -> tuple:
        """``runs[keys]``, made from ``runs`` of the run without its last edge (met first)."""
        *head, key = keys
        tot, n_seg = total_from[key], len(pts_from[key]) - 1
        res: tuple
        if not head:                          # a short edge begins the run
            res = (False, tot, n_seg, *advance(key, 0.0, 0), None)
        else:
            prev = runs[tuple(head)]
            approx = prev[1] + tot
            if abs(approx - tangent_px) > tol:
                is_long = approx >= tangent_px
            else:
                is_long = float(np.concatenate([seg_from[x] for x in keys]).sum()) >= tangent_px
            # (the run's running sum and count carried on over this edge)
            run = prev[3:6] if prev[5] is not None else advance(key, prev[3], prev[4])
            out_dir = None
            if is_long:
                ahead = [pts_from[x] for x in keys]
                i = min(zero_below + (run[1] if run[2] is None else run[2]), prev[2] + n_seg)
                for x in ahead:
                    if i < len(x):
                        t = x[i] - ahead[0][0]
                        break
                    i -= len(x) - 1
                out_dir = math.atan2(t[1], t[0])
            res = (is_long, approx, prev[2] + n_seg, *run, out_dir)
        runs[keys] = res
        return res

    def dfs(n: int, visited: set[int], path: list, pieces: list, length: float,
            pending: tuple | None, turn: float, arc: float, last_arr: float | None,
            x0: float, y0: float, heading: float | None = None) -> None:
        """Extend ``path`` (at vertex ``n``; ``pieces`` its oriented edge keys) by each edge of
        ``n``. ``pending``: the keys of the run of short edges ahead not judged yet (None: the
        bend at ``n`` is judged now), ``heading`` the path's direction where that run began;
        ``last_arr``: the arrival direction of the path's last edge where it is long (None:
        the path's trailing chord is measured); ``(x0, y0)``: the path's first vertex."""
        nonlocal best, expansions
        expansions += 1
        if pending is None and path:
            value = length
            if straightness_power > 0 and arc > 0:
                x1, y1 = xy[n]
                chord = math.sqrt((x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0))
                value *= min(1.0, chord / arc) ** straightness_power
            if value > best[0]:
                best = (value, list(path))
        if expansions > _MAX_EXPANSIONS or (path and n in terminals):
            return
        if pending is None:
            heading = None if not path else last_arr if last_arr is not None else trailing(pieces)
        for w, k, weight, score, key, dep, inn, short, arr in adj[n]:
            if w in visited:
                continue
            new_turn = turn
            if pending is not None or short:
                keys = (key,) if pending is None else pending + (key,)
                r = runs.get(keys)
                if r is None:
                    r = run_of(keys)
                if r[0]:             # the run ahead reaches tangent_px: the bend is judged
                    nxt = None
                    out_dir = r[6]
                else:
                    nxt = keys
            else:
                nxt = None
                out_dir = dep
            if nxt is None:          # (Python floats throughout)
                bend = 0.0 if heading is None else (out_dir - heading + pi) % two_pi - pi
                new_turn = turn + bend + inn
                if abs(bend) >= max_bend or abs(new_turn) > max_turn:
                    continue
            if ends_at[w]:           # no edge on from w: what dfs(w) does, without the call
                expansions += 1
                if nxt is None:
                    value, arc_w = length + score, arc + weight
                    if straightness_power > 0 and arc_w > 0:
                        x1, y1 = xy[w]
                        chord = math.sqrt((x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0))
                        value *= min(1.0, chord / arc_w) ** straightness_power
                    if value > best[0]:
                        best = (value, [*path, (n, w, k)])
                continue
            visited.add(w)
            path.append((n, w, k))
            pieces.append(key)
            dfs(w, visited, path, pieces, length + score, nxt, new_turn, arc + weight, arr, x0, y0, heading)
            pieces.pop()
            path.pop()
            visited.discard(w)

    for s in G._node:
        dfs(s, {s}, [], [], 0.0, None, 0.0, 0.0, None, *xy[s])
    return best[1]


def score_by_width(G: nx.MultiGraph, dist: np.ndarray, power: float) -> None:
    """Set each edge's ``score``: its length times ``(width / w_ref) ** power``, capped at its
    length, where width is twice the median distance-transform value ``dist`` along it and
    ``w_ref`` the length-weighted 75th percentile of the edges' widths. The peduncle is the
    thickest stem; on a truss whose sepals and pedicels form a dense net, a long path through
    thin ones then no longer outscores it (``power`` 0: plain lengths)."""
    edges = all_edges(G) if power > 0 else []
    if not edges:
        return
    H, W = dist.shape
    lengths = np.array([d["weight"] for *_, d in edges])
    # Median of dist along each edge, all edges at once: their pixels sorted by (edge, value).
    pts = [d["pts"] for *_, d in edges]
    n = np.array([len(q) for q in pts])
    q = _px(np.concatenate(pts), W, H)
    edge = np.repeat(np.arange(len(pts)), n)
    vals = dist[q[:, 1], q[:, 0]]
    srt = vals[np.lexsort((vals, edge))]
    mid = np.cumsum(n) - n + n // 2
    med = np.where(n % 2 == 1, srt[mid], (srt[mid - 1 + (n % 2)] + srt[mid]) / np.asarray(2, srt.dtype))
    widths = 2.0 * med.astype(float)
    order = np.argsort(widths)
    cum = np.cumsum(lengths[order]) / max(lengths.sum(), 1e-9)
    w_ref = max(float(widths[order][min(int(np.searchsorted(cum, 0.75)), len(order) - 1)]), 1e-9)
    factor = np.minimum(1.0, widths / w_ref) ** power
    for (*_, d), f, ln in zip(edges, factor, lengths):
        d["score"] = float(ln * f)


def find_peduncle(stem: np.ndarray, centers: np.ndarray, radii: np.ndarray, px_per_mm: float,
                  p: VisionParams) -> PeduncleResult:
    """Peduncle, junctions and other branches of a stem mask.

    Args:
        stem: uint8/bool (H, W) stem segment of the crop.
        centers: ``(N, 2)`` tomato centres, crop px; radii: ``(N,)`` px.
        px_per_mm: image scale.
    """
    stem_u8 = (np.asarray(stem) > 0).astype(np.uint8)
    # Thinning is local: on the stem's bounding box (grown by a pixel) it gives the same skeleton.
    skel = np.zeros(stem_u8.shape, bool)
    x, y, w, h = cv2.boundingRect(stem_u8)
    if w:
        box = (slice(max(y - 1, 0), y + h + 1), slice(max(x - 1, 0), x + w + 1))
        skel[box] = skeletonize(stem_u8[box] > 0)
    G = skeleton_graph(skel)
    if G.number_of_nodes() > p.max_skeleton_vertices:
        empty = np.zeros((0, 2))
        return PeduncleResult(empty, empty, empty, graph=G, too_complex=True)
    centers = np.asarray(centers, float).reshape(-1, 2)
    radii = np.asarray(radii, float).reshape(-1)
    calyxes = set()
    if len(radii) and G.number_of_nodes():
        nodes = list(G._node)
        xy = np.array([d["xy"] for d in G._node.values()])
        near = _norm(centers[None] - xy[:, None]) < p.calyx_core * radii
        for n in np.asarray(nodes)[near.any(axis=1)].tolist():
            G._node[n]["keep"] = True
            calyxes.add(n)
    # Pruned spurs are skeleton artefacts of a thick stem, not stem parts: they are dropped.
    # Sepals are real (they can block fingers) and stay in the branches.
    prune_spurs(G, p.prune_tail_mm * px_per_mm, keep=calyxes)
    set_aside = remove_calyx_stars(G, centers, radii, p.calyx_factor)
    prune_spurs(G, p.prune_tail_mm * px_per_mm, keep=calyxes)
    merge_close_junctions(G, p.merge_junction_mm * px_per_mm, protect=calyxes)
    calyxes &= set(G.nodes)
    dist = cv2.distanceTransform(stem_u8, cv2.DIST_L2, 3)
    score_by_width(G, dist, p.thin_edge_power)
    chords: dict = {}
    edges = longest_bounded_path(G, np.deg2rad(p.max_bend_deg), p.tangent_mm * px_per_mm, calyxes,
                                 np.deg2rad(p.max_turn_deg), p.straightness_power, chords)
    tails = np.array([G._node[n]["xy"] for n, nbrs in G._adj.items()
                      if len(nbrs) == 1 and degree(G, n) == 1]).reshape(-1, 2)
    if not edges:
        branches = [d["pts"] for *_, d in all_edges(G)] + set_aside
        return PeduncleResult(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), branches, tails, G)
    pieces = [edge_pts_from(G.edges[u, v, k], u) for u, v, k in edges]
    path = np.vstack([pieces[0]] + [q[1:] for q in pieces[1:]])
    path = extend_ends(path, stem_u8, p.tangent_mm * px_per_mm, 15.0 * px_per_mm)
    on_path = {k for _, _, k in edges}
    q = _px(path, stem_u8.shape[1], stem_u8.shape[0])
    width = 2.0 * _median(dist[q[:, 1], q[:, 0]])
    if width > p.max_stem_width_mm * px_per_mm:  # a hand or a board, not a stem
        empty = np.zeros((0, 2))
        return PeduncleResult(empty, empty, empty, graph=G, width_px=width)
    junctions, cand = select_junctions(G, edges, path, centers, radii, dist, px_per_mm, p)
    # A second truss touching this one leaves another long stem once the peduncle is removed.
    # Only parts of the rest with enough stem in them can hold such a path: the search runs
    # on those alone (the same answer, without searching the many short pieces).
    removed = {edges[0][0]} | {v for _, v, _ in edges}
    second_len = 0
    second_px = p.second_stem_mm * px_per_mm
    if _longest_part(G, removed) >= (1.0 - 1e-9) * second_px:
        rest = copy_without(G, removed)
        keep = set()
        for comp in nx.connected_components(rest):
            total = sum(d["weight"] * (1.0 if w == n else 0.5)
                        for n in comp for w, kd in rest._adj[n].items() for d in kd.values())
            if abs(total - second_px) <= 1e-9 * second_px:  # too close to call: NetworkX's sum
                total = rest.subgraph(comp).size(weight="weight")
            if total >= second_px:
                keep |= comp
        if len(keep) < len(rest):  # (a copy of all of it is the same graph)
            rest = copy_of_view(rest.subgraph(keep))
        second = longest_bounded_path(rest, np.deg2rad(p.max_bend_deg), p.tangent_mm * px_per_mm, calyxes,
                                      np.deg2rad(p.max_turn_deg), p.straightness_power, chords) if keep else []
        second_len = sum(rest.edges[u, v, k]["weight"] for u, v, k in second)
    branches = [d["pts"] for _, _, k, d in all_edges(G) if k not in on_path]
    return PeduncleResult(path, junctions, np.array([path[0], path[-1]]), branches + set_aside, tails, G,
                          cand, second_len, width_px=width)


def copy_without(G: nx.MultiGraph, removed: set[int]) -> nx.MultiGraph:
    """``H = G.copy(); H.remove_nodes_from(removed)``: the same graph, its vertices, neighbours
    and edge keys in the same orders (a copy creates each edge where it first meets it, from
    the vertex met first), built by filling its dicts directly instead of edge by edge."""
    H = nx.MultiGraph()
    H.graph.update(G.graph)
    adj, node = H._adj, H._node
    for n, d in G._node.items():
        if n not in removed:
            adj[n] = {}
            node[n] = d.copy()
    for u, nbrs in G._adj.items():
        if u in removed:
            continue
        for v, keydict in nbrs.items():
            if v not in removed and v not in adj[u]:
                kd = adj[u][v] = adj[v][u] = {}
                for key, data in keydict.items():
                    kd[key] = data.copy()
    return H


def copy_of_view(view: nx.MultiGraph) -> nx.MultiGraph:
    """``view.copy()`` of a MultiGraph view (a subgraph): the same graph, its vertices,
    neighbours, keys and edge data in the same orders (the copy adds the vertices in the
    view's order, then each edge where the view's adjacency first meets it), built by filling
    the new graph's dicts directly instead of edge by edge."""
    H = nx.MultiGraph()
    H.graph.update(view.graph)
    adj, node = H._adj, H._node
    for n, d in view.nodes.items():
        adj[n] = {}
        node[n] = d.copy()
    for u, nbrs in view.adj.items():
        for v, keydict in nbrs.items():
            if v not in adj[u]:
                kd = adj[u][v] = adj[v][u] = {}
                for key, data in keydict.items():
                    kd[key] = data.copy()
    return H


def _longest_part(G: nx.MultiGraph, removed: set[int]) -> float:
    """The most edge length (px) in one connected part of ``G`` without the vertices
    ``removed``: when no part holds ``second_stem_mm``, no second stem can be there and the
    search for one is skipped (only then: the sums here may differ from NetworkX's in the
    last bits, which the caller allows for)."""
    adj = G._adj
    seen = set(removed)
    best = 0.0
    for s in adj:
        if s in seen:
            continue
        seen.add(s)
        stack, total = [s], 0.0
        while stack:
            n = stack.pop()
            for w, kd in adj[n].items():
                if w in removed:
                    continue
                if w not in seen:
                    seen.add(w)
                    stack.append(w)
                for d in kd.values():
                    total += 0.5 * d["weight"] if w != n else d["weight"]
        best = max(best, total)
    return best


def clear_of_path(branches: list[np.ndarray], path: np.ndarray, stem: np.ndarray,
                  dist: np.ndarray, px_per_mm: float) -> list[np.ndarray]:
    """Branch polylines without their parts inside the peduncle's own body.

    A pedicel's skeleton starts on the peduncle's centre line, and a thick stem can skeletonise
    into two parallel lines: neither is an obstacle beside the peduncle. Points closer to the
    path than the stem's half width plus 1 mm are cut; pieces shorter than 2 mm are dropped.
    """
    H, W = stem.shape
    line = np.full((H, W), 255, np.uint8)
    cv2.polylines(line, [np.round(path).astype(np.int32)], False, 0, 1)
    to_path = cv2.distanceTransform(line, cv2.DIST_L2, 3)
    q = np.clip(np.round(path).astype(int), 0, [W - 1, H - 1])
    half = float(np.median(dist[q[:, 1], q[:, 0]])) + 1.0 * px_per_mm
    out = []
    for b in branches:
        bi = np.clip(np.round(b).astype(int), 0, [W - 1, H - 1])
        keep = to_path[bi[:, 1], bi[:, 0]] > half
        # Split into runs of kept points.
        edges = np.flatnonzero(np.diff(np.r_[0, keep.astype(int), 0]))
        for s, e in zip(edges[::2], edges[1::2]):
            piece = b[s:e]
            if polyline.length(piece) >= 2.0 * px_per_mm:
                out.append(piece)
    return out


def extend_ends(path: np.ndarray, stem: np.ndarray, tangent_px: float, max_px: float) -> np.ndarray:
    """The path with both ends carried on, straight along their end direction, to where the stem
    mask stops (at most ``max_px``): a skeleton stops about half a stem width short of a tip, and
    pruning a forked tip shortens it more."""
    H, W = stem.shape

    def march(p_end: np.ndarray, direction: float) -> np.ndarray | None:
        u = np.array([np.cos(direction), np.sin(direction)])
        # Every step's point at once; the last one before the first step off the image or stem.
        pts = p_end + np.arange(1.0, max_px, 1.0)[:, None] * u
        x, y = np.round(pts).astype(int).T
        ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
        ok[ok] = stem[y[ok], x[ok]] != 0
        n_ok = len(ok) if ok.all() else int(np.argmin(ok))
        return pts[n_ok - 1] if n_ok else None

    def outward(pts: np.ndarray) -> float:
        """``trailing_angle([pts[::-1]], tangent_px)``: chord_angle(pts, tangent_px) + pi, its
        cumulative lengths over a prefix of ``pts`` that reaches ``tangent_px`` (the same
        running sums) rather than the whole path."""
        k = min(len(pts), int(tangent_px) + 16)
        i = int(_cumlen(pts[:k]).searchsorted(tangent_px))
        if i >= k and k < len(pts):
            i = int(_cumlen(pts).searchsorted(tangent_px))
        d = pts[min(i, len(pts) - 1)] - pts[0]
        return float(np.arctan2(d[1], d[0])) + np.pi

    if len(path) < 2:
        return path
    head = march(path[0], outward(path))
    tail = march(path[-1], outward(path[::-1]))
    parts = ([head[None]] if head is not None else []) + [path] + ([tail[None]] if tail is not None else [])
    return np.vstack(parts)


def select_junctions(G: nx.MultiGraph, edges: list, path: np.ndarray, centers: np.ndarray,
                     radii: np.ndarray, dist: np.ndarray, px_per_mm: float,
                     p: VisionParams) -> tuple[np.ndarray, list]:
    """Junctions among the path's interior vertices, ``(J, 2)`` px in path order.

    Every tomato hangs from one pedicel, so each tomato gets at most one junction: of the path
    vertices whose side branches reach its calyx (a sepal touching the peduncle reaches it too),
    the one whose branch leaves widest (a pedicel is as thick as a stem, a sepal tip is thin).
    A tomato whose calyx the peduncle itself reaches (the truss's last tomato) gets none. A side
    branch reaching no calyx counts if it is pedicel-wide and not a loop back to the path.
    Junctions closer than ``merge_junction_mm`` become one (two pedicels from one point).
    Returns the junctions and, for diagnostics, ``[(xy, width_mm, tomato or -1)]`` per candidate.
    """
    path_nodes = {edges[0][0]} | {v for _, v, _ in edges}
    interior = [v for _, v, _ in edges[:-1]]
    reach = p.calyx_reach * radii

    on_path = {k for _, _, k in edges}
    # Per edge key off the path, the tomatoes whose calyx it reaches: all edges at once (a
    # branch beyond a vertex is reached from several).
    hits_of: dict = {}
    if len(radii):
        off_path = [(k, d["pts"]) for _, _, k, d in all_edges(G) if k not in on_path]
        if off_path:
            n_pts = np.array([len(q) for _, q in off_path])
            d_all = _norm(np.concatenate([q for _, q in off_path])[:, None, :] - centers[None])
            near = np.minimum.reduceat(d_all, np.cumsum(n_pts) - n_pts, axis=0) < reach
            found: list[list[int]] = [[] for _ in off_path]
            for e, t in zip(*(ix.tolist() for ix in np.nonzero(near))):
                found[e].append(t)
            hits_of = {k: frozenset(f) for (k, _), f in zip(off_path, found)}

    def calyx_hits(key, pts: np.ndarray) -> set[int]:
        return set(hits_of[key]) if len(radii) else set()

    if len(radii):  # tomatoes whose calyx the peduncle itself runs into
        d_path = _norm(path[:, None, :] - centers[None]).min(0)
        terminal_tomatoes = {int(t) for t in np.nonzero(d_path < p.calyx_core * radii)[0]}
    else:
        terminal_tomatoes = set()
    per_tomato: dict[int, tuple[float, int]] = {}
    free: list[int] = []
    cand = []
    branch_of: dict[int, np.ndarray] = {}
    sides = [(n, w, k, d) for n in interior for w, k, d in incident(G, n) if w != n and k not in on_path]
    widths = branch_widths([edge_pts_from(d, n) for n, _, _, d in sides], dist, px_per_mm)
    for (n, w, k, d), width_px in zip(sides, widths):
        hits = calyx_hits(k, d["pts"])
        reach_len = d["weight"]
        if w not in path_nodes:  # follow the branch beyond its first vertex, off the path
            seen, stack, seen_edges = {w}, [w], {k}
            while stack:
                x = stack.pop()
                for y, k2, d2 in incident(G, x):
                    if k2 in seen_edges or k2 in on_path:
                        continue
                    seen_edges.add(k2)
                    hits |= calyx_hits(k2, d2["pts"])
                    reach_len += d2["weight"]
                    if y not in seen and y not in path_nodes:
                        seen.add(y)
                        stack.append(y)
        width = width_px / px_per_mm
        hits -= terminal_tomatoes
        for t in hits:
            if width > per_tomato.get(t, (-1.0, -1))[0]:
                per_tomato[t] = (width, n)
                branch_of[n] = edge_pts_from(d, n)
        if not hits and w not in path_nodes and width >= p.min_pedicel_width_mm \
                and reach_len >= p.prune_tail_mm * px_per_mm:
            free.append(n)
            branch_of.setdefault(n, edge_pts_from(d, n))
        cand.append((G._node[n]["xy"], width, min(hits) if hits else -1))
    chosen = {n for _, n in per_tomato.values()} | set(free)
    order = [n for n in interior if n in chosen]
    seg_len = _norm(path[1:] - path[:-1])
    xy = [branch_meets_path(G._node[n]["xy"], branch_of[n], path, dist, px_per_mm, seg_len)
          if p.refine_junctions and n in branch_of else G._node[n]["xy"] for n in order]
    merged: list[list[np.ndarray]] = []
    for q in xy:
        if merged and np.linalg.norm(q - np.mean(merged[-1], axis=0)) < p.merge_junction_mm * px_per_mm:
            merged[-1].append(q)
        else:
            merged.append([q])
    return np.array([np.mean(m, axis=0) for m in merged]).reshape(-1, 2), cand


def branch_meets_path(vertex: np.ndarray, branch: np.ndarray, path: np.ndarray, dist: np.ndarray,
                      px_per_mm: float, seg_len: np.ndarray | None = None) -> np.ndarray:
    """Where a side branch's centre line, carried straight on, crosses the peduncle polyline.

    The skeleton's junction vertex is pulled towards the branch side of the stem; the branch
    beyond the peduncle's body (from its half width + 2 mm, over 8 mm) gives a line whose
    intersection with the path is the junction as one would mark it. The vertex is kept when
    the line is degenerate or the crossing lies more than 1.5 stem widths (at least 4 mm) away.
    ``seg_len``: the path's segment lengths ``(K - 1,)`` px, when known.
    """
    H, W = dist.shape
    x0, y0 = _px1(vertex, W, H)
    half = float(dist[y0, x0])
    # The points from half + 2 mm to half + 10 mm along the branch: one run, its arc length
    # rising (np.mean's sum and division, without its wrapper).
    s = _cumlen(branch)
    i0, i1 = s.searchsorted(half + 2.0 * px_per_mm), s.searchsorted(half + 10.0 * px_per_mm, "right")
    if i1 - i0 < 3:
        return vertex
    pts = branch[i0:i1]
    c = np.add.reduce(pts, axis=0) / len(pts)
    u = _first_right_singular_vector(pts - c)  # branch direction
    # Intersect the line c + t u with each path segment a + s (b - a), 0 <= s <= 1: those
    # segments alone that a crossing within the distance kept below can lie on (an end within
    # that distance plus the segment's length; the nearest crossing is the same).
    reach = max(3.0 * half, 4.0 * px_per_mm)
    if seg_len is None:
        seg_len = _norm(path[1:] - path[:-1])
    dv = _norm(path - vertex)
    near = np.flatnonzero(np.minimum(dv[:-1], dv[1:]) <= reach + seg_len + 1e-6)
    a, b = path[near], path[near + 1]
    e = b - a
    den = u[0] * e[:, 1] - u[1] * e[:, 0]
    ok = np.abs(den) > 1e-9
    if not ok.any():
        return vertex
    w = a - c
    t = np.where(ok, (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / np.where(ok, den, 1), np.inf)
    sp = np.where(ok, (w[:, 0] * u[1] - w[:, 1] * u[0]) / np.where(ok, den, 1), -1)
    hit = ok & (sp >= 0) & (sp <= 1)
    if not hit.any():
        return vertex
    pts_hit = c + t[hit, None] * u
    q = pts_hit[np.argmin(_norm(pts_hit - vertex))]
    return q if np.linalg.norm(q - vertex) <= reach else vertex


def _first_right_singular_vector(a: np.ndarray) -> np.ndarray:
    """``np.linalg.svd(a, full_matrices=False)[2][0]`` of a float64 ``(M, 2)`` array: the same
    LAPACK driver (``gesdd``, thin U and V) called directly, without NumPy's wrapper (three
    times faster on the few points of a branch; NumPy's own call where it reports a failure)."""
    _, _, vt, info = lapack.dgesdd(a, compute_uv=1, full_matrices=0)
    return vt[0] if info == 0 else np.linalg.svd(a, full_matrices=False)[2][0]


def branch_widths(branches: list[np.ndarray], dist: np.ndarray, px_per_mm: float) -> list[float]:
    """:func:`branch_width` of each polyline ``(M_i, 2)`` of ``branches``, px, all at once (the
    same values: each branch's cumulative lengths a row of one array, added in its order; the
    medians of the distance values sorted per branch)."""
    if not branches:
        return []
    H, W = dist.shape
    n = np.array([len(b) for b in branches])
    o = np.cumsum(n) - n
    P = np.concatenate(branches)
    q0 = _px(P[o], W, H)
    start = dist[q0[:, 1], q0[:, 0]].astype(float) + 1.0 * px_per_mm
    dd = P[1:] - P[:-1]
    seg = np.append(np.sqrt(dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1]), 0.0)
    j = np.arange(int(n.max()))
    valid = j[None, :] < n[:, None]
    # Row i: 0, then branch i's segment lengths (0 where the row has ended), summed along.
    rows = np.where((j[None, :] >= 1) & valid, seg[np.minimum(o[:, None] + j[None, :] - 1, len(seg) - 1)], 0.0)
    s = np.cumsum(rows, axis=1)
    i0 = ((s < start[:, None]) & valid).sum(axis=1)
    i1 = ((s <= start[:, None] + 4.0 * px_per_mm) & valid).sum(axis=1)
    empty = i1 <= i0
    if empty.any():
        half = 0.5 * s[np.arange(len(n)), n - 1]
        i0 = np.where(empty, ((s < half[:, None]) & valid).sum(axis=1), i0)
        i1 = np.where(empty, n, i1)
    k = i1 - i0
    idx = np.repeat(o + i0 - np.cumsum(k) + k, k) + np.arange(int(k.sum()))
    q = _px(P[idx], W, H)
    vals = dist[q[:, 1], q[:, 0]]
    b = np.repeat(np.arange(len(n)), k)
    srt = vals[np.lexsort((vals, b))]
    mid = np.cumsum(k) - k + k // 2
    med = np.where(k % 2 == 1, srt[mid], (srt[mid - 1 + (k % 2)] + srt[mid]) / np.asarray(2, srt.dtype))
    return (2.0 * med.astype(float)).tolist()


def branch_width(pts: np.ndarray, dist: np.ndarray, px_per_mm: float) -> float:
    """Width (px) of a branch where it leaves a vertex: twice the median distance-transform value
    along ``pts`` (starting at the vertex) over 4 mm, beginning 1 mm beyond the vertex's own
    half width (so the peduncle's thickness is not measured)."""
    H, W = dist.shape
    x0, y0 = _px1(pts[0], W, H)
    start = float(dist[y0, x0]) + 1.0 * px_per_mm
    s = _cumlen(pts)  # rising: the points between two arc lengths are one run
    i0, i1 = int(s.searchsorted(start)), int(s.searchsorted(start + 4.0 * px_per_mm, "right"))
    if i1 <= i0:
        i0, i1 = int(s.searchsorted(0.5 * s[-1])), len(s)
    q = _px(pts[i0:i1], W, H)
    return 2.0 * _median(dist[q[:, 1], q[:, 0]])


