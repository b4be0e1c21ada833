"""The colour steps computed on boxes, row blocks and gathered pixels give the same values as the
straightforward whole-image computation (tests/reference_colour.py)."""

from __future__ import annotations

import cv2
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


# ---------------------------------------------------------------- model fit, classes, noise, crops

def _scenes():
    """Varied scenes: every background (bench and crate give a truss-coloured background mode,
    papers a white balance), dim and uneven light, a phone-sized frame, and a noise frame."""
    out = []
    for i, (bg, light) in enumerate([("belt", "even"), ("bench", "uneven"), ("crate", "corner"),
                                     ("grey_paper", "dim"), ("white_paper", "even"), ("black_paper", "uneven"),
                                     ("bench", "dim"), ("crate", "even")]):
        out.append(generate_scene(90 + i, width=640, height=480, background=bg, light=light,
                                  palette="varied", n_trusses=1 + i % 2).image)
    out.append(generate_scene(3, width=768, height=1024, background="crate", palette="varied").image)
    out.append(np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8))
    return out


def test_colour_model_fit_equals_the_per_pixel_computation():
    from reference_colour import reference_fit_colour_model

    modes, balanced, noisy = 0, 0, 0
    for k, image in enumerate(_scenes()):
        for noise in (0.0, 8.0):  # a noise floor raises the least chroma
            ours, ref = fit_colour_model(image, noise=noise), reference_fit_colour_model(image, noise=noise)
            assert np.array_equal(ours.gains, ref.gains), k
            assert (ours.a_threshold, ours.rg_threshold, ours.min_chroma, ours.background_mode) == \
                (ref.a_threshold, ref.rg_threshold, ref.min_chroma, ref.background_mode), k
            assert np.array_equal(ours.table, ref.table), k
            modes += ref.background_mode is not None
            balanced += not np.allclose(ref.gains, 1.0)
            noisy += ref.min_chroma != fit_colour_model(image).min_chroma
    assert modes > 0 and balanced > 0 and noisy > 0  # every branch of the fit is compared


def test_classes_equal_the_whole_image_computation_on_both_table_paths():
    from test_vision_segment import _classes_on_the_whole_image

    from vinejax.vision.colour import _DENSE_SHARE, _saturation_floor

    paths, dense = set(), set()
    for image in _scenes():
        model = fit_colour_model(image)
        paths.add(_saturation_floor(model.table) is None)  # None: back-projected (a background mode)
        hsv = cv2.cvtColor(model.balance(image), cv2.COLOR_RGB2HSV_FULL)
        hue = cv2.calcBackProject([hsv], [0, 1], model.table, [0, 256, 0, 256], 255)
        x, y, w, h = cv2.boundingRect(hue)
        dense.add(cv2.countNonZero(hue) > _DENSE_SHARE * w * h)  # tested on the box, else gathered
        assert np.array_equal(model.classify(image), _classes_on_the_whole_image(model, image))
    assert paths == {True, False} and dense == {True, False}


def test_colours_with_blue_largest_have_the_blue_hues_no_truss_table_holds():
    """Every RGB colour whose blue channel is larger than its red and green has a hue in
    _BLUE_HUES (HSV_FULL units), where no fitted table has truss colours: classify skips them."""
    from vinejax.vision.colour import _BLUE_HUES

    r, g, b = np.meshgrid(*[np.arange(256, dtype=np.uint8)] * 3, indexing="ij")
    rgb = np.stack([r, g, b], -1).reshape(4096, 4096, 3)
    hue = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)[..., 0][rgb[..., 2] > np.maximum(rgb[..., 0], rgb[..., 1])]
    assert (int(hue.min()), int(hue.max()) + 1) == (_BLUE_HUES.start, _BLUE_HUES.stop)
    for image in _scenes():
        assert not fit_colour_model(image).table[_BLUE_HUES].any()


def test_classes_on_a_blue_belt_come_from_the_box_of_the_other_pixels():
    from test_vision_segment import _classes_on_the_whole_image

    boxed = 0
    for seed in range(4):
        image = generate_scene(40 + seed, width=640, height=480, background="belt", palette="varied",
                               n_trusses=1 + seed % 2, border=seed == 3).image
        model = fit_colour_model(image)
        r, g, b = cv2.split(model.balance(image))
        _, _, w, h = cv2.boundingRect(cv2.compare(b, cv2.max(r, g), cv2.CMP_LE))
        boxed += w * h < image.shape[0] * image.shape[1]
        assert np.array_equal(model.classify(image), _classes_on_the_whole_image(model, image))
    assert boxed > 0  # the box is smaller than the image


