"""The skeleton branch graph built the straightforward way: a per-pixel walk along the skeleton.

The reference for :func:`vinejax.vision.skeleton_graph.skeleton_graph` (which finds the pixel
chains with array operations): the same vertices, the same edges in the same order, the same
polylines and lengths. Vertex pixels (degree != 2) are visited in raster order, their neighbours
in the order of ``OFFSETS``; every branch is walked pixel by pixel from the first vertex pixel
that reaches it.
"""

from __future__ import annotations

import cv2
import networkx as nx
import numpy as np

from vinejax.vision.skeleton_graph import dissolve_degree2

OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def reference_polyline_length(pts: np.ndarray, step: int = 4) -> float:
    """Length through every ``step``-th pixel and the last one, px."""
    if len(pts) < 2:
        return 0.0
    idx = np.unique(np.r_[np.arange(0, len(pts), step), len(pts) - 1])
    return float(np.linalg.norm(np.diff(pts[idx], axis=0), axis=1).sum())


def reference_skeleton_graph(skel: np.ndarray) -> nx.MultiGraph:
    """Branch graph of a boolean skeleton ``(H, W)``; edge keys count up in insertion order."""
    sk = (np.asarray(skel) > 0).astype(np.uint8)
    H, W = sk.shape
    nb = np.zeros_like(sk, dtype=np.int32)
    padded = np.pad(sk, 1).astype(np.int32)
    for dy, dx in OFFSETS:
        nb += padded[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]
    nb *= sk
    node_px = (sk > 0) & (nb != 2)
    n_lab, lab = cv2.connectedComponents(node_px.astype(np.uint8), connectivity=8)
    G = nx.MultiGraph()
    ys, xs = np.nonzero(node_px)
    labels = lab[ys, xs]
    for i in range(1, n_lab):
        sel = labels == i
        G.add_node(i, xy=np.array([xs[sel].mean(), ys[sel].mean()]))
    on = sk.astype(bool)
    visited = np.zeros_like(on)
    seen_links: set[tuple[int, int]] = set()
    keys = iter(range(10**9))

    def add(u: int, v: int, path: list[tuple[int, int]]) -> None:
        pts = np.asarray(path, float)
        pts[0], pts[-1] = G.nodes[u]["xy"], G.nodes[v]["xy"]
        G.add_edge(u, v, key=next(keys), pts=pts, ends=(u, v), weight=reference_polyline_length(pts))

    def neighbours(y: int, x: int):
        for dy, dx in OFFSETS:
            yy, xx = y + dy, x + dx
            if 0 <= yy < H and 0 <= xx < W and on[yy, xx]:
                yield yy, xx

    for y0, x0 in zip(ys.tolist(), xs.tolist()):
        u = int(lab[y0, x0])
        for y1, x1 in neighbours(y0, x0):
            v1 = int(lab[y1, x1])
            if v1 == u:
                continue
            if v1 > 0:
                key = (min(y0 * W + x0, y1 * W + x1), max(y0 * W + x0, y1 * W + x1))
                if key in seen_links or G.has_edge(u, v1):
                    continue
                seen_links.add(key)
                add(u, v1, [(x0, y0), (x1, y1)])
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
                        if lab[yy, xx] == u and len(path) <= 2:
                            continue
                        end = (yy, xx)
                        break
                    if not visited[yy, xx]:
                        step = (yy, xx)
                if end is not None or step is None:
                    break
                visited[step] = True
                path.append((step[1], step[0]))
                py, px, cy, cx = cy, cx, step[0], step[1]
            if end is not None:
                path.append((end[1], end[0]))
                add(u, int(lab[end]), path)
    dissolve_degree2(G)
    return G
