"""Straightforward references for the tomato step's vectorised scoring (tests only)."""

from __future__ import annotations

import numpy as np


def rim_support_by_sample(edge_dist, grad, circles, tol, valid, tomato=None, gap=0.0):
    """``tomatoes.rim_support`` of ``circles`` (C, 3), written out one rim sample at a time: (C,).
    With ``tomato`` (H, W) given, a sample also counts on an outward edge where ``tomato`` is
    non-zero ``gap`` px inside and outside the rim (``FruitEdges``; off the array: not)."""
    H, W = edge_dist.shape
    t = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    out = []
    for x, y, r in circles:
        ok = seen = 0
        for ux, uy in zip(np.cos(t), np.sin(t)):
            if valid is not None:
                xi, yi = int(np.round(x + r * ux)), int(np.round(y + r * uy))
                if not (0 <= xi < W and 0 <= yi < H and valid[yi, xi] > 0):
                    continue
            seen += 1
            hit = outward = False
            for dr in (-tol, 0.0, tol):
                xi = min(max(int(np.round(x + (r + dr) * ux)), 0), W - 1)
                yi = min(max(int(np.round(y + (r + dr) * uy)), 0), H - 1)
                g1, g2 = grad[0][yi, xi], grad[1][yi, xi]
                near, thr = edge_dist[yi, xi] <= tol, 0.7 * np.hypot(g1, g2)
                hit |= bool(near and -(g1 * ux + g2 * uy) >= thr)
                outward |= bool(near and (g1 * ux + g2 * uy) >= thr)
            if tomato is not None and outward and not hit:
                both = True
                for rr in (r - gap, r + gap):
                    xi, yi = int(np.round(x + rr * ux)), int(np.round(y + rr * uy))
                    both &= bool(0 <= xi < W and 0 <= yi < H and tomato[yi, xi] > 0)
                hit = both
            ok += hit
        out.append(ok / max(seen, 1) if valid is not None else ok / 72)
    return np.array(out)


def refine_circles_by_circle(circles, edge_xy, edge_dir, band=0.15, iters=3):
    """``tomatoes.refine_circles`` written out one circle at a time, over every edge pixel: (C, 3)."""
    out = np.array(circles, float).reshape(-1, 3).copy()
    for i, (cx, cy, r) in enumerate(out.copy()):
        px, py = edge_xy[:, 0], edge_xy[:, 1]
        c = np.array([cx, cy, r])
        last = None
        for _ in range(iters):
            dx, dy = px - c[0], py - c[1]
            rho = np.hypot(dx, dy)
            m = np.maximum(rho, 1e-9)
            sel = (np.abs(rho - c[2]) < band * r) & (-(dx / m * edge_dir[:, 0] + dy / m * edge_dir[:, 1]) >= 0.7)
            if last is not None and np.array_equal(sel, last):
                break
            last = sel
            if np.count_nonzero(sel) < 0.25 * 2 * np.pi * r:
                break
            x, y = px[sel], py[sel]
            A = np.c_[x, y, np.ones(len(x))]
            sol = np.linalg.lstsq(A, x * x + y * y, rcond=None)[0]
            ncx, ncy = sol[0] / 2, sol[1] / 2
            new = np.array([ncx, ncy, np.sqrt(max(sol[2] + ncx * ncx + ncy * ncy, 0.0))])
            if np.hypot(*(new[:2] - [cx, cy])) > band * r or abs(new[2] - r) > band * r:
                break
            c = new
        out[i] = c
    return out
