"""Checks of user-given numbers with typed errors (never a bare ``ValueError``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vinejax.errors import InputError

#: Plausible image scale, px per mm (a 1280×720 camera 0.1–5 m above a belt, roughly). Outside it
#: every mm figure is meaningless (1e6 px/mm would turn every error into ~0 mm).
PX_PER_MM_RANGE = (0.2, 20.0)


def float_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array; :class:`InputError` naming ``name`` when it is not numbers
    (a string, a ragged list, ``None``)."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise InputError(f"{name} must be numbers, got {shown}") from None


def px_per_mm(value: Any, name: str = "px_per_mm") -> float:
    """``value`` as an image scale in :data:`PX_PER_MM_RANGE`; :class:`InputError` naming ``name``
    for a non-number, NaN, infinity or a value outside the range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    lo, hi = PX_PER_MM_RANGE
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"{name} = {value!r} is outside the plausible range {lo:g}–{hi:g} px/mm")
    return v
