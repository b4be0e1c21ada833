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
import scipy.sparse as sp
from scipy.sparse import csgraph

_OFFSETS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def polyline_length(pts: np.ndarray, step: int = 4) -> float:
    """Length of a ``(M, 2)`` pixel chain, px, measured through every ``step``-th pixel: the
    8-connected staircase itself overestimates oblique lengths by up to 8 %."""
    n = len(pts)
    if n < 2:
        return 0.0
    q = pts[::step]
    if (n - 1) % step:
        q = np.concatenate([q, pts[-1:]])
    d = q[1:] - q[:-1]
    return float(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).sum())


_edge_ids = itertools.count()


# The graphs here have tens of vertices and are edited and searched many times: NetworkX's
# views cost more than the work itself. These read its adjacency dicts directly (in the order
# its views use) and give the same values.

def degree(G: nx.MultiGraph, n: int) -> int:
    """``G.degree(n)``: a self-loop counts twice."""
    nbrs = G._adj[n]
    return sum(map(len, nbrs.values())) + (len(nbrs[n]) if n in nbrs else 0)


def incident(G: nx.MultiGraph, n: int) -> list[tuple[int, int, dict]]:
    """``[(w, key, data), ...]`` of ``G.edges(n, keys=True, data=True)``, in its order."""
    return [(w, k, d) for w, kd in G._adj[n].items() for k, d in kd.items()]


def all_edges(G: nx.MultiGraph) -> list[tuple[int, int, int, dict]]:
    """``list(G.edges(keys=True, data=True))``: each edge once, from the vertex met first."""
    seen: set[int] = set()
    out: list[tuple[int, int, int, dict]] = []
    for n, nbrs in G._adj.items():
        for w, kd in nbrs.items():
            if w not in seen:
                out.extend((n, w, k, d) for k, d in kd.items())
        seen.add(n)
    return out