def test_saturation_floor_reproduces_any_table_it_accepts():
    from vinejax.vision.colour import _saturation_floor

    rng = np.random.default_rng(1)
    h, s = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    hs = np.stack([h, s, np.zeros_like(h)], -1).astype(np.uint8)  # every (hue, saturation) pair
    accepted = 0
    for trial in range(40):
        first = rng.integers(1, 257, 256)
        table = (np.arange(256)[None, :] >= first[:, None]).astype(np.float32)
        if trial % 3 == 0:  # a hole in one row: not one run up to 255
            table[rng.integers(256), 100:110] = 0
        floor = _saturation_floor(table)
        bp = cv2.calcBackProject([hs], [0, 1], table, [0, 256, 0, 256], 255)
        if floor is None:
            assert trial % 3 == 0
            continue
        accepted += 1
        assert np.array_equal(cv2.compare(hs[..., 1].copy(), cv2.LUT(hs[..., 0].copy(), floor), cv2.CMP_GT), bp)
    assert accepted > 20


def test_two_means_by_prefix_sums_equals_the_masked_sums():
    from reference_colour import reference_kmeans2_threshold

    from vinejax.vision.segment import kmeans2_threshold

    rng = np.random.default_rng(2)
    for _ in range(200):
        values = np.arange(256.0)
        parts = [rng.normal(rng.uniform(0, 255), rng.uniform(1, 30), rng.integers(lo, 5000)) for lo in (1, 0)]
        hist = np.bincount(np.clip(np.concatenate(parts), 0, 255).astype(int), minlength=256).astype(float)
        assert kmeans2_threshold(hist, values) == reference_kmeans2_threshold(hist, values)
    # Not a histogram (fractional weights, unsorted values): the general loop, the same answer.
    w, v = rng.random(50), rng.normal(0, 10, 50)
    assert kmeans2_threshold(w, v) == reference_kmeans2_threshold(w, v)


@pytest.mark.parametrize("gain", [1.0, 0.4, 0.2])
def test_exposure_gain_equals_the_percentile(gain):
    from reference_colour import reference_exposure_gain

    from vinejax.vision.colour import exposure_gain

    for image in _scenes()[:6]:
        dim = np.clip(image * gain, 0, 255).astype(np.uint8)
        assert exposure_gain(dim) == reference_exposure_gain(dim)


def test_noise_sigma_and_redness_equal_the_numpy_formulas():
    from reference_colour import reference_noise_sigma, reference_redness

    from vinejax.vision.colour import noise_sigma

    rng = np.random.default_rng(3)
    images = _scenes() + [np.clip(s + rng.normal(0, 6, s.shape), 0, 255).astype(np.uint8) for s in _scenes()[:3]]
    images += [rng.integers(0, 256, (9, 3, 3), dtype=np.uint8), rng.integers(0, 256, (40, 2, 3), dtype=np.uint8)]
    for image in images:
        assert noise_sigma(image) == reference_noise_sigma(image)
    boxed = 0
    for image in _scenes()[:5] + [generate_scene(41, width=640, height=480, background="belt").image]:
        model = fit_colour_model(image)
        ref = reference_redness(model, image)
        assert np.array_equal(model.redness(image), ref)
        warm = model.warm_box(model.balance(image))  # 0 outside the box
        boxed += (warm[0].stop - warm[0].start) * (warm[1].stop - warm[1].start) < ref.size
        assert np.array_equal(model.redness(image, warm), ref)
    assert boxed > 0


def test_nearest_source_gives_any_box_of_opencvs_nearest_resize():
    from vinejax.vision.crop import nearest_source

    rng = np.random.default_rng(3)
    for (sw, sh), (w, h) in [((213, 120), (1280, 720)), ((160, 120), (640, 480)), ((7, 5), (7, 5)),
                             ((85, 64), (512, 384)), ((191, 256), (768, 1024)), ((1, 1), (33, 17))]:
        small = rng.integers(0, 256, (sh, sw), dtype=np.uint8)
        full = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)
        col, row = nearest_source(sw, w), nearest_source(sh, h)
        assert np.array_equal(small[np.ix_(row, col)], full)
        y0, x0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        assert np.array_equal(small[np.ix_(row[y0:], col[x0:])], full[y0:, x0:])


