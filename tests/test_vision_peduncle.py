"""Skeleton branch graph, spur pruning, bend-limited longest path and junction choice."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage.morphology import skeletonize

from vinejax.synth import generate_truss
from vinejax.vision import detect
from vinejax.vision.params import VisionParams
from vinejax.vision.peduncle import _first_right_singular_vector, find_peduncle, longest_bounded_path, prune_spurs
from vinejax.vision.skeleton_graph import skeleton_graph


def _draw(lines, shape=(200, 300), width=5):
    m = np.zeros(shape, np.uint8)
    for a, b in lines:
        cv2.line(m, a, b, 255, width)
    return m


def test_graph_of_a_t_shape():
    m = _draw([((20, 100), (280, 100)), ((150, 100), (150, 20))])
    G = skeleton_graph(skeletonize(m > 0))
    deg = sorted(d for _, d in G.degree())
    assert deg == [1, 1, 1, 3]
    lengths = sorted(d["weight"] for _, _, d in G.edges(data=True))
    # Arms 130, 130 and 80 px long, less what skeletonisation trims at the tips.
    assert lengths == pytest.approx([78, 128, 128], abs=5)


def test_staircase_corners_are_not_vertices():
    m = _draw([((20, 20), (280, 180))], width=3)  # a diagonal line: many staircase steps
    G = skeleton_graph(skeletonize(m > 0))
    assert G.number_of_nodes() == 2 and G.number_of_edges() == 1
    (_, _, d), = G.edges(data=True)
    assert d["weight"] == pytest.approx(np.hypot(260, 160), rel=0.05)


def test_prune_spurs_removes_short_tails_only():
    m = _draw([((20, 100), (280, 100)), ((150, 100), (150, 92)), ((220, 100), (220, 40))])
    G = skeleton_graph(skeletonize(m > 0))
    removed = prune_spurs(G, 15.0, keep=set())
    assert len(removed) == 1  # the 8 px stub
    assert sorted(d for _, d in G.degree()) == [1, 1, 1, 3]


def test_longest_path_splits_at_a_sharp_bend():
    # A 200 px straight stem, a 120 px arm at 90 deg and a 60 px arm continuing straight.
    m = _draw([((20, 100), (220, 100)), ((220, 100), (220, 10)), ((220, 100), (280, 100))])
    G = skeleton_graph(skeletonize(m > 0))
    edges = longest_bounded_path(G, np.deg2rad(45), 20.0, set())
    xs = np.array([G.nodes[v]["xy"][0] for _, v, _ in edges] + [G.nodes[edges[0][0]]["xy"][0]])
    ys = np.array([G.nodes[v]["xy"][1] for _, v, _ in edges] + [G.nodes[edges[0][0]]["xy"][1]])
    assert np.all(np.abs(ys - 100) < 3)  # stays on the straight line, never turns up the arm
    assert xs.max() - xs.min() > 240
    # Without the bend limit the longer route through the arm wins.
    edges = longest_bounded_path(G, np.deg2rad(179), 20.0, set())
    ys = [G.nodes[v]["xy"][1] for _, v, _ in edges] + [G.nodes[edges[0][0]]["xy"][1]]
    assert min(ys) < 20


def test_peduncle_with_pedicels_to_drawn_tomatoes():
    ppm = 1.0
    m = _draw([((20, 100), (280, 100)), ((80, 100), (80, 40)), ((160, 100), (160, 160)),
               ((240, 100), (240, 40))], width=5)
    centers = np.array([[80.0, 35.0], [160.0, 165.0], [240.0, 35.0]])
    res = find_peduncle(m, centers, np.full(3, 30.0), ppm, VisionParams())
    assert len(res.junctions) == 3
    assert np.abs(np.sort(res.junctions[:, 0]) - [80, 160, 240]).max() < 4
    assert np.abs(res.junctions[:, 1] - 100).max() < 4
    assert len(res.branches) >= 3


@pytest.mark.parametrize("seed", [10001, 10009, 10021])
def test_synthetic_junctions(seed):
    truss = generate_truss(seed)
    f = detect(truss.image, truss.px_per_mm)
    T, ppm = truss.truth, truss.px_per_mm
    d = np.linalg.norm(T.junctions[:, None] - f.junctions[None], axis=2) / ppm
    assert (d.min(1) < 10).sum() >= len(T.junctions) - 1
    assert (d.min(0) >= 10).sum() <= 1
    # The peduncle follows the true one: most of its points lie within 3 mm of it.
    dp = np.linalg.norm(f.peduncle[:, None] - T.peduncle[None], axis=2).min(1) / ppm
    assert np.mean(dp < 3.0) > 0.8
    assert all(len(b) >= 2 for b in f.branches)


def test_junction_lies_where_the_pedicel_axis_meets_the_peduncle():
    # A thick peduncle (y = 100) and a pedicel leaving it at 40 deg from (150, 100): the skeleton
    # vertex is pulled towards the pedicel; the refined junction is on the true crossing.
    m = np.zeros((200, 300), np.uint8)
    cv2.line(m, (20, 100), (280, 100), 255, 13)
    tip = (150 + int(90 * np.cos(np.deg2rad(40))), 100 - int(90 * np.sin(np.deg2rad(40))))
    cv2.line(m, (150, 100), tip, 255, 7)
    centers, radii = np.array([[tip[0] + 5.0, tip[1] - 5.0]]), np.array([40.0])
    # At 2 px/mm the peduncle is 6.5 mm wide, the pedicel 3.5 mm and 45 mm long.
    on = find_peduncle(m, centers, radii, 2.0, VisionParams())
    off = find_peduncle(m, centers, radii, 2.0, VisionParams(refine_junctions=False))
    assert len(on.junctions) == 1 and len(off.junctions) == 1
    err_on = np.linalg.norm(on.junctions[0] - [150, 100])
    err_off = np.linalg.norm(off.junctions[0] - [150, 100])
    assert err_on < 3.0 and err_on < err_off  # px (1.5 mm)


def _same_graph(G, R) -> None:
    assert list(G.nodes) == list(R.nodes)
    for n in G.nodes:
        assert np.array_equal(G.nodes[n]["xy"], R.nodes[n]["xy"])
    eg, er = list(G.edges(keys=True, data=True)), list(R.edges(keys=True, data=True))
    assert len(eg) == len(er)
    # Keys count up in insertion order in both: the same order of creation.
    assert np.array_equal(np.argsort([k for _, _, k, _ in eg]), np.argsort([k for _, _, k, _ in er]))
    for (a, b, _, d), (c, e, _, f) in zip(eg, er):
        assert (a, b, d["ends"]) == (c, e, f["ends"])
        assert np.array_equal(d["pts"], f["pts"]) and d["weight"] == f["weight"]


@pytest.mark.parametrize("seed", range(8))
def test_skeleton_graph_matches_the_pixel_walk(seed):
    """The array-built graph equals the per-pixel walk (tests/reference_skeleton_graph.py) on
    random stem drawings: skeletonised, and raw (thick lines, specks, lines off the image),
    where most pixels are vertex pixels and branches touch the border."""
    from reference_skeleton_graph import reference_skeleton_graph

    rng = np.random.default_rng(seed)
    for i in range(12):
        h, w = (int(v) for v in rng.integers(20, 160, 2))
        m = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(1, 10))):
            a = tuple(int(v) for v in rng.integers(-10, [w + 10, h + 10]))
            b = tuple(int(v) for v in rng.integers(-10, [w + 10, h + 10]))
            cv2.line(m, a, b, 255, int(rng.integers(1, 8)))
        if i % 3 == 0:
            m[rng.random((h, w)) < 0.04] = 255
        sk = m > 0 if i % 4 == 0 else skeletonize(m > 0)
        _same_graph(skeleton_graph(sk), reference_skeleton_graph(sk))


def test_skeleton_graph_of_a_truss_matches_the_pixel_walk():
    from reference_skeleton_graph import reference_skeleton_graph

    truss = generate_truss(10009)
    dbg: dict = {}
    detect(truss.image, truss.px_per_mm, debug=dbg)
    sk = skeletonize(dbg["seg"].stem > 0)
    G = skeleton_graph(sk)
    assert G.number_of_nodes() > 10
    _same_graph(G, reference_skeleton_graph(sk))


def _adjacency(G) -> list:
    """Vertices, neighbours and edge keys in their iteration orders, with the edge data."""
    return [(n, G.nodes[n], [(w, [(k, dict(d)) for k, d in kd.items()]) for w, kd in G.adj[n].items()])
            for n in G.nodes]


def _random_multigraph(rng: np.random.Generator):
    """A random branch-like multigraph: 40 vertices inserted out of order, 20-90 edges with
    self-loops and parallel edges. Returns ``(G, labels)``, labels in insertion order."""
    import networkx as nx

    G = nx.MultiGraph()
    labels = rng.permutation(40).tolist()
    for n in labels:
        G.add_node(n, xy=rng.random(2))
    for i in range(int(rng.integers(20, 90))):
        u, v = (int(x) for x in rng.choice(labels, 2))
        if rng.random() < 0.1:
            v = u
        G.add_edge(u, v, key=1000 + i, weight=float(rng.random()))
    return G, labels


@pytest.mark.parametrize("seed", range(6))
def test_copy_without_is_networkx_copy_and_removal(seed):
    """copy_without builds what G.copy() then remove_nodes_from builds, orders included (the
    second-stem search visits vertices and edges in those orders): on random multigraphs with
    self-loops and parallel edges, vertices inserted out of order."""
    from vinejax.vision.peduncle import copy_without

    rng = np.random.default_rng(seed)
    G, labels = _random_multigraph(rng)
    removed = {int(x) for x in rng.choice(labels, int(rng.integers(0, 20)), replace=False)}
    H = G.copy()
    H.remove_nodes_from(removed)
    assert _adjacency(copy_without(G, removed)) == _adjacency(H)


@pytest.mark.parametrize("seed", range(6))
def test_copy_of_view_is_networkx_copy(seed):
    """copy_of_view builds what view.copy() of a subgraph builds, orders included: subgraphs of
    random multigraphs (self-loops, parallel edges, vertices inserted out of order) keeping
    most vertices, or so few that NetworkX's view iterates them in its own order."""
    from vinejax.vision.peduncle import copy_of_view

    rng = np.random.default_rng(seed)
    G, labels = _random_multigraph(rng)
    for size in (1, 2, 3, 12, 30):
        keep = {int(x) for x in rng.choice(labels, size, replace=False)}
        view = G.subgraph(keep)
        assert _adjacency(copy_of_view(view)) == _adjacency(view.copy())


