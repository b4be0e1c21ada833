"""The real image 003.png against the authors' LabelMe label (targets of issue #2)."""

from __future__ import annotations

import json

import numpy as np

from vinejax.evaluate.metrics import evaluate_image
from vinejax.labelme import read_labelme
from vinejax.vision import detect, load_image


def test_real_003(real_dir):
    ppm = json.loads((real_dir / "003_info.json").read_text())["px_per_mm"]
    truth = read_labelme(real_dir / "003.json", ppm)
    f = detect(load_image(real_dir / "003.png"), ppm, image_name="003.png")
    assert f.status == "ok"
    e = evaluate_image(f, truth, "003")
    assert (e.tomatoes.tp, e.tomatoes.fp, e.tomatoes.fn) == (5, 0, 0)
    assert e.center_error_mm.max() <= 4.0
    assert e.com_error_mm <= 4.0
    assert e.junctions.tp >= 3 and e.junctions.fp <= 1
    assert e.junction_error_mm.max() <= 10.0
    # Outputs are in the original frame: every point lies on the truss, inside the image.
    h, w = 720, 1280
    for pts in (f.centers, f.peduncle, f.junctions, f.ends):
        assert np.all((pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h))
    # The labelled free end of the peduncle is one of the detected ends. The cut tip itself is
    # teal (hue nearer the belt's than the stem's), so the detected end stops ~11 mm short.
    end = truth.ends[0]
    assert np.linalg.norm(f.ends - end, axis=1).min() / ppm < 15.0
