"""Tomato detection: circle Hough transform on a blurred grey image, then a choice of circles.

``cv2.HoughCircles`` is asked for many candidates (radius bounds in mm through ``px_per_mm``,
minimum centre distance). Each candidate is scored by how much of its rim lies on an edge
(Canny of the same image, or of the tomato segment's outline) and kept if at least half of its
disk lies on the tomato segment (the paper's filter; where the truss segment is given, on the
fruit with their calyxes, with a clear rim making up for colour the calyx and shade hide).
Candidates are then accepted greedily, best rim support first, while at least half of their
tomato pixels (and of their disk) is not explained by an accepted circle yet: a circle bridging
two touching tomatoes covers little that is new and is dropped. A second pass
(:func:`hidden_circles`, :func:`retest_odd_sizes`) finds the fruit this choice leaves out: pressed
under their neighbours, cut by the border, or taken by one circle spanning two of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vinejax.vision.params import VisionParams

_RIM_SAMPLES = 72
_DISK_BATCH = 8  # circles per batch in disk_fraction


@dataclass
class TomatoResult:
    """Detected tomatoes in crop pixels.

    Attributes:
        centers: ``(N, 2)`` px.
        radii: ``(N,)`` px.
        candidates: ``(C, 3)`` all Hough candidates ``(x, y, r)`` before the choice.
        truncated: ``(N,)`` bool, the circle runs beyond the photo's border.
    """

    centers: np.ndarray
    radii: np.ndarray
    candidates: np.ndarray
    truncated: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def hough_candidates(grey: np.ndarray, px_per_mm: float, p: VisionParams) -> np.ndarray:
    """``(C, 3)`` circle candidates ``(x, y, r)`` px of a blurred uint8 image (H, W)."""
    rmin = int(np.floor(p.radius_min_mm * px_per_mm))
    rmax = int(np.ceil(p.radius_max_mm * px_per_mm))
    methods = {"alt": ["alt"], "gradient": ["gradient"], "both": ["gradient", "alt"]}[p.hough_method]
    found = []
    for m in methods:
        alt = m == "alt"
        c = cv2.HoughCircles(
            grey, cv2.HOUGH_GRADIENT_ALT if alt else cv2.HOUGH_GRADIENT, dp=p.hough_dp,
            minDist=p.min_dist_factor * rmin * 0.5, param1=p.canny_high,
            param2=p.hough_perfectness if alt else p.hough_votes, minRadius=rmin, maxRadius=rmax,
        )
        if c is not None:
            found.append(np.asarray(c, float).reshape(-1, c.shape[-1])[:, :3])
    if not found:
        return np.zeros((0, 3))
    return np.vstack(found)


def outline_candidates(mask: np.ndarray, px_per_mm: float, p: VisionParams,
                       valid: np.ndarray | None = None) -> np.ndarray:
    """``(C, 3)`` circles ``(x, y, r)`` px fitted to the convex stretches of the outline of
    ``mask`` (uint8 (H, W), the fruit).

    The outline of touching fruit is a chain of arcs that meet at concave notches; each stretch
    between notches (convexity defects deeper than ``blur_mm``), and between the places where
    the outline runs along the photo's border (``valid`` == 0 there, where given), is the
    visible part of one fruit's rim: a fruit cut by the border or half hidden by its neighbours
    shows only an arc, and a circle through that arc gives its whole centre and radius (the
    centre may lie beyond the border). Stretches shorter than a quarter of the smallest
    fruit's rim, and fits outside the radius range, are left out.
    """
    rmin, rmax = p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm
    min_len = 0.25 * 2 * np.pi * rmin
    depth = max(p.blur_mm * px_per_mm, 1.0)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    inside = None if valid is None else cv2.erode(valid, np.ones((3, 3), np.uint8))
    out = []
    for c in contours:
        if len(c) < min_len:
            continue
        pts = np.asarray(c[:, 0, :], dtype=np.intp)
        cut = np.zeros(len(pts), bool)       # outline points that end a stretch
        hull = cv2.convexHull(c, returnPoints=False)
        if len(hull) > 3:
            try:
                defects = cv2.convexityDefects(c, np.sort(hull[:, 0])[:, None])
            except cv2.error:                # a self-touching outline
                defects = None
            if defects is not None:
                d = np.asarray(defects, dtype=np.intp).reshape(-1, 4)
                far = d[:, 2][d[:, 3] / 256.0 >= depth]
                cut[far] = True
        if inside is not None:       # the outline along the border is the border's
            h, w = inside.shape
            xi, yi = np.clip(pts[:, 0], 0, w - 1), np.clip(pts[:, 1], 0, h - 1)
            cut |= inside[yi, xi] == 0
        if not cut.any():
            runs = [pts]
        else:                                # the closed outline, from a cut point, split at cuts
            start = int(np.argmax(cut))
            order = np.r_[np.arange(start, len(pts)), np.arange(start)]
            at = np.flatnonzero(cut[order])
            runs = [pts[order[a + 1:b]] for a, b in zip(at, np.r_[at[1:], len(order)])]
        for run in runs:
            if len(run) < min_len:
                continue
            x, y, r = fit_circle(run[:, 0].astype(float), run[:, 1].astype(float))
            if 0.9 * rmin <= r <= 1.1 * rmax:
                out.append((x, y, r))
    return np.array(out, float).reshape(-1, 3)


def disk_fraction(mask: np.ndarray, circles: np.ndarray, stride: int = 2,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """``(C,)`` fraction of each circle's disk (sampled on a ``stride`` grid) on ``mask`` != 0.

    Pixels outside the array count as off the mask. With ``valid`` (H, W) given, only the disk's
    part on ``valid`` != 0 counts (a fruit cut by the photo's border is judged on what is seen).
    The grid of each circle starts at ``(floor(x - r), floor(y - r))``; circles of similar size
    are sampled in batches, each on a grid the size of its largest circle's.
    """
    H, W = mask.shape
    circles = np.asarray(circles, float).reshape(-1, 3)
    out = np.zeros(len(circles))
    if len(circles) == 0:
        return out
    x0_all = np.floor(circles[:, 0] - circles[:, 2]).astype(int)
    y0_all = np.floor(circles[:, 1] - circles[:, 2]).astype(int)
    nx_all = -(-(np.ceil(circles[:, 0] + circles[:, 2]).astype(int) + 1 - x0_all) // stride)
    ny_all = -(-(np.ceil(circles[:, 1] + circles[:, 2]).astype(int) + 1 - y0_all) // stride)
    # Masks framed by zeros wide enough for every grid point: off the array is off the mask
    # (and off valid), with no bounds tests.
    reach = max(0, stride * (max(nx_all.max(), ny_all.max()) - 1))
    pad = int(max(0, -x0_all.min(), -y0_all.min(), (x0_all + reach).max() - W + 1,
                  (y0_all + reach).max() - H + 1))
    Wp = W + 2 * pad

    def framed(a: np.ndarray) -> np.ndarray:
        if pad == 0:
            return a.reshape(-1)
        out = np.zeros((H + 2 * pad, Wp), a.dtype)
        out[pad:pad + H, pad:pad + W] = a
        return out.reshape(-1)

    mask_f = framed(mask)
    valid_f = None if valid is None else framed(valid)
    by_size = np.argsort(circles[:, 2], kind="stable")  # batches of similar grids
    for s0 in range(0, len(circles), _DISK_BATCH):
        batch = by_size[s0:s0 + _DISK_BATCH]
        c = circles[batch]
        x, y, r = c[:, 0, None, None], c[:, 1, None, None], c[:, 2, None, None]
        x0, y0, nx, ny = x0_all[batch], y0_all[batch], nx_all[batch], ny_all[batch]
        jx, jy = np.arange(max(nx.max(), 0)), np.arange(max(ny.max(), 0))
        gx = x0[:, None, None] + stride * jx[None, None, :]                   # (B, 1, nx)
        gy = y0[:, None, None] + stride * jy[None, :, None]                   # (B, ny, 1)
        dx2, dy2 = (gx - x) ** 2, (gy - y) ** 2
        dx2[jx[None, None, :] >= nx[:, None, None]] = np.inf  # beyond a circle's own grid
        dy2[jy[None, :, None] >= ny[:, None, None]] = np.inf
        inside = dx2 + dy2 <= r * r
        flat = (gy + pad) * Wp + (gx + pad)
        if valid_f is not None:
            inside &= valid_f.take(flat) > 0
        n = np.count_nonzero(inside, axis=(1, 2))
        out[batch] = np.count_nonzero(inside & (mask_f.take(flat) > 0), axis=(1, 2)) / np.maximum(n, 1)
    return out


def seen_fraction(valid: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(C,)`` fraction of each circle's disk that lies on ``valid`` != 0 (inside the photo)."""
    return disk_fraction(valid, circles, stride=2)


def rim_fraction(mask: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(C,)`` fraction of each circle's rim (``_RIM_SAMPLES`` points) on ``mask`` != 0 (off
    the array: off the mask)."""
    H, W = mask.shape
    t = np.linspace(0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)
    xi = np.round(circles[:, :1] + circles[:, 2:3] * np.cos(t)[None]).astype(int)
    yi = np.round(circles[:, 1:2] + circles[:, 2:3] * np.sin(t)[None]).astype(int)
    inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    on = np.zeros(xi.shape, bool)
    on[inside] = mask[yi[inside], xi[inside]] > 0
    return on.mean(1)


def rim_support(edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray], circles: np.ndarray,
                tol_px: float, valid: np.ndarray | None = None) -> np.ndarray:
    """``(C,)`` fraction of each circle's rim that lies on a tomato's own edge.

    A rim sample counts when an edge pixel (``edge_dist`` = distance transform of the edge-free
    pixels, float32 (H, W)) is within ``tol_px`` and the image gradient ``grad = (gx, gy)`` there
    points inwards, within 45 deg of the radius: a tomato is brighter than the belt, the stem and
    the shadow around it. A circle bridging touching tomatoes crosses their inside, where edges
    (if any) run every which way, and scores low. With ``valid`` (H, W) given, rim samples off it
    (beyond the photo's border) are left out of the fraction.
    """
    H, W = edge_dist.shape
    gx, gy = grad
    t = np.linspace(0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)
    ux, uy = np.cos(t)[None], np.sin(t)[None]
    ok = np.zeros((len(circles), _RIM_SAMPLES), bool)
    if valid is not None:
        xi = np.round(circles[:, :1] + circles[:, 2:3] * ux).astype(int)
        yi = np.round(circles[:, 1:2] + circles[:, 2:3] * uy).astype(int)
        inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
        seen = np.zeros_like(inside)
        seen[inside] = valid[yi[inside], xi[inside]] > 0
    # Only rim samples near an edge need the gradient test: it runs on those alone.
    near_edge = (edge_dist <= tol_px).ravel()
    gx_f, gy_f = gx.ravel(), gy.ravel()
    ux_f, uy_f = ux.ravel(), uy.ravel()
    ok_f = ok.reshape(-1)
    buf = np.empty(ok.shape)
    xi, yi = np.empty(ok.shape, np.int32), np.empty(ok.shape, np.int32)
    for dr in (-tol_px, 0.0, tol_px):
        rr = circles[:, 2:3] + dr
        # Pixel of each sample: round(centre + rr u), clipped to the image (in place).
        for c, u, out, hi in ((circles[:, :1], ux, xi, W - 1), (circles[:, 1:2], uy, yi, H - 1)):
            np.multiply(rr, u, out=buf)
            np.add(c, buf, out=buf)
            np.rint(buf, out=buf)
            np.clip(buf, 0, hi, out=buf)
            out[...] = buf
        flat = (yi * W + xi).reshape(-1)
        idx = np.flatnonzero(near_edge.take(flat))
        f = flat.take(idx)
        g1, g2 = gx_f.take(f), gy_f.take(f)
        j = idx % _RIM_SAMPLES
        ok_f[idx] |= -(g1 * ux_f.take(j) + g2 * uy_f.take(j)) >= 0.7 * np.hypot(g1, g2)
    if valid is None:
        return ok.mean(1)
    return (ok & seen).sum(1) / np.maximum(seen.sum(1), 1)


def best_radius(candidates: np.ndarray, edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray],
                px_per_mm: float, p: VisionParams, valid: np.ndarray | None = None) -> np.ndarray:
    """``(C, 3)``: each candidate centre with the radius (within the bounds) whose rim has the
    most inward-facing edge support. The Hough transform finds centres well but sometimes pairs
    a right centre with a wrong radius; both versions then compete in :func:`choose_circles`."""
    if len(candidates) == 0:
        return candidates
    radii = np.arange(p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm + 1.0, 1.0)
    C, R = len(candidates), len(radii)
    trial = np.repeat(candidates[:, None, :2], R, axis=1).reshape(-1, 2)
    trial = np.c_[trial, np.tile(radii, C)]
    support = rim_support(edge_dist, grad, trial, 1.0 * px_per_mm, valid).reshape(C, R)
    best = radii[np.argmax(support * radii[None] ** p.score_radius_power, axis=1)]
    return np.c_[candidates[:, :2], best]


def choose_circles(candidates: np.ndarray, tomato: np.ndarray, edge_dist: np.ndarray,
                   grad: tuple[np.ndarray, np.ndarray], px_per_mm: float, p: VisionParams,
                   valid: np.ndarray | None = None, fruit: np.ndarray | None = None,
                   inside: np.ndarray | None = None) -> np.ndarray:
    """Indices of the accepted candidates (see module docstring). With ``valid`` (the crop's
    pixels inside the photo, less a safety band along the border), a circle is judged on its
    part inside the photo, which must be at least ``min_seen`` of it (measured on ``inside``,
    the crop's pixels inside the photo, where given, else on ``valid``).

    With ``fruit`` (uint8 (H, W), the truss segment: fruit with their calyxes and sepals, which
    are stem-coloured), the disk must lie on ``fruit`` by ``min_overlap``; on ``tomato`` by
    ``min_overlap`` as well, or by ``min_tomato_share`` only where its rim is clear (at least
    ``hidden_rim_support`` of it on an inward edge): the calyx and sepals of a fruit seen from
    above, shade and a highlight take tomato colour off much of its disk, while its outline
    still stands out. A circle on stems between fruit has weak colour and a weak rim.
    """
    if len(candidates) == 0:
        return np.zeros(0, int)
    on_tomato = disk_fraction(tomato, candidates, valid=valid)
    on_mask = on_tomato if fruit is None else disk_fraction(fruit, candidates, valid=valid)
    support = rim_support(edge_dist, grad, candidates, 1.0 * px_per_mm, valid)
    seen = np.ones(len(candidates)) if valid is None else \
        seen_fraction(valid if inside is None else inside, candidates)
    score = support * candidates[:, 2] ** p.score_radius_power * np.sqrt(seen)
    order = [i for i in np.argsort(-score) if on_mask[i] >= p.min_overlap
             and support[i] >= (p.min_rim_support if on_tomato[i] >= p.min_overlap else
                                 p.hidden_rim_support if on_tomato[i] >= p.min_tomato_share else np.inf)
             and seen[i] >= p.min_seen]
    # Tomato (and fruit) pixels no accepted circle explains yet: accepted disks are cleared.
    free_tomato = tomato.copy()
    free_fruit = None if fruit is None else fruit.copy()
    chosen: list[int] = []
    for i in order:
        x, y, r = candidates[i]
        if any(np.hypot(x - candidates[j, 0], y - candidates[j, 1]) < 0.7 * (r + candidates[j, 2])
               for j in chosen):
            continue
        if disk_fraction(free_tomato, candidates[i:i + 1], valid=valid)[0] < p.min_overlap * on_tomato[i]:
            continue
        if free_fruit is not None and \
                disk_fraction(free_fruit, candidates[i:i + 1], valid=valid)[0] < p.min_overlap:
            continue
        chosen.append(int(i))
        centre, radius = (int(round(x)), int(round(y))), int(round(r))
        cv2.circle(free_tomato, centre, radius, 0, -1)
        if free_fruit is not None:
            cv2.circle(free_fruit, centre, radius, 0, -1)
    return np.array(chosen, int)


def hidden_circles(chosen: np.ndarray, edges: np.ndarray, grad: tuple[np.ndarray, np.ndarray],
                   edge_dist: np.ndarray, tomato: np.ndarray, fruit: np.ndarray, px_per_mm: float,
                   p: VisionParams, valid: np.ndarray | None = None,
                   inside: np.ndarray | None = None) -> np.ndarray:
    """``(K, 3)`` circles ``(x, y, r)`` px of fruit that the circles ``chosen`` ``(N, 3)`` leave
    out: fruit pressed under or between their neighbours, or cut by the photo's border.

    Such a fruit shows only part of its disk and rim; the rest lies under the accepted circles
    (fruit in front) or beyond the border. Where the tomato segment ``tomato`` (uint8 (H, W))
    keeps an area of at least ``min_seen`` of the smallest fruit that no accepted disk covers,
    the edge pixels around it (``edges``, uint8 (H, W)) that no accepted circle explains (none
    on or inside an accepted rim) vote along their inward gradient (``grad``) for centres at
    every radius in range, as in a Hough transform. The best-voted circle is then judged on
    what is seen of it, the way :func:`choose_circles` judges a circle cut by the border: the
    part of its disk and rim neither under an accepted circle nor beyond the border
    (``valid``) must make up ``min_seen`` of the disk, lie on ``fruit`` (the truss segment) and
    on ``tomato`` by ``min_overlap`` (by ``min_tomato_share`` with a clear rim), and have
    ``hidden_rim_support`` of its rim on inward edges. An accepted circle hides what it covers
    from the next vote; the edges near a voted circle are spent either way.
    """
    H, W = edges.shape
    rmin, rmax = p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm
    tol = 1.0 * px_per_mm
    seen = np.full((H, W), 255, np.uint8) if valid is None else valid.copy()
    for x, y, r in chosen:
        cv2.circle(seen, (int(round(x)), int(round(y))), int(round(r)), 0, -1)
    # Tomato area no accepted disk covers, in pieces at least min_seen of the smallest fruit.
    k = max(3, int(round(0.25 * rmin)) | 1)
    free = cv2.morphologyEx(cv2.bitwise_and(tomato, seen), cv2.MORPH_OPEN,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= p.min_seen * np.pi * rmin * rmin) + 1
    if len(big) == 0:
        return np.zeros((0, 3))
    near = cv2.dilate(np.isin(lab, big).astype(np.uint8),
                      cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(tol) + 3,) * 2))
    ys, xs = np.nonzero((edges > 0) & (near > 0) & (seen > 0))
    gx, gy = grad[0][ys, xs], grad[1][ys, xs]
    g = np.hypot(gx, gy)
    ok = g > 0
    for x, y, r in chosen:               # on or inside an accepted rim: explained
        ok &= np.hypot(xs - x, ys - y) > r + tol
    xs, ys, ux, uy = xs[ok], ys[ok], gx[ok] / g[ok], gy[ok] / g[ok]
    out: list[tuple[float, float, float]] = []
    cell = 2.0                           # px of the vote grid, in x, y and r
    radii = np.arange(np.ceil(rmin) - cell, np.floor(rmax) + 2 * cell, cell)     # (R,)
    for _ in range(len(big) + 1):
        if len(xs) < 0.25 * np.pi * rmin:    # less than an eighth of the smallest rim
            break
        cx = xs[:, None] + radii[None] * ux[:, None]                            # (M, R)
        cy = ys[:, None] + radii[None] * uy[:, None]
        x0, y0 = max(cx.min(), -rmax), max(cy.min(), -rmax)
        nx = int((min(cx.max(), W + rmax) - x0) // cell) + 1
        ny = int((min(cy.max(), H + rmax) - y0) // cell) + 1
        ix, iy = ((cx - x0) // cell).astype(np.int32), ((cy - y0) // cell).astype(np.int32)
        on = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        ir = np.broadcast_to(np.arange(len(radii), dtype=np.int32), ix.shape)[on]
        acc = np.bincount((ir * ny + iy[on]) * nx + ix[on], minlength=len(radii) * ny * nx)
        acc = acc.reshape(len(radii), ny, nx).astype(np.float32)
        # A rim's votes spread over neighbouring cells and radii.
        acc = acc[:-2] + acc[1:-1] + acc[2:]
        for axis in (1, 2):
            a = acc.copy()
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[axis], hi[axis] = slice(1, None), slice(None, -1)
            a[tuple(lo)] += acc[tuple(hi)]
            a[tuple(hi)] += acc[tuple(lo)]
            acc = a
        r_acc = radii[1:-1]
        frac = acc / (3 * 2 * np.pi * r_acc[:, None, None])  # ~ the share of the rim voting
        j, jy, jx = np.unravel_index(np.argmax(frac * r_acc[:, None, None] ** p.score_radius_power), frac.shape)
        if frac[j, jy, jx] < 0.1:
            break
        c = np.array([[x0 + (jx + 0.5) * cell, y0 + (jy + 0.5) * cell, r_acc[j]]])
        sup = rim_support(edge_dist, grad, c, tol, seen)[0]
        vis = seen_fraction(seen if inside is None else cv2.bitwise_and(seen, inside), c)[0]
        on_fruit = disk_fraction(fruit, c, valid=seen)[0]
        on_tomato = disk_fraction(tomato, c, valid=seen)[0]
        far = all(np.hypot(c[0, 0] - x, c[0, 1] - y) >= 0.7 * (c[0, 2] + r) for x, y, r in [*chosen, *out])
        good = (far and vis >= p.min_seen and on_fruit >= p.min_overlap and sup >= p.hidden_rim_support
                and sup * rim_fraction(seen, c)[0] >= p.min_rim_support and on_tomato >= p.min_tomato_share)
        mine = np.hypot(xs - c[0, 0], ys - c[0, 1]) <= c[0, 2] + tol
        xs, ys, ux, uy = xs[~mine], ys[~mine], ux[~mine], uy[~mine]
        if good:
            out.append((float(c[0, 0]), float(c[0, 1]), float(c[0, 2])))
            cv2.circle(seen, (int(round(c[0, 0])), int(round(c[0, 1]))), int(round(c[0, 2])), 0, -1)
    return np.array(out, float).reshape(-1, 3)

def retest_odd_sizes(chosen: np.ndarray, hidden, size_ratio: float = 1.25) -> np.ndarray:
    """``chosen`` ``(N, 3)`` with circles much larger or smaller than the others looked at again.

    Fruit of one truss are of a size. Where touching fruit show few edges between them, one
    large circle can run along the rims of two or three of them; where a fruit lies under its
    neighbours, a small circle can fit the part of it they leave, along their rims. A circle
    more than ``size_ratio`` times larger (or smaller) than the median radius of the others (at
    least two) is taken away and ``hidden(kept)`` (:func:`hidden_circles` of the kept circles)
    looks for fruit in the area it leaves: two or more found with their centres in its disk
    replace a large circle, a larger one found there (centred in its disk, or, where the small
    circle sat between two fruit, holding its centre) replaces a small one. Taken away, a real
    fruit's own rim votes for it again, and it stays as it was.
    """
    out = np.asarray(chosen, float).reshape(-1, 3)
    tested: list[np.ndarray] = []
    while len(out) >= 3:
        ratio = [out[i, 2] / np.median(np.delete(out[:, 2], i)) for i in range(len(out))]
        odd = [i for i in np.argsort(-np.abs(np.log(ratio)))
               if max(ratio[i], 1 / ratio[i]) > size_ratio and not any(np.array_equal(out[i], t) for t in tested)]
        if not odd:
            break
        i = odd[0]
        tested.append(out[i].copy())
        others = np.delete(out, i, axis=0)
        x, y, r = out[i]
        new = hidden(others)
        if len(new):  # centred in its disk, or (a small one between fruit) holding its centre
            d = np.hypot(new[:, 0] - x, new[:, 1] - y)
            new = new[(d < r) | ((ratio[i] < 1) & (d < new[:, 2]))]
        if (len(new) >= 2 and ratio[i] > 1) or (len(new) and ratio[i] < 1 and new[:, 2].max() > r):
            out = np.vstack([others, new])
            tested.extend(new)
    return out

def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle through points ``x, y`` (M,): ``(cx, cy, r)``."""
    A = np.stack([x, y, np.ones_like(x)], 1)
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(cx), float(cy), float(np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0)))


def refine_circles(circles: np.ndarray, edge_xy: np.ndarray, edge_dir: np.ndarray,
                   band: float = 0.15, iters: int = 3) -> np.ndarray:
    """Refit each circle ``(C, 3)`` to its own edge pixels.

    Edge pixels ``edge_xy`` ``(M, 2)`` with unit gradient ``edge_dir`` ``(M, 2)`` count for a
    circle when they lie within ``band * r`` of its rim and their gradient points inwards (as
    in :func:`rim_support`). A refit that moves the circle by more than ``band * r`` or rests on
    less than a quarter of the rim is not taken.
    """
    out = circles.copy()
    for i, (cx, cy, r) in enumerate(circles):
        c = np.array([cx, cy, r])
        # Every pixel a refit can select lies within r (1 + 3 band) of the first centre (a
        # refit moving farther is not taken): the others are left out at once.
        reach = r * (1 + 3 * band) + 1.0
        near = (np.abs(edge_xy[:, 0] - cx) <= reach) & (np.abs(edge_xy[:, 1] - cy) <= reach)
        px, py = edge_xy[near, 0], edge_xy[near, 1]
        qx, qy = edge_dir[near, 0], edge_dir[near, 1]
        for _ in range(iters):
            dx, dy = px - c[0], py - c[1]
            rho = np.hypot(dx, dy)
            m = np.maximum(rho, 1e-9)
            sel = (np.abs(rho - c[2]) < band * r) & (-(dx / m * qx + dy / m * qy) >= 0.7)
            if np.count_nonzero(sel) < 0.25 * 2 * np.pi * r:
                break
            new = np.array(fit_circle(px[sel], py[sel]))
            if np.hypot(*(new[:2] - circles[i, :2])) > band * r or abs(new[2] - r) > band * r:
                break
            c = new
        out[i] = c
    return out


def detect_tomatoes(channel: np.ndarray, tomato: np.ndarray, px_per_mm: float,
                    p: VisionParams, valid: np.ndarray | None = None,
                    fruit: np.ndarray | None = None) -> TomatoResult:
    """Tomatoes of one crop.

    Args:
        channel: uint8 (H, W) grey image in which tomatoes are bright against their
            surroundings (not a mask).
        tomato: uint8 (H, W) tomato segment {0, 255}.
        px_per_mm: image scale.
        valid: uint8 (H, W), non-zero where the crop lies inside the photo (None: everywhere).
            Circles are judged on their part inside; ``truncated`` marks those cut by the border.
        fruit: uint8 (H, W) truss segment {0, 255} (tomato and stem classes: fruit with their
            calyxes), or None (the tomato segment); see :func:`choose_circles`.
    """
    blurred = cv2.GaussianBlur(channel, (0, 0), p.blur_mm * px_per_mm)
    # Candidates and their choice at a working scale of about hough_px_per_mm (the Hough
    # transform's cost grows with the image area), the refit at full resolution.
    f = min(1.0, p.hough_px_per_mm / px_per_mm)
    if f < 0.95:
        small = cv2.resize(blurred, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        small_mask = cv2.resize(tomato, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
        small_valid = None if valid is None else cv2.resize(valid, (small.shape[1], small.shape[0]),
                                                            interpolation=cv2.INTER_NEAREST)
        small_fruit = None if fruit is None else cv2.resize(fruit, (small.shape[1], small.shape[0]),
                                                            interpolation=cv2.INTER_NEAREST)
    else:
        f, small, small_mask, small_valid, small_fruit = 1.0, blurred, tomato, valid, fruit
    small_inside = small_valid
    if small_valid is not None:  # rim samples on the photo's border line see the black margin
        small_valid = cv2.erode(small_valid, np.ones((5, 5), np.uint8))
    ppm_small = px_per_mm * f
    cand = hough_candidates(small, ppm_small, p)
    edges = cv2.Canny(small, p.canny_high / 2, p.canny_high)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(small, cv2.CV_32F, 1, 0), cv2.Sobel(small, cv2.CV_32F, 0, 1))
    if len(cand) > p.max_candidates:  # bounded work on a frame full of edges (noise)
        cand = cand[:p.max_candidates]
    if small_fruit is not None:  # arcs of the fruit's outline: hidden and border-cut fruit
        cand = np.vstack([cand, outline_candidates(small_fruit, ppm_small, p, small_valid)])
    cand = np.vstack([cand, best_radius(cand, edge_dist, grad, ppm_small, p, small_valid)])
    idx = choose_circles(cand, small_mask, edge_dist, grad, ppm_small, p, small_valid, small_fruit,
                         small_inside)
    chosen = cand[idx] if len(idx) else np.zeros((0, 3))
    if small_fruit is not None and p.hidden_pass:  # fruit under their neighbours or the border
        def hidden(kept: np.ndarray) -> np.ndarray:
            return hidden_circles(kept, edges, grad, edge_dist, small_mask, small_fruit, ppm_small, p,
                                  small_valid, small_inside)
        chosen = retest_odd_sizes(chosen, hidden)
        chosen = np.vstack([chosen, hidden(chosen)])
    chosen = chosen / f
    if len(chosen) and p.refine:
        edges = cv2.Canny(blurred, p.canny_high / 2, p.canny_high)
        ys, xs = np.nonzero(edges)
        g = np.stack([cv2.Sobel(blurred, cv2.CV_32F, 1, 0)[ys, xs],
                      cv2.Sobel(blurred, cv2.CV_32F, 0, 1)[ys, xs]], 1)
        g /= np.maximum(np.linalg.norm(g, axis=1), 1e-9)[:, None]
        if valid is not None:  # the black margin beyond the photo's border has edges too
            keep = cv2.erode(valid, np.ones((5, 5), np.uint8))[ys, xs] > 0
            xs, ys, g = xs[keep], ys[keep], g[keep]
        chosen = refine_circles(chosen, np.stack([xs, ys], 1).astype(float), g)
    if valid is None or len(chosen) == 0:
        cut = np.zeros(len(chosen), bool)
    else:
        cut = seen_fraction(valid, chosen) < 0.97
    return TomatoResult(chosen[:, :2].copy(), chosen[:, 2].copy(), cand / f, cut)