def test_branch_widths_match_branch_width():
    """The all-at-once widths equal branch_width's, branch by branch (odd and even counts,
    windows past a branch's end, branches starting off the stem)."""
    from vinejax.vision.peduncle import branch_width, branch_widths

    rng = np.random.default_rng(3)
    m = _draw([((20, 100), (280, 100)), ((80, 100), (80, 20)), ((160, 100), (200, 180))], width=7)
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    branches = []
    for _ in range(60):
        n = int(rng.integers(2, 120))
        start = rng.uniform([0, 0], [300, 200])
        steps = rng.choice([-1.0, 0.0, 1.0], size=(n - 1, 2)) + rng.normal(0, 0.2, (n - 1, 2))
        branches.append(np.vstack([start, start + np.cumsum(steps, axis=0)]))
    for ppm in (1.0, 2.3):
        assert branch_widths(branches, dist, ppm) == [branch_width(b, dist, ppm) for b in branches]


def test_median_is_numpys():
    from vinejax.vision.peduncle import _median

    rng = np.random.default_rng(5)
    for n in range(1, 40):
        v = (rng.random(n) * 10).astype(np.float32)
        assert _median(v) == float(np.median(v))
        assert _median(v.astype(float)) == float(np.median(v.astype(float)))


@pytest.mark.parametrize("tangent", [0.0, 5.0, 24.0])
def test_edge_chords_match_chord_angle(tangent):
    """The all-at-once chord directions equal chord_angle's from either end of each edge,
    edges whose first tangent_px spans more points than the rows hold (tiny steps) included."""
    from vinejax.vision.peduncle import chord_angle, edge_chords

    rng = np.random.default_rng(11)
    edges = []
    for k in range(80):
        n = int(rng.integers(2, 200))
        step = rng.choice([1.0, 0.05]) * rng.normal(0, 1, (n - 1, 2))
        pts = np.vstack([[0.0, 0.0], np.cumsum(step, axis=0)]) + rng.uniform(0, 100, 2)
        edges.append((0, 1, k, {"pts": pts}))
    chords = edge_chords(edges, tangent)
    for *_, k, d in edges:
        seg, ahead, back, total = chords[k]
        assert ahead == chord_angle(d["pts"], tangent)
        assert back == chord_angle(d["pts"][::-1], tangent)
        assert total == pytest.approx(float(seg.sum()), rel=1e-12)


