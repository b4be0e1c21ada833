"""``vinejax detect`` and bad input: clear messages and statuses, never a traceback."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vinejax.cli import main
from vinejax.errors import ImageError, InputError
from vinejax.features import TrussFeatures
from vinejax.synth import generate_truss
from vinejax.vision import detect, load_image
from vinejax.vision.detect import check_px_per_mm
from vinejax.vision.params import VisionParams


def _write(path, rgb):
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


@pytest.fixture(scope="module")
def truss():
    return generate_truss(10002)


@pytest.fixture()
def batch(tmp_path, truss):
    d = tmp_path / "in"
    d.mkdir()
    _write(d / "a.png", truss.image)
    (d / "a_info.json").write_text(json.dumps({"px_per_mm": truss.px_per_mm}))
    _write(d / "b.png", truss.image[:, ::-1].copy())  # mirrored: another valid truss
    (d / "b_info.json").write_text(json.dumps({"px_per_mm": truss.px_per_mm}))
    (d / "broken.png").write_bytes(b"not a png")
    (d / "broken_info.json").write_text(json.dumps({"px_per_mm": truss.px_per_mm}))
    _write(d / "noinfo.png", truss.image)
    return d


def test_batch_keeps_going_and_reports(batch, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["detect", str(batch), "--out", str(out), "--plot"])
    cap = capsys.readouterr()
    assert rc == 1  # some images failed
    assert "broken.png: not a readable image" in cap.err
    # No scale anywhere: estimated from the tomatoes' size, with a warning, never silently.
    assert "noinfo.png: warning: no scale given" in cap.err
    assert "Traceback" not in cap.err
    assert "images: 4, ok: 3, failures: 1" in cap.out
    noinfo = json.loads((out / "noinfo.json").read_text())
    assert noinfo["scale_source"] == "tomato_prior"
    assert any(w.startswith("no scale given") for w in noinfo["warnings"])
    assert json.loads((out / "a.json").read_text())["scale_source"] == "given"
    assert "ms/image" in cap.out
    for stem in ("a", "b"):
        f = TrussFeatures.load(out / f"{stem}.json")
        assert f.status == "ok" and len(f.radii) > 0 and f.image == f"{stem}.png"
        assert (out / f"{stem}_features.png").is_file()
    a, b = TrussFeatures.load(out / "a.json"), TrussFeatures.load(out / "b.json")
    # The mirrored image gives the mirrored tomatoes.
    w = 1280
    mirrored = np.c_[w - 1 - b.centers[:, 0], b.centers[:, 1]]
    d = np.linalg.norm(a.centers[:, None] - mirrored[None], axis=2)
    assert d.min(1).max() < 3.0


def test_refuses_to_overwrite_without_force(batch, tmp_path, capsys):
    out = tmp_path / "out"
    img = batch / "a.png"
    assert main(["detect", str(img), "--out", str(out)]) == 0
    before = (out / "a.json").read_text()
    assert main(["detect", str(img), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert (out / "a.json").read_text() == before
    assert main(["detect", str(img), "--out", str(out), "--force", "--px-per-mm", "1.5"]) == 0
    assert TrussFeatures.load(out / "a.json").px_per_mm == pytest.approx(1.5)


def test_scale_from_camera_flags(batch, tmp_path, capsys, truss):
    out = tmp_path / "o"
    fx, dist = 900.0, 900.0 / truss.px_per_mm
    assert main(["detect", str(batch / "noinfo.png"), "--out", str(out), "--fx", str(fx),
                 "--camera-distance-mm", str(dist)]) == 0
    d = json.loads((out / "noinfo.json").read_text())
    assert d["scale_source"] == "camera" and d["px_per_mm"] == pytest.approx(truss.px_per_mm)
    assert main(["detect", str(batch / "noinfo.png"), "--out", str(tmp_path / "p"), "--fx", "900"]) == 2
    assert "go together" in capsys.readouterr().err


@pytest.mark.parametrize("ppm", ["0", "-1", "nan", "1e6"])
def test_absurd_px_per_mm_flag(batch, tmp_path, capsys, ppm):
    rc = main(["detect", str(batch / "a.png"), "--out", str(tmp_path / "o"), "--px-per-mm", ppm])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("vinejax: error: px_per_mm") and "Traceback" not in err


def test_absurd_px_per_mm_in_info_file(batch, tmp_path, capsys):
    (batch / "a_info.json").write_text(json.dumps({"px_per_mm": 1e9}))
    rc = main(["detect", str(batch / "a.png"), "--out", str(tmp_path / "o")])
    assert rc == 1
    assert "outside the plausible range" in capsys.readouterr().err


def test_load_image_errors(tmp_path, truss, capfd):
    with pytest.raises(ImageError, match="no such file"):
        load_image(tmp_path / "missing.png")
    with pytest.raises(ImageError, match="is a folder"):
        load_image(tmp_path)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nxxxxgarbage")  # valid signature, bad chunks
    capfd.readouterr()
    with pytest.raises(ImageError, match="not a readable image"):
        load_image(tmp_path / "broken.png")
    assert capfd.readouterr().err == ""  # no OpenCV log line beside our one-line error
    (tmp_path / "x.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(ImageError, match="not a readable image"):
        load_image(tmp_path / "x.png")
    cv2.imwrite(str(tmp_path / "grey.png"), cv2.cvtColor(truss.image, cv2.COLOR_RGB2GRAY))
    with pytest.raises(ImageError, match="greyscale"):
        load_image(tmp_path / "grey.png")
    _write(tmp_path / "tiny.png", truss.image[:40, :40])
    with pytest.raises(ImageError, match="too small"):
        load_image(tmp_path / "tiny.png")


def test_load_image_turns_phone_jpegs_upright_and_reads_16_bit_and_alpha(tmp_path, truss):
    from PIL import Image, ImageOps

    small = truss.image[::4, ::4].copy()          # (180, 320, 3): orientation shows in the shape
    im = Image.fromarray(small)
    exif = im.getexif()
    exif[0x0112] = 6                               # EXIF Orientation: rotate 90° clockwise to view
    im.save(tmp_path / "phone.jpg", exif=exif, quality=95)
    upright = load_image(tmp_path / "phone.jpg")
    reference = np.asarray(ImageOps.exif_transpose(Image.open(tmp_path / "phone.jpg")).convert("RGB"))
    assert upright.shape == (320, 180, 3) == reference.shape
    assert np.abs(upright.astype(int) - reference).max() <= 2   # two JPEG decoders
    wide = (small.astype(np.uint16) * 257)[..., ::-1]             # 16-bit BGR PNG
    cv2.imwrite(str(tmp_path / "deep.png"), wide)
    assert np.array_equal(load_image(tmp_path / "deep.png"), small)
    rgba = np.dstack([small[..., ::-1], np.full(small.shape[:2], 128, np.uint8)])
    cv2.imwrite(str(tmp_path / "alpha.png"), rgba)
    assert np.array_equal(load_image(tmp_path / "alpha.png"), small)


def test_detect_rejects_bad_arrays(truss):
    with pytest.raises(ImageError, match="greyscale"):
        detect(np.repeat(truss.image[..., :1], 3, axis=2), truss.px_per_mm)
    with pytest.raises(ImageError, match="uint8"):
        detect(truss.image.astype(np.float32), truss.px_per_mm)
    with pytest.raises(InputError, match="px_per_mm"):
        detect(truss.image, float("inf"))
    with pytest.raises(InputError, match="larger than the image"):
        detect(truss.image[:100, :100].copy(), 15.0)
    with pytest.raises(InputError, match="unknown vision parameter"):
        detect(truss.image, truss.px_per_mm, params={"no_such": 1})


def test_all_belt_image_is_no_truss(truss):
    img = truss.image.copy()
    m = cv2.dilate((truss.stem_mask | truss.tomato_mask).astype(np.uint8), np.ones((25, 25))) > 0
    img[m] = np.median(truss.image[~m], axis=0)
    f = detect(img, truss.px_per_mm)
    assert f.status == "no_truss" and "reason" in f.extra
    assert len(f.radii) == 0 and f.com is None
    json.dumps(f.to_json())  # still a valid features JSON


def _paste(src, dx: int, canvas):
    m = cv2.dilate((src.stem_mask | src.tomato_mask).astype(np.uint8), np.ones((5, 5))) > 0
    ys, xs = np.nonzero(m)
    ok = (xs + dx >= 0) & (xs + dx < canvas.shape[1])
    canvas[ys[ok], xs[ok] + dx] = src.image[ys[ok], xs[ok]]
    return m


def test_two_trusses_are_both_detected():
    a, b = generate_truss(10001, px_per_mm=1.5), generate_truss(10003, px_per_mm=1.5)
    ma = a.stem_mask | a.tomato_mask
    mb = b.stem_mask | b.tomato_mask
    canvas = a.image.copy()
    # Put b's truss right of a's, a little apart (two trusses on the belt at once).
    dx = int(np.nonzero(ma)[1].max() + 15 - np.nonzero(mb)[1].min())
    if np.nonzero(mb)[1].max() + dx >= canvas.shape[1]:
        dx = int(np.nonzero(ma)[1].min() - 15 - np.nonzero(mb)[1].max())
    _paste(b, dx, canvas)
    f = detect(canvas, 1.5)
    # Both trusses are reported, each with its own tomatoes; the top level is one of them.
    assert f.status == "ok" and len(f.trusses) == 2
    truths = [a.truth.centers, b.truth.centers + [dx, 0]]
    for t in f.trusses:
        assert t.status == "ok"
        d = [np.linalg.norm(t.centers[:, None] - c[None], axis=2).min(1).max() for c in truths]
        k = int(np.argmin(d))
        assert d[k] < 5.0 and len(t.radii) == len(truths[k])  # every tomato of one truss, no other
    idx = f.extra["chosen"]["index"]
    assert np.allclose(f.centers, f.trusses[idx].centers) and f.extra["chosen"]["why"]
    back = TrussFeatures.from_json(json.loads(json.dumps(f.to_json())))
    assert len(back.trusses) == 2 and np.allclose(back.trusses[idx].centers, f.centers)


def test_force_never_replaces_a_label_beside_the_inputs(tmp_path, truss, capsys):
    d = tmp_path / "in"
    d.mkdir()
    _write(d / "1.png", truss.image)
    (d / "1.json").write_text('{"shapes": []}')  # a LabelMe label of the same id
    rc = main(["detect", str(d), "--out", str(d), "--force", "--px-per-mm", str(truss.px_per_mm)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("vinejax: error:") and "beside the input images" in err
    assert (d / "1.json").read_text() == '{"shapes": []}'


def test_batch_continues_after_a_bad_image(tmp_path, truss, capsys):
    d = tmp_path / "in"
    d.mkdir()
    cv2.imwrite(str(d / "1.png"), cv2.cvtColor(truss.image, cv2.COLOR_RGB2GRAY))
    _write(d / "2.png", truss.image)
    rc = main(["detect", str(d / "1.png"), str(d / "2.png"), "--out", str(tmp_path / "o"),
               "--px-per-mm", str(truss.px_per_mm)])
    cap = capsys.readouterr()
    assert rc == 1 and "greyscale" in cap.err
    assert (tmp_path / "o" / "2.json").is_file() and not (tmp_path / "o" / "1.json").exists()


def test_plot_is_checked_before_anything_is_written(batch, tmp_path, capsys):
    img = batch / "a.png"
    out = tmp_path / "o"
    out.mkdir()
    (out / "a_features.png").write_bytes(b"a user's picture")
    assert main(["detect", str(img), "--out", str(out), "--plot"]) == 2
    assert "a_features.png exists" in capsys.readouterr().err
    assert not (out / "a.json").exists()
    assert (out / "a_features.png").read_bytes() == b"a user's picture"


def test_scale_check_is_linear_in_px_per_mm():
    """A 30 mm fruit at 5 px/mm is 150 px: fine in a 720 px image; the smallest tomato
    (2 * radius_min_mm across) must fit the image's short side, no more."""
    p = VisionParams()
    assert check_px_per_mm(5.0, (720, 1280, 3), p) == 5.0
    side = 2 * p.radius_min_mm * 10.0
    assert check_px_per_mm(10.0, (int(side), 1280, 3), p) == 10.0
    with pytest.raises(InputError, match="larger than the image"):
        check_px_per_mm(10.0, (int(side) - 1, 1280, 3), p)
