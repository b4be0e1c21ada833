"""One home for an image's recorded scale (``<id>_info.json``): ``vinejax detect`` and the
dataset workers read it through ``vinejax.vision.scale.scale_from_info`` and agree."""

from __future__ import annotations

import json

import pytest

from vinejax.errors import InputError
from vinejax.scale.work import image_scale
from vinejax.vision.cli import px_per_mm_for
from vinejax.vision.scale import info_file, scale_from_info


def test_info_file_is_beside_the_image(tmp_path):
    assert info_file(tmp_path / "img_12.png") == tmp_path / "img_12_info.json"


def test_both_callers_read_the_same_scale(tmp_path):
    img = tmp_path / "a.png"
    info_file(img).write_text(json.dumps({"px_per_mm": 3.25, "seed": 1}))
    assert scale_from_info(img) == 3.25
    assert px_per_mm_for(img, None) == (3.25, "given")
    assert image_scale(img, None) == 3.25
    assert px_per_mm_for(img, 2.0) == (2.0, "given") and image_scale(img, 2.0) == 2.0   # the flag wins


def test_no_info_file(tmp_path):
    img = tmp_path / "b.png"
    assert scale_from_info(img) is None
    assert px_per_mm_for(img, None) == (None, "tomato_prior")     # detect estimates it
    assert px_per_mm_for(img, None, camera=4.0) == (4.0, "camera")
    with pytest.raises(InputError, match="no px_per_mm"):         # a worker needs one
        image_scale(img, None)


@pytest.mark.parametrize("text", ['{"px_per_mm": "three"}', '{"scale": 3}', "[1, 2]", "not json",
                                  '{"px_per_mm": NaN}', '{"px_per_mm": Infinity}'])
def test_a_bad_info_file_is_an_input_error_for_both(tmp_path, text):
    img = tmp_path / "c.png"
    info_file(img).write_text(text)
    for read in (scale_from_info, lambda p: px_per_mm_for(p, None), lambda p: image_scale(p, None)):
        with pytest.raises(InputError, match="c_info.json"):
            read(img)