def test_path_search_matches_the_search_as_first_written(monkeypatch):
    """The path search (runs of short edges looked up once, headings carried down, tails and
    terminals ended without a call) finds the path the search as first written finds, on the
    branch graphs of synthetic trusses, under the expansion cap too: the same expansions in
    the same order."""
    import copy

    import reference_peduncle

    from vinejax.vision import peduncle

    searches = []
    search = peduncle.longest_bounded_path

    def record(G, *args):
        searches.append(copy.deepcopy((G, *args)))
        return search(G, *args)

    monkeypatch.setattr(peduncle, "longest_bounded_path", record)
    for seed in (10003, 10009, 10021):
        truss = generate_truss(seed)
        dbg: dict = {}
        detect(truss.image, truss.px_per_mm, debug=dbg)
        toms = dbg["tomatoes"]
        find_peduncle(dbg["seg"].stem, toms.centers, toms.radii, truss.px_per_mm, VisionParams())
    monkeypatch.setattr(peduncle, "longest_bounded_path", search)
    assert len(searches) >= 3 and max(len(s[0]) for s in searches) > 15
    for cap in (3, 40, 400, 200_000):
        monkeypatch.setattr(peduncle, "_MAX_EXPANSIONS", cap)
        monkeypatch.setattr(reference_peduncle, "MAX_EXPANSIONS", cap)
        for args in searches:
            want = reference_peduncle.reference_longest_bounded_path(*copy.deepcopy(args))
            assert search(*copy.deepcopy(args)) == want


def test_branch_direction_is_numpys_svd():
    # the gesdd call of branch_meets_path against np.linalg.svd on noisy, rounded, straight and
    # single-point runs of branch points (centred, as there)
    rng = np.random.default_rng(4)
    for k in range(400):
        m = int(rng.integers(3, 40))
        d = rng.normal(size=2)
        pts = rng.uniform(0, 500, 2) + np.cumsum(rng.uniform(0, 2, m))[:, None] * d / np.hypot(*d)
        pts = pts + rng.normal(size=(m, 2)) * (k % 3)
        if k % 2:
            pts = np.round(pts)
        if k % 40 == 5:
            pts[:] = pts[0]
        a = pts - np.add.reduce(pts, axis=0) / m
        # (bit for bit where NumPy and SciPy share their LAPACK build; the sign is LAPACK's in both)
        want = np.linalg.svd(a, full_matrices=False)[2][0]
        assert np.allclose(_first_right_singular_vector(a), want, rtol=1e-12, atol=1e-12)