def skeleton_graph(skel: np.ndarray) -> nx.MultiGraph:
    """Branch graph of a boolean / {0,1} skeleton image ``(H, W)`` (see module docstring).

    Vertex pixels (degree != 2) are visited in raster order, their neighbours in the order of
    ``_OFFSETS``; each branch is traced from the first vertex pixel that reaches it, and edges
    are added in that order. The pixel chains between vertex pixels (pixels with exactly two
    neighbours) are found and ordered with array operations (one depth-first pass over all of
    them, strung together), not walked pixel by pixel; all arrays but two label images hold the
    skeleton pixels only, and the edges' polylines and lengths are computed for all at once.
    """
    sk = np.asarray(skel)
    sk = sk.view(np.uint8) if sk.dtype == bool else (sk > 0).astype(np.uint8)
    G = nx.MultiGraph()
    # The graph depends on the skeleton pixels alone: it is built in their bounding box, its
    # corner at even coordinates (connected components are labelled in the raster order of 2×2
    # blocks: every label and edge order is then the same), coordinates shifted back. The box
    # is framed by two zero pixels (neighbours need no bounds checks; the block parity stays).
    bx, by, bw, bh = cv2.boundingRect(sk)
    if bw == 0:
        return G
    bx, by, bw, bh = bx // 2 * 2, by // 2 * 2, bx + bw - bx // 2 * 2, by + bh - by // 2 * 2
    Wp = bw + 4
    img = np.zeros((bh + 4, Wp), np.uint8)
    img[2:-2, 2:-2] = sk[by:by + bh, bx:bx + bw]
    flat = img.ravel()
    xy = cv2.findNonZero(img).reshape(-1, 2).astype(np.int64)      # raster order (np.flatnonzero's
    pix = xy[:, 1] * Wp + xy[:, 0]                                  # order, several times faster)
    off = np.array([dy * Wp + dx for dy, dx in _OFFSETS])
    nbr_all = pix[:, None] + off[None, :]                           # (P, 8), traversal order
    on_all = flat[nbr_all] != 0
    is_node = on_all.sum(axis=1) != 2
    node_f, chain = pix[is_node], pix[~is_node]
    flat[chain] = 0
    n_lab, lab = cv2.connectedComponents(img, connectivity=8)       # vertex pixels only
    # lab_f: vertex label > 0, -1 on a chain pixel, 0 off the skeleton.
    lab_f = lab.ravel()
    labels = lab_f[node_f]
    count = np.maximum(np.bincount(labels, minlength=n_lab), 1)
    mean_x = np.bincount(labels, weights=node_f % Wp - 2 + bx, minlength=n_lab) / count
    mean_y = np.bincount(labels, weights=node_f // Wp - 2 + by, minlength=n_lab) / count
    node_arr = np.stack([mean_x, mean_y], axis=1)
    # The new graph's dicts are filled directly (as add_node / add_edge fill them, without
    # their per-call checks): nothing else refers to this graph yet.
    g_adj, g_node = G._adj, G._node
    for i in range(1, n_lab):
        g_adj[i] = {}
        g_node[i] = {"xy": node_arr[i].copy()}
    if len(node_f) == 0:  # skeleton loops without any vertex (a ring) carry no branch structure
        return G
    lab_f[chain] = -1
    node_nbr = nbr_all[is_node]
    nbr_lab = lab_f[node_nbr]
    u_of = labels[:, None]

    # Chain pixels: their two neighbours (in offset order), their chain (8-connected component).
    # ``pos_f`` (the component image, overwritten) maps a chain pixel to its index in ``chain``.
    flat[:] = 0
    flat[chain] = 1
    n_comp, comp_img = cv2.connectedComponents(img, connectivity=8)
    pos_f = comp_img.ravel()
    comp = pos_f[chain]
    pos_f[chain] = np.arange(len(chain), dtype=pos_f.dtype)
    on = on_all[~is_node]
    nbr1 = chain + off[np.argmax(on, axis=1)]
    nbr2 = chain + off[7 - np.argmax(on[:, ::-1], axis=1)]

    # A chain is entered where a vertex pixel first reaches one of its end pixels.
    is_chain = nbr_lab < 0
    ev_i, ev_k = np.nonzero(is_chain)                               # row-major: traversal order
    ev_comp = comp[pos_f[node_nbr[ev_i, ev_k]]]
    _, first_ev = np.unique(ev_comp, return_index=True)
    entry = np.zeros(is_chain.shape, bool)
    entry[ev_i[first_ev], ev_k[first_ev]] = True
    order = np.argsort(first_ev, kind="stable")
    e_f0 = node_f[ev_i[first_ev[order]]]
    e_f1 = node_nbr[ev_i[first_ev[order]], ev_k[first_ev[order]]]
    e_comp = ev_comp[first_ev[order]]
    # The far end of each chain: its other end pixel (pixels with one chain neighbour).
    inner1, inner2 = lab_f[nbr1] < 0, lab_f[nbr2] < 0
    ends = np.flatnonzero(inner1.astype(int) + inner2 <= 1)
    far = np.full(n_comp, -1, np.int64)
    # Each chain has two end pixels (one when it is a single pixel): the one not entered.
    entry_pix = np.full(n_comp, -1, np.int64)
    entry_pix[e_comp] = e_f1
    not_entry = ends[chain[ends] != entry_pix[comp[ends]]]
    far[comp[not_entry]] = chain[not_entry]
    single = far[e_comp] < 0
    e_far = np.where(single, e_f1, far[e_comp])
    # The vertex pixel after the far end: its vertex neighbour (not the entry's, for a single pixel).
    a, b = nbr1[pos_f[e_far]], nbr2[pos_f[e_far]]
    e_exit = np.where((lab_f[a] > 0) & ~(single & (a == e_f0)), a, b)
    # All entered chains strung into one path (far end j -> entry j + 1), ordered by one
    # depth-first pass from the first entry: the chains' pixels in walking order.
    link_a = np.concatenate([np.flatnonzero(inner1), np.flatnonzero(inner2), pos_f[e_far[:-1]]])
    link_b = np.concatenate([pos_f[nbr1[inner1]], pos_f[nbr2[inner2]], pos_f[e_f1[1:]]])
    # Every link is there in both directions but far end -> next entry, which the walk takes
    # forwards only: a directed search gives the same order without symmetrising the matrix.
    srt = np.argsort(link_a, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(link_a, minlength=len(chain)))])
    adj = sp.csr_matrix((np.ones(len(link_a)), link_b[srt], indptr), shape=(len(chain), len(chain)))
    walk = (csgraph.depth_first_order(adj, int(pos_f[e_f1[0]]), directed=True, return_predecessors=False)
            if len(e_f1) else np.zeros(0, np.int64))
    sizes = np.bincount(comp, minlength=n_comp)[e_comp]
    e_u = labels[ev_i[first_ev[order]]]
    e_v = lab_f[e_exit]
    # Every entered chain's polyline (its vertices' points, then its pixels, then the far
    # vertex's point) in one array, and its length as polyline_length measures it (the same
    # samples and segment lengths; each edge's sum over its own slice, in the same order).
    n_pts = sizes + 2
    o_pts = np.cumsum(n_pts) - n_pts
    allp = np.empty((int(n_pts.sum()), 2))
    inside = np.ones(len(allp), bool)
    inside[o_pts] = inside[o_pts + n_pts - 1] = False
    wf = chain[walk]
    allp[inside, 0] = wf % Wp - 2 + bx
    allp[inside, 1] = wf // Wp - 2 + by
    allp[o_pts] = node_arr[e_u]
    allp[o_pts + n_pts - 1] = node_arr[e_v]
    m = (n_pts - 1) // 4 + 1 + ((n_pts - 1) % 4 != 0)
    m_first = np.cumsum(m) - m
    loc = np.minimum(4 * (np.arange(int(m.sum())) - np.repeat(m_first, m)), np.repeat(n_pts - 1, m))
    q = allp[np.repeat(o_pts, m) + loc]
    d = q[1:] - q[:-1]
    seg = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    # Edges in traversal order: a chain at its entry (not a pixel touching its start vertex
    # twice), or two vertices touching directly: that one only where no earlier edge joins the
    # two vertices (the first pixel pair; G.has_edge), i.e. the first of its vertex pair.
    ev_all_i, ev_all_k = np.nonzero(((nbr_lab > 0) & (nbr_lab != u_of)) | entry)
    ev_f1 = node_nbr[ev_all_i, ev_all_k]
    ev_u, ev_v = labels[ev_all_i], lab_f[ev_f1]
    direct = ev_v > 0
    chain_j = np.full(n_comp, -1, np.int64)
    chain_j[e_comp] = np.arange(len(e_comp))
    ev_j = np.where(direct, -1, chain_j[np.where(direct, 0, comp[pos_f[ev_f1]])])
    if len(e_comp):
        ev_v = np.where(direct, ev_v, e_v[ev_j])
        added = direct | ~(single[ev_j] & (ev_v == ev_u))
    else:
        added = direct
    cand = np.flatnonzero(added)
    pair = np.minimum(ev_u, ev_v)[cand] * (n_lab + 1) + np.maximum(ev_u, ev_v)[cand]
    first = np.zeros(len(cand), bool)
    first[np.unique(pair, return_index=True)[1]] = True
    take = cand[first | ~direct[cand]]
    # The one-step edges' polylines (their two vertices) and lengths, all at once.
    dpts = np.stack([node_arr[ev_u], node_arr[ev_v]], axis=1)       # (events, 2, 2)
    dd = dpts[:, 1] - dpts[:, 0]
    dlen = np.sqrt(dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1]).tolist()
    o_l, n_l, mf_l, m_l = o_pts.tolist(), n_pts.tolist(), m_first.tolist(), m.tolist()
    for e, u, v, j in zip(take.tolist(), ev_u[take].tolist(), ev_v[take].tolist(), ev_j[take].tolist()):
        if j < 0:
            pts, weight = dpts[e], dlen[e]
        else:
            pts = allp[o_l[j]:o_l[j] + n_l[j]]
            weight = float(seg[mf_l[j]:mf_l[j] + m_l[j] - 1].sum())
        keys = g_adj[u].get(v)
        if keys is None:
            keys = g_adj[u][v] = g_adj[v][u] = {}
        keys[next(_edge_ids)] = {"pts": pts, "ends": (u, v), "weight": weight}
    dissolve_degree2(G)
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
        # Dissolving a vertex changes no other vertex's degree: the candidates of a pass are
        # the degree-2 vertices at its start (a vertex of degree 2 has at most two neighbours).
        for n in [n for n, nbrs in G._adj.items() if len(nbrs) <= 2 and degree(G, n) == 2]:
            if n not in G._adj or degree(G, n) != 2 or G._node[n].get("keep"):
                continue
            inc = incident(G, n)
            if len(inc) != 2 or any(a == n for a, _, _ in inc):  # a self-loop: leave it
                continue
            (a, ka, da), (b, kb, db) = inc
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
    xy = 0.5 * (G._node[u]["xy"] + G._node[v]["xy"])
    G._node[u]["xy"] = xy
    for w, k, d in incident(G, v):
        pts = edge_pts_from(d, v).copy()  # v ... w
        G.remove_edge(v, w, k)
        other = u if w == v else w
        pts[0] = xy
        if w == v:
            pts[-1] = xy
        # (its length is measured below, with u's own edges: nothing reads it before)
        G.add_edge(u, other, key=next(_edge_ids), pts=pts, ends=(u, other), weight=0.0)
    G.remove_node(v)
    for _w, _k, d in incident(G, u):  # keep u's own edges starting at xy
        pts = d["pts"].copy()
        if d["ends"][0] == u:
            pts[0] = xy
        if d["ends"][1] == u:
            pts[-1] = xy
        d["pts"], d["weight"] = pts, polyline_length(pts)
