"""The colour steps computed on boxes, row blocks and gathered pixels give the same values as the
straightforward whole-image computation (tests/reference_colour.py)."""

from __future__ import annotations

import numpy as np
import pytest
from reference_colour import reference_rg_chromaticity, reference_shaded_fruit

from vinejax.synth import generate_scene
from vinejax.vision.colour import fit_colour_model, rg_chromaticity, shaded_fruit
from vinejax.vision.params import VisionParams


def test_rg_chromaticity_equals_the_formula_for_every_colour():
    # Every (R, G) pair with B in steps of 3, as an image wider than one row block, and the
    # same colours in shapes whose rows do not fill the blocks evenly.
    r, g, b = np.meshgrid(np.arange(256), np.arange(256), np.arange(0, 256, 3), indexing="ij")
    rgb = np.stack([r, g, b], -1).astype(np.uint8).reshape(256 * 86, 256, 3)
    assert np.array_equal(rg_chromaticity(rgb), reference_rg_chromaticity(rgb))
    for shape in [(7, 5), (1, 40000), (40000, 1), (333, 101)]:
        part = rgb.reshape(-1, 3)[: shape[0] * shape[1]].reshape(*shape, 3)
        assert np.array_equal(rg_chromaticity(part), reference_rg_chromaticity(part))
    view = rgb[::3, 5:200]  # not contiguous
    assert np.array_equal(rg_chromaticity(view), reference_rg_chromaticity(view))


@pytest.mark.parametrize("background, light", [("belt", "uneven"), ("crate", "corner"), ("bench", "even"),
                                               ("white_paper", "dim"), ("grey_paper", "uneven"),
                                               ("black_paper", "corner")])
def test_shaded_fruit_equals_the_whole_image_test(background, light):
    p = VisionParams()
    changed, balanced = 0, 0
    for seed in range(2):
        s = generate_scene(70 + seed, width=640, height=480, background=background, light=light,
                           palette="varied", n_trusses=1 + seed)
        model = fit_colour_model(s.image)
        cls = model.classify(s.image)
        balanced += not np.allclose(model.gains, 1.0)
        for radius in (p.radius_min_mm * s.px_per_mm, 6.0):
            ours = shaded_fruit(s.image, cls, model, radius)
            assert np.array_equal(ours, reference_shaded_fruit(s.image, cls, model, radius))
            changed += int(np.count_nonzero(ours != cls))
    print(background, light, "pixels given back to tomato:", changed, "white-balanced images:", balanced)
    assert changed > 0  # the comparison covers pixels the step moves


def test_scale_passes_reuse_only_what_does_not_depend_on_the_scale():
    """detect() without a scale runs up to three passes at different scales; on an image at the
    working resolution they share the colour model, classes and redness: a pass that reuses them
    gives the blobs and planes of a pass computed afresh."""
    from vinejax.vision.detect import _colour_blobs

    s = generate_scene(7, background="crate", light="uneven", palette="varied", n_trusses=2)
    p = VisionParams()
    shared: dict = {}
    _colour_blobs(s.image, 1.2, p, shared)
    assert shared["work"] is s.image
    again = _colour_blobs(s.image, 1.7, p, shared)
    fresh = _colour_blobs(s.image, 1.7, p)
    assert len(again[0]) == len(fresh[0]) > 0
    for a, b in zip(again[0], fresh[0]):
        for field in ("mask", "region", "owner", "stem"):
            assert np.array_equal(getattr(a, field), getattr(b, field))
    assert np.array_equal(again[2], fresh[2]) and np.array_equal(again[3], fresh[3])
    other = s.image.copy()  # another array: nothing is reused
    _colour_blobs(other, 1.7, p, shared)
    assert shared["work"] is other