def test_area_resize_equals_opencv_on_the_masked_image():
    from reference_colour import reference_area_resize

    from vinejax.vision.crop import area_resize

    rng = np.random.default_rng(4)
    boxed = 0
    for trial in range(150):
        h, w = (int(v) for v in rng.integers(20, 700, 2))
        size = (max(1, int(w / rng.uniform(1.0, 9.0))), max(1, int(h / rng.uniform(1.0, 9.0))))
        image = rng.integers(0, 256, (h, w) + ((3,) if trial % 2 else ()), dtype=np.uint8)
        mask = np.zeros((h, w), np.uint8)
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        mask[y0:y0 + rng.integers(1, max(2, h // 2)), x0:x0 + rng.integers(1, max(2, w // 2))] = 255
        mask[rng.random((h, w)) < 0.3] = 0
        boxed += cv2.countNonZero(mask) > 0 and (w % size[0] or h % size[1])
        assert np.array_equal(area_resize(image, size, mask), reference_area_resize(image, size, mask)), trial
    assert boxed > 100
    for image in _scenes()[:4]:  # tomato masks of scenes, at the shaded-fruit step's scale
        model = fit_colour_model(image)
        tomato = cv2.compare(model.classify(image), 1, cv2.CMP_EQ)
        size = (image.shape[1] // 7, image.shape[0] // 7)
        for x in (tomato, image):
            assert np.array_equal(area_resize(x, size, tomato), reference_area_resize(x, size, tomato))


def test_small_component_and_hole_steps_equal_the_whole_mask_look_up():
    from reference_colour import reference_drop_small, reference_fill_small_holes

    from vinejax.vision.crop import drop_small, fill_small_holes

    rng = np.random.default_rng(5)
    for trial in range(150):
        h, w = (int(v) for v in rng.integers(5, 300, 2))
        mask = ((rng.random((h, w)) < rng.uniform(0.05, 0.95)) * 255).astype(np.uint8)
        if trial % 2:  # blobs with holes and specks, not only salt and pepper
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        if trial % 3:  # in a larger empty image, at times on its border: the box-local steps
            canvas = np.zeros((h + int(rng.integers(0, 40)), w + int(rng.integers(0, 40))), np.uint8)
            y, x = (int(rng.integers(0, canvas.shape[i] - mask.shape[i] + 1)) for i in (0, 1))
            canvas[y:y + h, x:x + w] = mask
            mask = canvas
        area = rng.uniform(0, 60)
        assert np.array_equal(drop_small(mask, area), reference_drop_small(mask, area)), trial
        assert np.array_equal(fill_small_holes(mask, area), reference_fill_small_holes(mask, area)), trial


def test_rotated_crop_outline_in_the_box_equals_the_whole_image():
    from reference_colour import reference_rotated_crop_points

    from vinejax.vision.crop import rotated_crop

    rng = np.random.default_rng(6)
    for _ in range(60):
        blob = np.zeros((200, 300), np.uint8)
        for _part in range(rng.integers(1, 4)):  # one or several parts, some cut by the border
            c = (int(rng.integers(-20, 320)), int(rng.integers(-20, 220)))
            cv2.ellipse(blob, c, (int(rng.integers(3, 80)), int(rng.integers(3, 40))), float(rng.uniform(0, 180)),
                        0, 360, 255, -1)
        if not blob.any():
            continue
        (cx, cy), (w, h), ang = cv2.minAreaRect(reference_rotated_crop_points(blob))
        if h > w:
            w, h, ang = h, w, ang - 90.0
        ang = np.deg2rad((ang + 90.0) % 180.0 - 90.0)
        crop = rotated_crop(blob, 5.0)
        assert crop.angle == ang and crop.size == (int(np.ceil(w + 10.0)), int(np.ceil(h + 10.0)))


def test_disk_erosion_and_dilation_by_rectangles_equal_opencv_with_the_elliptic_element():
    from vinejax.vision.crop import dilate_disk, disk, disk_rectangles, erode_disk

    for r in range(1, 41):  # the rectangles' union is the element itself
        union = np.zeros((2 * r + 1, 2 * r + 1), np.uint8)
        for w, h in disk_rectangles(r):
            union[r - h // 2:r + h // 2 + 1, r - w // 2:r + w // 2 + 1] = 1
        assert np.array_equal(union, disk(r)), r
    rng = np.random.default_rng(8)
    for trial in range(40):
        h, w = (int(v) for v in rng.integers(3, 400, 2))  # small images and large (decomposed)
        mask = ((rng.random((h, w)) < rng.uniform(0.02, 0.98)) * 255).astype(np.uint8)
        if trial % 2:  # blobs, touching the image border
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        for threads in (1, 2):  # the rectangles are taken only with OpenCV on one thread
            before = cv2.getNumThreads()
            cv2.setNumThreads(threads)
            try:
                for radius in (0.4, 3.0, 5.0, 6.6, 8.0, 12.4, 19.0):
                    assert np.array_equal(erode_disk(mask, radius), cv2.erode(mask, disk(radius))), (trial, radius)
                    assert np.array_equal(dilate_disk(mask, radius), cv2.dilate(mask, disk(radius))), (trial, radius)
            finally:
                cv2.setNumThreads(before)


def test_area_resize_pair_equals_each_image_on_its_own():
    from vinejax.vision.crop import area_resize_pair

    rng = np.random.default_rng(9)
    whole = 0
    for trial in range(200):
        h, w = (int(v) for v in rng.integers(8, 400, 2))
        a, b = (cv2.GaussianBlur(((rng.random((h, w)) < 0.5) * 255).astype(np.uint8), (0, 0), 2.0) for _ in range(2))
        down = int(rng.integers(1, 8))
        size = (max(1, w // down), max(1, h // down))
        whole += w % size[0] == 0 and h % size[1] == 0  # integer factors (OpenCV's other path)
        for ours, x in zip(area_resize_pair(a, b, size), (a, b)):
            assert np.array_equal(ours, cv2.resize(x, size, interpolation=cv2.INTER_AREA)), trial
    assert 10 < whole < 190


def test_area_resize_of_an_image_and_its_mask_equals_the_two_resizes():
    from reference_colour import reference_area_resize

    from vinejax.vision.crop import area_resize_rgb_mask

    rng = np.random.default_rng(10)
    for trial in range(80):
        h, w = (int(v) for v in rng.integers(20, 300, 2))
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        mask = np.zeros((h, w), np.uint8)
        bh, bw = (int(rng.integers(1, s + 1)) for s in (h, w))  # small boxes and large ones
        y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
        mask[y:y + bh, x:x + bw] = ((rng.random((bh, bw)) < 0.6) * 255).astype(np.uint8)
        down = int(rng.integers(1, 9))
        size = (max(1, w // down), max(1, h // down))
        ours = area_resize_rgb_mask(rgb, mask, size)
        for got, x_ in zip(ours, (rgb, mask)):
            assert np.array_equal(got, reference_area_resize(x_, size, mask)), trial


def _stem_coloured_fruit(seed: int) -> np.ndarray:
    """A 480×640 image with yellow-orange fruit (stem-coloured, hue about 40 deg) and red ones of
    random radii (some cut by the border, some with colourless specks), olive stems across
    them, on a tinted grey (white-balanced) or blue background."""
    rng = np.random.default_rng(seed)
    h, w = 480, 640
    bg = (150, 165, 180) if seed % 2 else (40, 70, 160)
    img = np.full((h, w, 3), bg, np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(3, 7))):
        cx, cy, r = rng.uniform(-20, w + 20), rng.uniform(-20, h + 20), rng.uniform(28, 90)
        d = np.sqrt((xx - cx) ** 2 + (yy - cy) ** 2) / r
        m = d <= 1
        colour = (215, 160, 30) if rng.random() < 0.6 else (200, 40, 25)
        img[m] = (np.array(colour) * (1.0 - 0.35 * d[m, None] ** 2)).astype(np.uint8)
        if rng.random() < 0.4:
            img[m & (d < 0.8) & (xx % 14 < 6) & (yy % 14 < 6)] = (150, 150, 150)
    for _ in range(int(rng.integers(1, 4))):
        a, b = (tuple(int(v) for v in rng.integers(0, (w, h))) for _ in range(2))
        cv2.line(img, a, b, (140, 130, 40), int(rng.integers(6, 22)))
    return img


def test_round_fruit_equals_the_peak_by_peak_reference():
    from reference_colour import reference_round_fruit

    from vinejax.vision.colour import round_fruit

    p = VisionParams()
    changed, balanced, cases = 0, 0, []
    for seed in range(8):
        cases.append((_stem_coloured_fruit(seed), 2.0))
    for seed, background in enumerate(("crate", "bench", "white_paper", "belt")):
        s = generate_scene(90 + seed, width=800, height=600, background=background, light="uneven",
                           palette="varied", n_trusses=2)
        cases.append((s.image, s.px_per_mm))
    for img, ppm in cases:
        model = fit_colour_model(img)
        cls = shaded_fruit(img, model.classify(img), model, p.radius_min_mm * ppm)
        balanced += not np.allclose(model.gains, 1.0)
        for rmin, rmax in ((p.radius_min_mm * ppm, p.radius_max_mm * ppm), (22.0, 60.0)):
            ours, ref = round_fruit(img, cls, model, rmin, rmax), reference_round_fruit(img, cls, model, rmin, rmax)
            assert (ours is cls) == (ref is cls) and np.array_equal(ours, ref)
            changed += int(np.count_nonzero(ours != cls))
    print("pixels given back to tomato:", changed, "white-balanced images:", balanced)
    assert changed > 1000 and balanced > 0  # the comparison covers pixels the step moves, and gains


def test_median_of_codes_equals_numpys_median_of_the_values():
    from vinejax.vision.colour import _SAT_ORDER, _SAT_VALUE, _SIGNED_HUE, _SIGNED_HUE_ORDER, _median_of_codes

    rng = np.random.default_rng(11)
    for trial in range(3000):
        n = int(rng.integers(1, 12)) if trial % 3 == 0 else int(rng.integers(1, 4000))
        lo = int(rng.integers(0, 256))
        codes = rng.integers(lo, int(rng.integers(lo + 1, 257)), n).astype(np.uint8)  # narrow and wide spreads
        hue, sat = _SIGNED_HUE[codes.astype(np.intp)], codes.astype(np.int32)
        assert _median_of_codes(codes, _SIGNED_HUE, _SIGNED_HUE_ORDER) == float(np.median(hue)), trial
        assert _median_of_codes(codes, _SAT_VALUE, _SAT_ORDER) == float(np.median(sat)), trial


def test_rg_above_equals_the_thresholded_chromaticity_for_every_colour_and_threshold():
    from vinejax.vision.colour import rg_above

    v = np.arange(1 << 24, dtype=np.uint32)
    rgb = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], -1).astype(np.uint8).reshape(4096, 4096, 3)
    rg = reference_rg_chromaticity(rgb)
    # Every threshold of the fitted band (rg_range 160..180) and around it, a spread over the
    # rest, fractions, and the ends (outside [0, 255): the formula).
    for threshold in [*range(150, 191), *range(-1, 256, 16), 254, 160.5, 170.25, 179.9, 254.5, -0.5]:
        ref = cv2.threshold(rg, threshold, 255, cv2.THRESH_BINARY)[1]
        assert np.array_equal(rg_above(rgb, threshold), ref), threshold
    part = rgb[100:400:3, 7:300]  # a view with a row stride, and one row of gathered pixels
    assert np.array_equal(rg_above(part, 170.3), cv2.threshold(rg_chromaticity(part), 170.3, 255, cv2.THRESH_BINARY)[1])
    row = rgb.reshape(-1, 3)[::997][None]
    assert np.array_equal(rg_above(row, 165.0), cv2.threshold(rg_chromaticity(row), 165.0, 255, cv2.THRESH_BINARY)[1])


def test_small_disk_share_equals_the_float32_mean_of_each_disk():
    from vinejax.vision.colour import small_disk_share_at_least

    rng = np.random.default_rng(12)
    close = 0
    for trial in range(60):
        h, w = (int(v) for v in rng.integers(5, 120, 2))
        share = cv2.GaussianBlur(((rng.random((h, w)) < rng.uniform(0.1, 0.9)) * 255).astype(np.uint8), (0, 0), 1.5)
        if trial % 3 == 0:  # few values: many disks whose mean is exactly a simple fraction
            share = np.where(rng.random((h, w)) < 0.5, 0, 255).astype(np.uint8)
        p = int(rng.integers(1, 40))
        cys, cxs = rng.integers(0, h, p), rng.integers(0, w, p)  # some disks cut by the border
        radii = [float(v) for v in rng.uniform(0.5, 25.0, p)]
        if trial % 2:
            radii = [float(int(v)) for v in radii]  # integer radii: rows that end on a pixel
        f = share.astype(np.float32) / 255.0
        yy, xx = np.mgrid[0:h, 0:w]
        means = [f[(yy - cy) ** 2 + (xx - cx) ** 2 <= r ** 2].mean() for cy, cx, r in zip(cys, cxs, radii)]
        for threshold in (0.36, 0.5, float(np.median(means)), float(means[0])):  # at a disk's own mean too
            ours = small_disk_share_at_least(share, cys, cxs, radii, threshold)
            assert np.array_equal(ours, np.array([not m < threshold for m in means])), (trial, threshold)
            close += int(np.sum(np.abs(np.array(means) - threshold) < 1e-6))
    assert close > 20  # disks whose mean is the threshold itself (the float32 mean decides)
