"""Tunable settings of the vision front-end, in physical units (mm, degrees).

Everything that depends on the image scale is given in millimetres and converted with
``px_per_mm`` inside each step, so one parameter set serves every camera height.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from vinejax.errors import InputError


@dataclass(frozen=True)
class VisionParams:
    """Settings of :func:`vinejax.vision.detect`.

    Scale and resolution:
        work_px_per_mm: images finer than this are shrunk to it before detection (speed on
            phone photos; results are reported in original pixels).
        tomato_diameter_mm: typical tomato diameter, for the scale estimate when none is given.
    Segmentation:
        segmentation: ``"colour"`` (tomato and stem colour classes, any background; see
            :mod:`vinejax.vision.colour`) or ``"hue_kmeans"`` (three hue clusters: belt, tomato,
            stem; the lab belt only, kept as a baseline).
        min_saturation: (``hue_kmeans``) pixels less saturated than this (0..255) have no
            reliable hue and are counted as background (white highlights, black shadows).
        min_hue_gap_deg: (``hue_kmeans``) the truss hue cluster must lie this far from the belt's.
        min_truss_area_mm2: smallest blob accepted as a truss.
        close_mm / open_mm: closing and opening of the truss mask (fills highlights, drops specks).
        tomato_open_mm: opening of the tomato mask (removes thin red slivers).
        stem_min_area_mm2: stem fragments smaller than this are dropped.
        crop_margin_mm: margin kept around the truss's rotated rectangle.
        blob_gap_mm: truss parts closer than this are one truss.
        max_trusses: at most this many truss blobs (largest first) are analysed.
        max_speckle_share: when more of the image than this is truss-coloured and an opening
            removes most of it, the frame is speckle (noise), ``no_truss``.
        bench_redness_factor: on a truss-coloured background (a wooden bench), the circle
            search's redness channel off the truss segment is this times the redness (see
            :func:`vinejax.vision.colour.on_truss_background`; 1 leaves it as it is).
        min_peduncle_area_mm2: a stem component this large (a peduncle with its pedicels) can
            seed a truss of its own when touching trusses are separated.
        min_split_tomatoes: a separation is kept only if every truss it gives has this many
            tomatoes and a peduncle.
    Tomatoes:
        radius_min_mm / radius_max_mm: tomato radius range.
        min_dist_factor: minimum centre distance as a multiple of ``radius_min``.
        blur_mm: Gaussian blur (sigma) of the grey image given to the Hough transform.
        hough_method: ``"alt"`` (``cv2.HOUGH_GRADIENT_ALT``, few and accurate candidates),
            ``"gradient"`` (``cv2.HOUGH_GRADIENT``, the paper's) or ``"both"`` (candidates of both).
        hough_dp, canny_high: accumulator resolution and Canny upper threshold.
        hough_perfectness / hough_votes: ``param2`` of the alt / gradient method.
        min_overlap: least fraction of a circle's area on the tomato segment (paper: 0.5), or,
            where the truss segment is known, on the truss segment (fruit with their calyxes).
        min_tomato_share / hidden_rim_support: with the truss segment known, a circle with less
            than ``min_overlap`` of its area on the tomato segment (calyx, sepals and shade hide
            much of a fruit's colour) needs at least ``min_tomato_share`` there and at least
            ``hidden_rim_support`` of its rim on an inward edge.
        min_rim_support: least fraction of the rim on an inward-facing edge.
        fruit_edge_gap_mm: a rim sample with the tomato segment this far both inside and outside
            the rim lies on an edge between two touching fruit, which counts with either
            gradient sign (the darker of two fruit has the edge's gradient pointing out; see
            :class:`vinejax.vision.tomatoes.FruitEdges`); 0: inward edges only.
        score_radius_power: candidates are ranked by ``rim support * r ** power``.
        refine: refit each chosen circle to its own inward-facing edge pixels.
        hough_px_per_mm: image scale at which candidates are found and chosen (speed).
        min_seen: least fraction of a circle inside the photo (tomatoes cut by the border).
        max_candidates: at most this many Hough candidates per truss are scored.
        hidden_pass: after the choice, look for fruit pressed under or between their neighbours
            or cut by the border in what the chosen circles leave unexplained, and retest a
            circle spanning several fruit or one fitting between neighbours (see
            :func:`vinejax.vision.tomatoes.hidden_circles`, :func:`~vinejax.vision.tomatoes.retest_odd_sizes`).
    Peduncle:
        prune_tail_mm: junction-tail edges shorter than this are removed (paper: 10 mm).
        merge_junction_mm: junctions joined by an edge shorter than this become one.
        max_bend_deg: largest direction change along the peduncle (paper: 45 deg).
        max_turn_deg: largest net turn along the peduncle (sum of signed bends at its vertices):
            a peduncle may curve but does not double back.
        tangent_mm: length over which edge and path directions are measured.
        calyx_factor: a vertex closer than this times r to a tomato centre with two or more
            tails on that tomato is a calyx; its tails are sepals.
        calyx_core: vertices closer than this times r to a tomato centre are calyxes: a path
            may end there but not pass through.
        calyx_reach: a side branch coming this close (times r) to a tomato centre reaches its
            calyx.
        min_pedicel_width_mm: a side branch reaching no calyx must be at least this wide.
        second_stem_mm: a stem path this long left beside the peduncle means a second truss.
        foreign_gap_mm / foreign_count: at least ``foreign_count`` tomatoes whose rims lie more
            than ``foreign_gap_mm`` from the peduncle hang from another stem: two trusses touch
            (a pedicel is 10–30 mm long).
        refine_junctions: place a junction where its pedicel's centre line meets the peduncle.
        max_stem_width_mm: a "peduncle" wider than this is not a stem (a hand, a board).
        straightness_power: the peduncle search ranks paths by length times (chord / arc
            length) to this power (0: by length only).
        thin_edge_power: stem-graph edges thinner than the thick ones count for less in the
            peduncle search, by their width ratio to this power (0: by length only).
    Work caps (a frame of noise must not stall a control loop; exceeding one gives the status
    ``too_complex``):
        max_stem_area_mm2: stem pixels of one truss.
        max_skeleton_vertices: branch-graph vertices of one truss's stem.
    """

    work_px_per_mm: float = 2.0
    tomato_diameter_mm: float = 60.0

    segmentation: str = "colour"
    min_saturation: int = 45
    min_hue_gap_deg: float = 40.0
    min_truss_area_mm2: float = 600.0
    close_mm: float = 1.5
    open_mm: float = 0.6
    tomato_open_mm: float = 4.0
    stem_min_area_mm2: float = 15.0
    crop_margin_mm: float = 5.0
    blob_gap_mm: float = 6.0
    max_trusses: int = 12
    max_speckle_share: float = 0.05
    bench_redness_factor: float = 0.0
    min_peduncle_area_mm2: float = 400.0
    min_split_tomatoes: int = 3

    radius_min_mm: float = 15.0
    radius_max_mm: float = 50.0
    min_dist_factor: float = 1.2
    blur_mm: float = 1.5
    hough_method: str = "both"
    hough_dp: float = 1.5
    hough_perfectness: float = 0.5
    canny_high: float = 40.0
    hough_votes: float = 40.0
    min_overlap: float = 0.5
    min_tomato_share: float = 0.15
    hidden_rim_support: float = 0.5
    min_rim_support: float = 0.25
    fruit_edge_gap_mm: float = 2.0
    score_radius_power: float = 0.5
    refine: bool = True
    hough_px_per_mm: float = 1.3
    min_seen: float = 0.4
    max_candidates: int = 400
    hidden_pass: bool = True

    prune_tail_mm: float = 10.0
    merge_junction_mm: float = 8.0
    max_bend_deg: float = 45.0
    max_turn_deg: float = 100.0
    tangent_mm: float = 12.0
    calyx_factor: float = 0.8
    calyx_core: float = 0.15
    calyx_reach: float = 0.3
    min_pedicel_width_mm: float = 3.0
    second_stem_mm: float = 60.0
    foreign_gap_mm: float = 30.0
    foreign_count: int = 3
    refine_junctions: bool = True
    max_stem_width_mm: float = 14.0
    thin_edge_power: float = 1.0
    straightness_power: float = 1.0

    max_stem_area_mm2: float = 40_000.0
    max_skeleton_vertices: int = 600

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "VisionParams":
        """Defaults overridden by ``d``; :class:`InputError` on an unknown name."""
        if not d:
            return cls()
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise InputError(f"unknown vision parameter(s): {', '.join(bad)}")
        return replace(cls(), **d)
