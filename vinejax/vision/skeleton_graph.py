"""A skeleton as a branch graph: vertices are tails (degree 1) and junctions (degree >= 3),
edges are the skeleton branches between them, each with its pixel polyline and its length.

Built by walking the one-pixel-wide skeleton once; a cluster of touching junction pixels
becomes one vertex (at the cluster's mean), and vertices of degree 2 (staircase corners of the
skeleton) are dissolved into the edge through them. The graph is a ``networkx.MultiGraph``
(two branches may join the same two vertices); edge data: ``pts`` ``(M, 2)`` float px ordered
from the edge's first to its second vertex as stored in ``ends`` (u, v), and ``weight`` = length
along the polyline, px. Vertex data: ``xy`` ``(2,)`` px.
"""

from __future__ import annotations

import itertools

import cv2
import networkx as nx
import numpy as np

from vinejax import polyline

_OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def polyline_length(pts: np.ndarray, step: int = 4) -> float:
    """Length of a ``(M, 2)`` pixel chain, px, measured through every ``step``-th pixel: the
    8-connected staircase itself overestimates oblique lengths by up to 8 %."""
    if len(pts) < 2:
        return 0.0
    idx = np.unique(np.r_[np.arange(0, len(pts), step), len(pts) - 1])
    return polyline.length(pts[idx])


def _neighbour_count(skel: np.ndarray) -> np.ndarray:
    k = np.ones((3, 3), np.float32)
    k[1, 1] = 0
    return cv2.filter2D(skel.astype(np.float32), -1, k, borderType=cv2.BORDER_CONSTANT).astype(np.int32) * skel


_edge_ids = itertools.count()


def skeleton_graph(skel: np.ndarray) -> nx.MultiGraph:
    """Branch graph of a boolean / {0,1} skeleton image ``(H, W)`` (see module docstring)."""
    sk = (np.asarray(skel) > 0).astype(np.uint8)
    nb = _neighbour_count(sk)
    node_px = (sk > 0) & (nb != 2)
    n_lab, lab = cv2.connectedComponents(node_px.astype(np.uint8), connectivity=8)
    G = nx.MultiGraph()
    ys, xs = np.nonzero(node_px)
    labels = lab[ys, xs]
    for i in range(1, n_lab):
        sel = labels == i
        G.add_node(i, xy=np.array([xs[sel].mean(), ys[sel].mean()]))
    H, W = sk.shape
    on = sk.astype(bool)
    visited = np.zeros_like(on)  # non-node pixels already on a traced edge
    seen_links: set[tuple[int, int, int, int]] = set()

    def neighbours(y: int, x: int):
        for dy, dx in _OFFSETS:
            yy, xx = y + dy, x + dx
            if 0 <= yy < H and 0 <= xx < W and on[yy, xx]:
                yield yy, xx

    for y0, x0 in zip(ys.tolist(), xs.tolist()):
        u = int(lab[y0, x0])
        for y1, x1 in neighbours(y0, x0):
            v1 = int(lab[y1, x1])
            if v1 == u:
                continue
            if v1 > 0:  # two vertices touching directly: a one-step edge, once per pixel pair
                key = (min(y0 * W + x0, y1 * W + x1), max(y0 * W + x0, y1 * W + x1), 0, 0)
                if key in seen_links or G.has_edge(u, v1):
                    continue
                seen_links.add(key)
                _add_edge(G, u, v1, [(x0, y0), (x1, y1)])
                continue
            if visited[y1, x1]:
                continue
            path = [(x0, y0), (x1, y1)]
            visited[y1, x1] = True
            py, px, cy, cx = y0, x0, y1, x1
            end = None
            while end is None:
                step = None
                for yy, xx in neighbours(cy, cx):
                    if (yy, xx) == (py, px):
                        continue
                    if lab[yy, xx] > 0:
                        if lab[yy, xx] == u and len(path) <= 2:  # still leaving the start vertex
                            continue
                        end = (yy, xx)
                        break
                    if not visited[yy, xx]:
                        step = (yy, xx)
                if end is not None:
                    break
                if step is None:  # dead end without a vertex (should not happen) or closed loop
                    break
                visited[step] = True
                path.append((step[1], step[0]))
                py, px, cy, cx = cy, cx, step[0], step[1]
            if end is not None:
                path.append((end[1], end[0]))
                _add_edge(G, u, int(lab[end]), path)
    # Skeleton loops without any vertex (a ring) carry no branch structure: ignored.
    G = _attach_node_positions(G)
    dissolve_degree2(G)
    return G


def _add_edge(G: nx.MultiGraph, u: int, v: int, path: list[tuple[int, int]]) -> None:
    pts = np.asarray(path, float)
    G.add_edge(u, v, key=next(_edge_ids), pts=pts, ends=(u, v), weight=polyline_length(pts))


def _attach_node_positions(G: nx.MultiGraph) -> nx.MultiGraph:
    """Replace each edge's first/last pixel by its vertex's mean position (clusters → one point)."""
    for *_, d in G.edges(keys=True, data=True):
        a, b = d["ends"]
        pts = d["pts"].copy()
        pts[0], pts[-1] = G.nodes[a]["xy"], G.nodes[b]["xy"]
        d["pts"], d["weight"] = pts, polyline_length(pts)
    return G


def edge_pts_from(d: dict, u: int) -> np.ndarray:
    """An edge's polyline ordered so that it starts at vertex ``u``, ``(M, 2)`` px."""
    return d["pts"] if d["ends"][0] == u else d["pts"][::-1]


def dissolve_degree2(G: nx.MultiGraph) -> None:
    """Merge the two edges through every vertex of degree 2 into one edge (in place); vertices
    with the attribute ``keep`` set stay."""
    changed = True
    while changed:
        changed = False
        for n in list(G.nodes):
            if n not in G or G.degree(n) != 2 or G.nodes[n].get("keep"):
                continue
            inc = list(G.edges(n, keys=True, data=True))
            if len(inc) != 2 or any(a == b for a, b, _, _ in inc):  # a self-loop: leave it
                continue
            (_, a, ka, da), (_, b, kb, db) = inc
            pa = edge_pts_from(da, a)  # a ... n
            pb = edge_pts_from(db, n)  # n ... b
            G.remove_edge(n, a, ka)
            G.remove_edge(n, b, kb)
            G.remove_node(n)
            pts = np.vstack([pa, pb[1:]])
            G.add_edge(a, b, key=next(_edge_ids), pts=pts, ends=(a, b), weight=polyline_length(pts))
            changed = True


def merge_vertices(G: nx.MultiGraph, u: int, v: int, key) -> None:
    """Contract the edge ``(u, v, key)``: ``v`` joins ``u`` at their midpoint (in place)."""
    G.remove_edge(u, v, key)
    xy = 0.5 * (G.nodes[u]["xy"] + G.nodes[v]["xy"])
    G.nodes[u]["xy"] = xy
    for _, w, k, d in list(G.edges(v, keys=True, data=True)):
        pts = edge_pts_from(d, v).copy()  # v ... w
        G.remove_edge(v, w, k)
        other = u if w == v else w
        pts[0] = xy
        if w == v:
            pts[-1] = xy
        G.add_edge(u, other, key=next(_edge_ids), pts=pts, ends=(u, other), weight=polyline_length(pts))
    G.remove_node(v)
    for _, _w, _k, d in G.edges(u, keys=True, data=True):  # keep u's own edges starting at xy
        pts = d["pts"].copy()
        if d["ends"][0] == u:
            pts[0] = xy
        if d["ends"][1] == u:
            pts[-1] = xy
        d["pts"], d["weight"] = pts, polyline_length(pts)
